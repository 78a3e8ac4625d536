"""Counter-based random numbers: every draw is a pure function of (seed, episode, step, stream, index).

A batched env cannot give each of its B copies its own ``numpy.random.Generator`` without a Python loop
over the copies on every step. Instead each copy carries a 64-bit key derived from its seed and episode
counter, and a draw for a given (step, stream) is ``mix64(key, step, stream, element index)``. Copy b of a
batch therefore sees exactly the numbers a single env with the same seed sees, whatever the batch
size, and episodes are bit-reproducible. The mixer is SplitMix64's finaliser (Steele, Lea & Flood 2014),
which passes BigCrush when fed a Weyl sequence.

The scalar functions (``uniform_at``, ``normal_at``) are compiled and called from the core's kernels;
the array functions (``uniform``, ``normal``, ``episode_keys``) evaluate the same scalar code over a batch.
All integer arithmetic is uint64 and wraps modulo 2^64.
"""

from __future__ import annotations

import math

import numpy as np

from .jit import njit

__all__ = ["STREAMS", "episode_key", "episode_keys", "normal", "normal_at", "uniform", "uniform_at"]

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_SEED_SALT = np.uint64(0x2545F4914F6CDD1D)
_STEP_MUL = np.uint64(0x100000001B3)
_STREAM_MUL = np.uint64(0xC2B2AE3D27D4EB4F)
_S30 = np.uint64(30)
_S27 = np.uint64(27)
_S31 = np.uint64(31)
_S11 = np.uint64(11)
_ONE = np.uint64(1)
_TO_UNIT = 1.0 / 9007199254740992.0  # 2^-53

# Named streams keep the sources of randomness independent of each other.
STREAMS = {
    "init": 1,
    "current": 2,
    "packet_loss": 3,
    "payload": 4,
    "comm_phase": 5,
}


@njit
def _mix(z: np.uint64) -> np.uint64:
    z = z ^ (z >> _S30)
    z = z * _M1
    z = z ^ (z >> _S27)
    z = z * _M2
    return z ^ (z >> _S31)


@njit
def episode_key(seed: np.uint64, episode: np.uint64) -> np.uint64:
    """64-bit key of one copy from its seed and episode counter."""
    s = np.uint64(seed)
    e = np.uint64(episode)
    return _mix(_mix(s * _GOLDEN + _SEED_SALT) ^ (e * _M1 + _GOLDEN))


@njit
def uniform_at(key: np.uint64, step: np.int64, stream: np.int64, index: np.int64) -> float:
    """Uniform float in [0, 1) (53 random bits) at (key, step, stream, element index)."""
    counter = np.uint64(step) * _STEP_MUL + np.uint64(stream) * _STREAM_MUL
    base = _mix(np.uint64(key) ^ counter)
    bits = _mix(base + (np.uint64(index) + _ONE) * _GOLDEN)
    return float(bits >> _S11) * _TO_UNIT


@njit
def normal_at(key: np.uint64, step: np.int64, stream: np.int64, index: np.int64, size: np.int64) -> float:
    """Standard normal (Box-Muller) from the uniforms at ``index`` and ``size + index`` of a draw of
    ``2 * size`` uniforms: element ``index`` of a ``size``-vector of normals."""
    u1 = 1.0 - uniform_at(key, step, stream, index)  # (0, 1]
    u2 = uniform_at(key, step, stream, size + index)
    return math.sqrt(-2.0 * math.log(u1)) * math.cos(2.0 * math.pi * u2)


@njit
def _uniform_block(keys: np.ndarray, steps: np.ndarray, streams: np.ndarray, out: np.ndarray) -> None:
    for b in range(out.shape[0]):
        for i in range(out.shape[1]):
            out[b, i] = uniform_at(keys[b], steps[b], streams[b], i)


@njit
def _normal_block(keys: np.ndarray, steps: np.ndarray, streams: np.ndarray, out: np.ndarray) -> None:
    size = out.shape[1]
    for b in range(out.shape[0]):
        for i in range(size):
            out[b, i] = normal_at(keys[b], steps[b], streams[b], i, size)


@njit
def _keys_block(seeds: np.ndarray, episodes: np.ndarray, out: np.ndarray) -> None:
    for b in range(out.shape[0]):
        out[b] = episode_key(seeds[b], episodes[b])


def _per_copy(value: np.ndarray | int, b: int, dtype: type) -> np.ndarray:
    return np.ascontiguousarray(np.broadcast_to(np.asarray(value).astype(dtype), (b,)))


def episode_keys(seeds: np.ndarray, episodes: np.ndarray) -> np.ndarray:
    """64-bit key per copy from its seed and episode counter, shape ``(B,)`` uint64."""
    s = np.atleast_1d(np.asarray(seeds).astype(np.uint64))
    e = _per_copy(episodes, s.shape[0], np.uint64)
    out = np.empty(s.shape[0], dtype=np.uint64)
    _keys_block(s, e, out)
    return out


def _draw(block, keys: np.ndarray, step, stream, shape: tuple[int, ...]) -> np.ndarray:
    k = np.atleast_1d(np.asarray(keys, dtype=np.uint64))
    b = k.shape[0]
    n = int(np.prod(shape, dtype=np.int64))
    out = np.empty((b, n))
    block(k, _per_copy(step, b, np.int64), _per_copy(stream, b, np.int64), out)
    return out.reshape((b,) + tuple(shape))


def uniform(keys: np.ndarray, step: np.ndarray | int, stream: np.ndarray | int, shape: tuple[int, ...]) -> np.ndarray:
    """Uniform floats in [0, 1), shape ``(B,) + shape``: element i (C order) is ``uniform_at(.., i)``."""
    return _draw(_uniform_block, keys, step, stream, shape)


def normal(keys: np.ndarray, step: np.ndarray | int, stream: int, shape: tuple[int, ...]) -> np.ndarray:
    """Standard normal floats, shape ``(B,) + shape`` (Box-Muller on two independent uniforms)."""
    return _draw(_normal_block, keys, step, stream, shape)
