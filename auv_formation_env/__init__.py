"""auv-formation-env: a PettingZoo benchmark for multi-AUV formation control.

``from auv_formation_env import auv_formation_v0; env = auv_formation_v0.parallel_env()``
"""

from __future__ import annotations

from .config import SCENARIOS, EnvConfig, make_config
from .core.vehicle import VehicleParams
from .task import Task, TaskError, TaskView

__version__ = "0.6.6"
__all__ = ["SCENARIOS", "EnvConfig", "Task", "TaskError", "TaskView", "VehicleParams", "__version__", "make_config",
           "register_envs"]


def register_envs() -> bool:
    """Register ``auv_formation_v0`` with PettingZoo's registry where the installed version has one."""
    try:
        from pettingzoo import register
    except ImportError:  # PettingZoo < 1.27 has no registry
        return False
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        register("parallel", "auv_formation_v0", "auv_formation_env.auv_formation_v0:parallel_env")
        register("aec", "auv_formation_v0", "auv_formation_env.auv_formation_v0:env")
    return True


register_envs()
