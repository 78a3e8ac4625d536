# BenchMARL task auv_formation/currents_lossy: auv_formation_v0 keywords (AUVFormationTorchRLEnv), the ladder's mid rung: current_turbulent's current and lossy_acoustics' channel together
max_cycles: 600
comm_period: 4.0
current: gauss_markov
current_sigma: 0.1
current_speed: 0.2
current_tau: 60.0
modem_latency: 1.0
packet_loss: 0.5
