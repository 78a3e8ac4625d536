"""How the batched step cuts its copies into chunks (``core.sim``): the chunk size and a copy's chunk.

A chunk is ``CHUNK`` consecutive copies that one thread steps together: their plant, consensus and trigonometry
run as single loops over all the chunk's vehicles (``core.physics``, ``core.task``), and the scratch arrays of
``core.state.Work`` that no value outlives a unit in are one per chunk (:func:`chunk_of`).
"""

from __future__ import annotations

from .jit import njit

__all__ = ["CHUNK", "chunk_of", "n_chunks"]

CHUNK = 16  # consecutive copies whose plant and consensus a batched step integrates in one loop (core.sim)


@njit
def chunk_of(b: int) -> int:
    """The chunk of copy b: its row of the per-chunk scratch."""
    return b // CHUNK


def n_chunks(b: int) -> int:
    """Chunks of at most ``CHUNK`` consecutive copies that a batched step of b copies is cut into."""
    return -(-b // CHUNK)
