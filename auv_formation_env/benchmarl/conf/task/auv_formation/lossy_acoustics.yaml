# BenchMARL task auv_formation/lossy_acoustics: auv_formation_v0 keywords (AUVFormationTorchRLEnv), the leaderboard scenario of the same name (horizon and keywords)
max_cycles: 600
comm_period: 4.0
modem_latency: 1.0
packet_loss: 0.5
