"""Screenshot of the static leaderboard page (headless Chromium), kept at ``docs/leaderboard_screenshot.png``.

    python scripts/screenshot_leaderboard.py                       # outputs/leaderboard -> docs/
    python scripts/screenshot_leaderboard.py --page outputs/leaderboard-quick/leaderboard.html \\
        --view "sort=payload_step&dir=asc&scenario=payload_step" --out /tmp/shot.png

Needs a page written by ``auv-formation leaderboard`` (``make demo``) and Chromium (Debian:
``apt-get install -y chromium``). Exit status 2 with one line on stderr when either is missing.
"""

from __future__ import annotations

import argparse
import os
import re
import sys
from collections.abc import Sequence

from auv_formation_env.leaderboard.page import PAGE_FILE, headless_chromium  # noqa: E402
from auv_formation_env.leaderboard.runner import DEFAULT_OUT  # noqa: E402

DEFAULT_PAGE = os.path.join(DEFAULT_OUT, PAGE_FILE)
DEFAULT_SHOT = os.path.join("docs", "leaderboard_screenshot.png")


def window_size(text: str) -> tuple[int, int]:
    """``"1280x1600"`` -> (1280, 1600); argparse type of ``--size``."""
    m = re.fullmatch(r"\s*(\d{2,5})\s*[xX]\s*(\d{2,5})\s*", text)
    if not m:
        raise argparse.ArgumentTypeError(f"--size must look like 1280x1600 (WIDTHxHEIGHT in px), got {text!r}")
    return int(m.group(1)), int(m.group(2))


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python scripts/screenshot_leaderboard.py",
                                description="Screenshot the leaderboard page with headless Chromium.")
    p.add_argument("--page", default=DEFAULT_PAGE, help=f"the page (default {DEFAULT_PAGE})")
    p.add_argument("--out", default=DEFAULT_SHOT, help=f"PNG to write (default {DEFAULT_SHOT})")
    p.add_argument("--view", default="", metavar="HASH",
                   help="page state, e.g. 'sort=mean_rank&dir=asc&scenario=paper_circle' (default: the page's own)")
    p.add_argument("--size", type=window_size, default=(1280, 1600), help="window WIDTHxHEIGHT (default 1280x1600)")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if not os.path.isfile(args.page):
        print(f"error: no page at {args.page}: run `auv-formation leaderboard` (or `make demo`) first, or pass "
              "--page", file=sys.stderr)
        return 2
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    try:
        headless_chromium(args.page, args.view, screenshot=args.out, window=args.size)
    except (FileNotFoundError, RuntimeError) as exc:
        print(f"error: {exc}".splitlines()[0], file=sys.stderr)
        return 2
    print(f"wrote {args.out} ({args.size[0]}x{args.size[1]}) from {args.page}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
