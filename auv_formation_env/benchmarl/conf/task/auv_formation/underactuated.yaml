# BenchMARL task auv_formation/underactuated: auv_formation_v0 keywords (AUVFormationTorchRLEnv), the leaderboard scenario of the same name (horizon and keywords)
max_cycles: 600
action_mode: thrust_yaw
