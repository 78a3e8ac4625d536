# BenchMARL task auv_formation/payload_step: auv_formation_v0 keywords (AUVFormationTorchRLEnv), the leaderboard scenario of the same name (horizon and keywords)
max_cycles: 600
payload_events:
- - 150.0
  - 0
  - 50.0
- - 150.0
  - 1
  - 30.0
- - 150.0
  - 2
  - -20.0
