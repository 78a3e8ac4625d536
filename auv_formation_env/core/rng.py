"""Counter-based random numbers: every draw is a pure function of (seed, episode, step, stream, index).

A batched env cannot give each of its B copies its own ``numpy.random.Generator`` without a Python loop
over the copies on every step. Instead each copy carries a 64-bit key derived from its seed and episode
counter, and a draw for a given (step, stream) is ``mix64(key, step, stream, element index)``. Copy b of a
batch therefore sees exactly the numbers a single env with the same seed sees, whatever the batch
size, and episodes are bit-reproducible. The mixer is SplitMix64's finaliser (Steele, Lea & Flood 2014),
which passes BigCrush when fed a Weyl sequence.
"""

from __future__ import annotations

import numpy as np

__all__ = ["STREAMS", "episode_keys", "normal", "uniform"]

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_S30 = np.uint64(30)
_S27 = np.uint64(27)
_S31 = np.uint64(31)
_S11 = np.uint64(11)
_STEP_MUL = np.uint64(0x100000001B3)
_STREAM_MUL = np.uint64(0xC2B2AE3D27D4EB4F)
_TO_UNIT = 1.0 / 9007199254740992.0  # 2^-53

# Named streams keep the sources of randomness independent of each other.
STREAMS = {
    "init": 1,
    "current": 2,
    "packet_loss": 3,
    "payload": 4,
    "comm_phase": 5,
}


def _mix(z: np.ndarray) -> np.ndarray:
    z = z ^ (z >> _S30)
    z = z * _M1
    z = z ^ (z >> _S27)
    z = z * _M2
    return z ^ (z >> _S31)


def episode_keys(seeds: np.ndarray, episodes: np.ndarray) -> np.ndarray:
    """64-bit key per copy from its seed and episode counter, shape ``(B,)`` uint64."""
    with np.errstate(over="ignore"):
        s = np.asarray(seeds, dtype=np.uint64)
        e = np.asarray(episodes, dtype=np.uint64)
        return _mix(_mix(s * _GOLDEN + np.uint64(0x2545F4914F6CDD1D)) ^ (e * _M1 + _GOLDEN))


def _bits(
    keys: np.ndarray, step: np.ndarray | int, stream: np.ndarray | int, shape: tuple[int, ...]
) -> np.ndarray:
    """Random uint64 of shape ``(B,) + shape`` at each copy's step counter and stream (scalars or (B,))."""
    with np.errstate(over="ignore"):
        counter = np.asarray(step, dtype=np.uint64) * _STEP_MUL + np.asarray(stream, dtype=np.uint64) * _STREAM_MUL
        base = _mix(keys ^ counter)
        n = int(np.prod(shape, dtype=np.int64))
        idx = (np.arange(1, n + 1, dtype=np.uint64) * _GOLDEN).reshape(shape)
        return _mix(base.reshape(base.shape + (1,) * len(shape)) + idx)


def uniform(keys: np.ndarray, step: np.ndarray | int, stream: np.ndarray | int, shape: tuple[int, ...]) -> np.ndarray:
    """Uniform floats in [0, 1), shape ``(B,) + shape``; 53 random bits each."""
    return (_bits(keys, step, stream, shape) >> _S11).astype(np.float64) * _TO_UNIT


def normal(keys: np.ndarray, step: np.ndarray | int, stream: int, shape: tuple[int, ...]) -> np.ndarray:
    """Standard normal floats, shape ``(B,) + shape`` (Box-Muller on two independent uniforms)."""
    u = uniform(keys, step, stream, (2,) + tuple(shape))
    u1 = 1.0 - u[:, 0]  # (0, 1]
    return np.sqrt(-2.0 * np.log(u1)) * np.cos(2.0 * np.pi * u[:, 1])
