"""auv_formation_v0: PettingZoo environment for N-AUV formation control (docs: auv_formation/auv_formation.py)."""
from auv_formation_env.auv_formation.auv_formation import env, parallel_env, raw_env

__all__ = ["env", "parallel_env", "raw_env"]
