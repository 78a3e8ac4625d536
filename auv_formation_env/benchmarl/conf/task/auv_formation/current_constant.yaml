# BenchMARL task auv_formation/current_constant: auv_formation_v0 keywords (AUVFormationTorchRLEnv), the leaderboard scenario of the same name (horizon and keywords)
max_cycles: 600
current: constant
current_speed: 0.3
