# BenchMARL task auv_formation/default: auv_formation_v0 keywords (AUVFormationTorchRLEnv), the default RL scenario
max_cycles: 600
