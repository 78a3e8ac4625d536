# BenchMARL task auv_formation/paper_sinusoid: auv_formation_v0 keywords (AUVFormationTorchRLEnv), the leaderboard scenario of the same name (horizon and keywords)
max_cycles: 6000
scenario: paper_sinusoid
