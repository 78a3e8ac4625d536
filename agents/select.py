"""The old command path of :mod:`.selection`: ``python -m auv_formation_env.agents.select RUN_DIR ...``.

The module was renamed (``select`` is also a standard-library module); this path is kept because the
shipped checkpoint cards and earlier instructions name it. It runs the same ``main``.
"""

from __future__ import annotations

import sys

from .selection import main

__all__ = ["main"]

if __name__ == "__main__":
    sys.exit(main())
