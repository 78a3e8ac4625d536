"""Per-agent observation vector (normalised, float32), built from what a vehicle knows onboard.

Layout (index ranges; ``K`` = observed neighbours, ``A`` = 3 in both action modes)::

    0:2    own position error p - p_d in the body frame / POS_SCALE                (m / 20)
    2:4    sin, cos of the wrapped heading error psi - psi_d                     (-)
    4:7    own body velocity [u, v, r] / VEL_SCALE                               (m/s / 2, m/s / 1, rad/s / 0.5)
    7:10   reference velocity [R^T p_d_dot, psi_d_dot] / VEL_SCALE               (feed-forward)
    10:13  reference acceleration [R^T p_d_ddot, psi_d_ddot] / ACC_SCALE         (m/s^2 / 0.2, rad/s^2 / 0.05)
    13     consensus error xi_i                                                  (theta units)
    14     path-parameter rate theta_dot_i                                       (1/s)
    15:18  previous normalised action (X, Y, N); Y = 0 in ``thrust_yaw`` mode
    18+8k  neighbour k (k < K, nearest first by last known position):
           relative position in the body frame / NB_POS_SCALE (m / 100), sin and cos of the relative
           heading, relative velocity in the body frame / 2 (m/s), message age / 10 (s), valid flag.

Everything comes from the vehicle's own navigation and from received acoustic messages; nothing
privileged (true payload, true current, other vehicles' true state). All entries are clipped to
[-OBS_CLIP, OBS_CLIP].
"""

from __future__ import annotations

import numpy as np

__all__ = ["OBS_CLIP", "OWN_DIM", "PER_NEIGHBOR", "build_observation", "observation_dim"]

POS_SCALE = 20.0
VEL_SCALE = np.array([2.0, 1.0, 0.5])
ACC_SCALE = np.array([0.2, 0.2, 0.05])
NB_POS_SCALE = 100.0
NB_VEL_SCALE = 2.0
AGE_SCALE = 10.0
OBS_CLIP = 10.0
OWN_DIM = 18
PER_NEIGHBOR = 8


def observation_dim(n_neighbors: int) -> int:
    return OWN_DIM + PER_NEIGHBOR * n_neighbors


def build_observation(
    x: np.ndarray,
    eta_d: np.ndarray,
    eta_d_dot: np.ndarray,
    eta_d_ddot: np.ndarray,
    sin_heading_error: np.ndarray,
    cos_heading_error: np.ndarray,
    xi: np.ndarray,
    theta_dot: np.ndarray,
    prev_action: np.ndarray,
    table: np.ndarray,
    valid: np.ndarray,
    age: np.ndarray,
    n_neighbors: int,
) -> np.ndarray:
    """Observation (B, N, observation_dim(K)) float32.

    ``x`` (6, B, N) fleet state; ``eta_d*`` (B, N, 3); ``prev_action`` (B, N, 3); ``table`` the channel's
    last-received messages (F, B, N, N); ``valid`` and ``age`` (B, N, N). Features are written
    component-first into contiguous (B, N) rows and transposed once at the end.
    """
    b, n = xi.shape
    feat = np.empty((observation_dim(n_neighbors), b, n))
    c = np.cos(x[2])
    s = np.sin(x[2])
    _body_rows(feat[0:2], c, s, x[0] - eta_d[..., 0], x[1] - eta_d[..., 1], 1.0 / POS_SCALE)
    feat[2] = sin_heading_error
    feat[3] = cos_heading_error
    np.divide(x[3:6], _VEL_COL, out=feat[4:7])
    _body_rows(feat[7:9], c, s, eta_d_dot[..., 0], eta_d_dot[..., 1], 1.0 / VEL_SCALE[0], 1.0 / VEL_SCALE[1])
    np.multiply(eta_d_dot[..., 2], 1.0 / VEL_SCALE[2], out=feat[9])
    _body_rows(feat[10:12], c, s, eta_d_ddot[..., 0], eta_d_ddot[..., 1], 1.0 / ACC_SCALE[0])
    np.multiply(eta_d_ddot[..., 2], 1.0 / ACC_SCALE[2], out=feat[12])
    feat[13] = xi
    feat[14] = theta_dot
    feat[15:18] = prev_action.transpose(2, 0, 1)
    if n_neighbors > 0:
        _neighbor_features(feat[OWN_DIM:], x, c, s, table, valid, age, n_neighbors)
    np.clip(feat, -OBS_CLIP, OBS_CLIP, out=feat)
    return np.ascontiguousarray(feat.transpose(1, 2, 0), dtype=np.float32)


_VEL_COL = VEL_SCALE[:, None, None]


def _body_rows(
    out: np.ndarray, c: np.ndarray, s: np.ndarray, vx: np.ndarray, vy: np.ndarray, kx: float, ky: float | None = None
) -> None:
    """out[0], out[1] = R(psi)^T (vx, vy) scaled by (kx, ky)."""
    np.multiply(c * vx + s * vy, kx, out=out[0])
    np.multiply(c * vy - s * vx, kx if ky is None else ky, out=out[1])


def _to_body(c: np.ndarray, s: np.ndarray, vx: np.ndarray, vy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Earth-frame (vx, vy) -> body frame with R(psi)^T."""
    return c * vx + s * vy, c * vy - s * vx


def _neighbor_features(
    out: np.ndarray,
    x: np.ndarray,
    c: np.ndarray,
    s: np.ndarray,
    table: np.ndarray,
    valid: np.ndarray,
    age: np.ndarray,
    k: int,
) -> None:
    """Fill ``out`` (8 K, B, N) with the K nearest neighbours' features from received messages."""
    bsz, n = x.shape[1], x.shape[2]
    dx = table[2] - x[0][..., None]  # (B, receiver, sender), m
    dy = table[3] - x[1][..., None]
    dist2 = np.where(valid, dx * dx + dy * dy, 1e200)
    dist2[:, _diag(n), _diag(n)] = np.inf  # never observe yourself
    order = np.argsort(dist2, axis=-1, kind="stable")[..., :k]  # (B, N, K)
    flat = (order + (np.arange(bsz * n) * n).reshape(bsz, n, 1)).transpose(2, 0, 1)  # (K, B, N)
    src = np.stack([valid, dx, dy, np.cos(table[4]), np.sin(table[4]), table[5], table[6], age]).reshape(8, -1)
    ok_f, pdx_e, pdy_e, cj, sj, uj, vj, age_k = np.take(src, flat, axis=1)  # each (K, B, N)
    feats = out.reshape((k, PER_NEIGHBOR) + c.shape).swapaxes(0, 1)  # (8, K, B, N) view
    _body_rows(feats[0:2], c, s, pdx_e, pdy_e, 1.0 / NB_POS_SCALE)
    np.subtract(sj * c, cj * s, out=feats[2])  # sin(psi_j - psi_i)
    np.add(cj * c, sj * s, out=feats[3])  # cos(psi_j - psi_i)
    vxe = cj * uj - sj * vj - (c * x[3] - s * x[4])  # earth-frame relative velocity (m/s)
    vye = sj * uj + cj * vj - (s * x[3] + c * x[4])
    _body_rows(feats[4:6], c, s, vxe, vye, 1.0 / NB_VEL_SCALE)
    np.minimum(age_k, 100.0, out=feats[6])
    feats[6] *= 1.0 / AGE_SCALE
    feats[7] = ok_f
    feats *= ok_f  # invalid slots are all zero


def _diag(n: int) -> np.ndarray:
    return np.arange(n)
