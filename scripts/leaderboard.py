"""Leaderboard: every available policy x the scenario suite x fixed seeds (``--quick`` for a 1-minute run).

    python scripts/leaderboard.py --quick
    python scripts/leaderboard.py --policies smc:tuned,asmc:tuned,agent:ppo --scenarios payload_step
    python scripts/leaderboard.py --list

See ``auv_formation_env/leaderboard`` (scenarios, policies, metrics) and ``--help``.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Sequence

_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if _ROOT not in sys.path:  # run from a checkout: find baselines/ and agents/ beside the package
    sys.path.insert(0, _ROOT)

from auv_formation_env.leaderboard.runner import main as _main  # noqa: E402


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``auv-formation leaderboard`` (``argv`` without the program name)."""
    return _main(argv)


if __name__ == "__main__":
    sys.exit(main())
