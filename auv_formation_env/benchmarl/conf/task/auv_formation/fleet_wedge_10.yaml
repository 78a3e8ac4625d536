# BenchMARL task auv_formation/fleet_wedge_10: auv_formation_v0 keywords (AUVFormationTorchRLEnv), the leaderboard scenario of the same name (horizon and keywords)
max_cycles: 600
formation: wedge
n_agents: 10
