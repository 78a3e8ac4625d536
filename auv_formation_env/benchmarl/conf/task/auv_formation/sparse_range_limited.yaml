# BenchMARL task auv_formation/sparse_range_limited: auv_formation_v0 keywords (AUVFormationTorchRLEnv), the leaderboard scenario of the same name (horizon and keywords)
max_cycles: 600
comm_graph: chain
comm_range: 30.0
leader_access: first
packet_loss_model: distance
