"""How the batched step cuts its copies into chunks (``core.sim``): the chunk size and a copy's chunk.

A chunk is consecutive copies that one thread steps together: their plant, consensus and trigonometry run as
single loops over all the chunk's vehicles (``core.physics``, ``core.task``), and the scratch arrays of
``core.state.Work`` that no value outlives a unit in are one per chunk (:func:`chunk_of`). Longer chunks run
faster on each thread (measured on one thread, N = 3, in one sitting: 1.13 us per copy-step with 64 copies
per chunk, 1.20 with 32, 1.24-1.30 with 16 at B = 1024; 1.23, 1.26-1.41 and 1.40-1.67 at B = 4096) but leave
fewer chunks to share among the threads, so :func:`chunk_size` picks the longest that still gives each of
numba's threads ``MIN_CHUNKS_PER_THREAD`` chunks. A copy's numbers do not depend on its chunk (every copy gets
its single-env bits: ``tests/test_vector.py``).
"""

from __future__ import annotations

import numba
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic
from numba.np.arrayobj import populate_array

from .jit import njit_unit

__all__ = ["CHUNK_SIZES", "MIN_CHUNKS_PER_THREAD", "chunk_bounds", "chunk_of", "chunk_rows", "chunk_size",
           "n_chunks"]

CHUNK_SIZES = (64, 32, 16)  # copies per chunk, longest first; powers of 2 (chunk_of shifts)
MIN_CHUNKS_PER_THREAD = 2


def chunk_size(n_batch: int, threads: int) -> int:
    """Copies per chunk for a batch of ``n_batch`` copies stepped on ``threads`` threads: the longest of
    ``CHUNK_SIZES`` that makes at least ``MIN_CHUNKS_PER_THREAD`` full chunks per thread, else the shortest."""
    for size in CHUNK_SIZES:
        if n_batch >= size * MIN_CHUNKS_PER_THREAD * max(threads, 1):
            return size
    return CHUNK_SIZES[-1]


@njit_unit
def chunk_of(P, b: int) -> int:
    """The chunk of copy b (2^``P.chunk_shift`` copies per chunk): its row of the per-chunk scratch. A shift:
    with the chunk size a run-time value, ``b // size`` is an integer division with Python's floor rounding,
    several per copy and step, and made 64-copy chunks no faster than 16-copy ones."""
    return b >> P.chunk_shift


@njit_unit
def chunk_bounds(P, c: int, n_batch: int) -> tuple[int, int]:
    """(lo, hi): chunk c holds copies lo..hi-1 of ``n_batch`` (the last chunk may be short)."""
    lo = c << P.chunk_shift
    return lo, min(lo + (1 << P.chunk_shift), n_batch)


def n_chunks(n_batch: int, size: int) -> int:
    """Chunks of at most ``size`` consecutive copies that a batched step of ``n_batch`` copies is cut into."""
    return -(-n_batch // size)


@intrinsic
def _chunk_rows(typingctx, a, lo, hi):
    """Rows lo..hi-1 (first axis) of the C-contiguous array ``a`` as one flat view, without a call into numba's
    C helper: ``a.reshape(a.size)[...]`` calls ``numba_attempt_nocopy_reshape`` (33 ns a reshape here), about
    twenty times a step, which the single env pays per copy. The view has no meminfo (as ``jit.unmanaged``):
    it lives inside the call that made it, while the caller holds ``a``."""
    if not (isinstance(a, types.Array) and a.layout == "C" and a.ndim >= 1):
        return None
    flat = types.Array(a.dtype, 1, "C")

    def codegen(context, builder, signature, args):
        src = context.make_array(a)(context, builder, value=args[0])
        start = context.cast(builder, args[1], signature.args[1], types.intp)
        stop = context.cast(builder, args[2], signature.args[2], types.intp)
        per_row = context.get_constant(types.intp, 1)
        for extent in cgutils.unpack_tuple(builder, src.shape)[1:]:
            per_row = builder.mul(per_row, extent)
        count = builder.mul(builder.sub(stop, start), per_row)
        itemsize = context.get_constant(types.intp, context.get_abi_sizeof(context.get_data_type(a.dtype)))
        out = context.make_array(flat)(context, builder)
        populate_array(out, data=builder.gep(src.data, [builder.mul(start, per_row)]),
                       shape=cgutils.pack_array(builder, [count]), strides=cgutils.pack_array(builder, [itemsize]),
                       itemsize=itemsize, meminfo=None)
        return out._getvalue()

    return flat(a, lo, hi), codegen


def _chunk_rows_py(a, lo: int, hi: int):
    return a[lo:hi].reshape(-1)


chunk_rows = _chunk_rows_py if numba.config.DISABLE_JIT else _chunk_rows
