# BenchMARL task auv_formation/current_turbulent: auv_formation_v0 keywords (AUVFormationTorchRLEnv), the leaderboard scenario of the same name (horizon and keywords)
max_cycles: 600
current: gauss_markov
current_sigma: 0.1
current_speed: 0.2
current_tau: 60.0
