"""What the project's two trainers share (the SB3 trainer :mod:`.train` and the RLlib one :mod:`.rllib`):
flag checks, ``--net-arch`` parsing, the training scenario names and the machine description of a run.

Both trainers import this module; neither imports the other (``auv-formation train --backend rllib`` is
dispatched by the CLI layer of :mod:`.train` with a function-level import of :mod:`.rllib`, one way only).
"""

from __future__ import annotations

import platform
from typing import Any

import numpy as np

from auv_formation_env.errors import UserError, check_choice

__all__ = ["check_int", "check_positive", "machine_description", "parse_net_arch", "scenario_env_kwargs",
           "training_scenarios"]


def check_int(name: str, value: Any, low: int) -> None:
    """``UserError`` naming the flag ``--name`` unless ``value`` is an integer (not a bool) >= ``low``."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)) or value < low:
        raise UserError(f"--{name.replace('_', '-')} must be an integer >= {low}, got {value!r}")


def check_positive(name: str, value: Any, high: float | None = None) -> None:
    """``UserError`` naming the flag ``--name`` unless ``value`` is a finite number (not a bool) in (0, high]."""
    ok = (isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_))
          and np.isfinite(value) and value > 0)
    if not ok or (high is not None and value > high):
        bound = f"in (0, {high:g}]" if high is not None else "> 0"
        raise UserError(f"--{name.replace('_', '-')} must be a number {bound}, got {value!r}")


def parse_net_arch(text: Any) -> list[int]:
    """Hidden layer sizes from ``--net-arch`` (comma-separated positive integers, e.g. ``"64,64"``)."""
    try:
        sizes = [int(x) for x in str(text).split(",") if x.strip()]
    except ValueError as exc:
        raise UserError(f"--net-arch must be comma-separated integers like '64,64', got {text!r}") from exc
    if not sizes or min(sizes) < 1:
        raise UserError(f"--net-arch needs at least one positive layer size, got {text!r}")
    return sizes


def training_scenarios() -> list[str]:
    """Names ``--scenario`` accepts: the env presets, then the leaderboard scenarios not among them."""
    from auv_formation_env.config import SCENARIOS as PRESETS
    from auv_formation_env.leaderboard.scenarios import LEADERBOARD_SCENARIOS as SUITE

    return [*PRESETS, *(name for name in SUITE if name not in PRESETS)]


def scenario_env_kwargs(name: str) -> tuple[dict[str, Any], int | None]:
    """(env keywords, horizon in steps or None) of a training scenario name.

    An env preset is ``{"scenario": name}`` with the preset's own horizon (None); a leaderboard scenario
    is its ``env_kwargs`` and its ``horizon``, so a policy trains and evaluates on the leaderboard's env.
    """
    from auv_formation_env.config import SCENARIOS as PRESETS
    from auv_formation_env.leaderboard.scenarios import get_scenario

    if name in PRESETS:
        return {"scenario": name}, None
    scen = get_scenario(check_choice("--scenario", name, training_scenarios()))
    return scen.env_kwargs, int(scen.horizon)


def machine_description(threads: int = 1) -> str:
    """CPU, core count, torch version and threads, OS: what a run's summary and cards record."""
    import os

    import torch

    text = (f"{platform.machine()} {platform.processor() or ''} {os.cpu_count()} CPUs, "
            f"torch {torch.__version__} ({threads} thread), {platform.system()} {platform.release()}")
    return text.replace("  ", " ")
