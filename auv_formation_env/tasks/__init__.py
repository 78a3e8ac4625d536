"""Worked user tasks built on :class:`auv_formation_env.Task` (see ``docs/tasks.md``).

* :class:`EscortTask`: keep formation ahead of an escorted vessel without entering its keep-out disc.
* :class:`RendezvousTask`: meet at one point, knowing the others only from the acoustic messages heard.
"""

from __future__ import annotations

from .escort import EscortTask
from .rendezvous import RendezvousTask

__all__ = ["EscortTask", "RendezvousTask"]
