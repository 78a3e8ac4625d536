"""Classical formation controllers (the paper's passivity, SMC and adaptive SMC, plus a PD/LOS reference).

Here "baselines" means model-based controllers, not RL algorithms; see ``baselines/README.md``.

``make_controller("asmc", env.config, preset="tuned")`` builds one; ``REGISTRY`` maps names to classes.
"""

from __future__ import annotations

from typing import Any

from auv_formation_env.config import EnvConfig

from .adaptive_sliding_mode import AdaptiveSlidingModeController
from .base import BaseController
from .passivity import PassivityController
from .pd_feedforward import PDFeedforwardController
from .sliding_mode import SlidingModeController

__all__ = [
    "REGISTRY",
    "AdaptiveSlidingModeController",
    "BaseController",
    "PDFeedforwardController",
    "PassivityController",
    "SlidingModeController",
    "make_controller",
]

REGISTRY: dict[str, type[BaseController]] = {
    "passivity": PassivityController,
    "smc": SlidingModeController,
    "asmc": AdaptiveSlidingModeController,
    "pd": PDFeedforwardController,
}


def make_controller(name: str, config: EnvConfig, preset: str = "tuned", **kw: Any) -> BaseController:
    """Instantiate ``REGISTRY[name]`` for the env config ``config`` (``env.config``) and gain preset."""
    try:
        cls = REGISTRY[name]
    except KeyError:
        raise ValueError(f"unknown controller {name!r}; allowed: {sorted(REGISTRY)}") from None
    return cls(config, preset=preset, **kw)
