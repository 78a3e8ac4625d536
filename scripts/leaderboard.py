"""Leaderboard: every available policy x the scenario suite x fixed seeds (``--quick`` for a 1-minute run).

    python scripts/leaderboard.py --quick
    python scripts/leaderboard.py --policies smc:tuned,asmc:tuned,agent:ppo --scenarios payload_step
    python scripts/leaderboard.py --list

Each output folder belongs to one kind of run: the full run writes ``outputs/leaderboard/``, ``--quick``
writes ``outputs/leaderboard-quick/`` unless ``--out`` says otherwise, so a quick run never replaces the
full tables. The run ends by printing the path of the static page ``leaderboard.html``.
See ``auv_formation_env/leaderboard`` (scenarios, registry, metrics, ...) and ``--help``.
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Sequence

from auv_formation_env.leaderboard.page import PAGE_FILE  # noqa: E402
from auv_formation_env.leaderboard.runner import DEFAULT_OUT, build_parser  # noqa: E402
from auv_formation_env.leaderboard.runner import main as _main  # noqa: E402

QUICK_OUT = os.path.join("outputs", "leaderboard-quick")


def resolve_out(argv: Sequence[str]) -> tuple[list[str], str | None]:
    """``argv`` with ``--out outputs/leaderboard-quick`` added for a ``--quick`` run without ``--out``, and
    the output folder the run will use (None when ``argv`` does not parse, e.g. ``--help``: the runner's
    parser then reports it)."""
    argv = list(argv)
    parser = build_parser()
    parser.set_defaults(out=None)
    parser.exit_on_error = False
    try:
        args, _ = parser.parse_known_args(argv)
    except (Exception, SystemExit):  # noqa: BLE001 - the real parse in the runner reports argparse errors
        return argv, None
    if args.out is None:
        out = QUICK_OUT if args.quick else DEFAULT_OUT
        if args.quick:
            argv += ["--out", out]
        return argv, out
    return argv, args.out


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``auv-formation leaderboard`` (``argv`` without the program name)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if any(a in ("-h", "--help") for a in argv):
        return _main(argv)
    argv, out = resolve_out(argv)
    started = time.time()
    rc = _main(argv)
    page = os.path.join(out, PAGE_FILE) if out else None
    if rc == 0 and page and os.path.exists(page) and os.path.getmtime(page) >= started - 1.0:
        print(f"\nLeaderboard page: {os.path.abspath(page)}  (open it in a browser; no server needed)")
    return rc


if __name__ == "__main__":
    sys.exit(main())
