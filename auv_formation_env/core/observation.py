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


def _to_body(c: np.ndarray, s: np.ndarray, vx: np.ndarray, vy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Earth-frame (vx, vy) -> body frame with R(psi)^T."""
    return c * vx + s * vy, c * vy - s * vx


def build_observation(
    x: np.ndarray,
    eta_d: np.ndarray,
    eta_d_dot: np.ndarray,
    eta_d_ddot: np.ndarray,
    heading_error: np.ndarray,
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
    last-received messages (F, B, N, N); ``valid`` and ``age`` (B, N, N).
    """
    b, n = xi.shape
    obs = np.empty((b, n, observation_dim(n_neighbors)))
    c = np.cos(x[2])
    s = np.sin(x[2])
    ex, ey = _to_body(c, s, x[0] - eta_d[..., 0], x[1] - eta_d[..., 1])
    obs[..., 0] = ex
    obs[..., 1] = ey
    obs[..., 0:2] *= 1.0 / POS_SCALE
    obs[..., 2] = np.sin(heading_error)
    obs[..., 3] = np.cos(heading_error)
    obs[..., 4:7] = x[3:6].transpose(1, 2, 0) / VEL_SCALE
    rvx, rvy = _to_body(c, s, eta_d_dot[..., 0], eta_d_dot[..., 1])
    obs[..., 7] = rvx
    obs[..., 8] = rvy
    obs[..., 9] = eta_d_dot[..., 2]
    obs[..., 7:10] /= VEL_SCALE
    rax, ray = _to_body(c, s, eta_d_ddot[..., 0], eta_d_ddot[..., 1])
    obs[..., 10] = rax
    obs[..., 11] = ray
    obs[..., 12] = eta_d_ddot[..., 2]
    obs[..., 10:13] /= ACC_SCALE
    obs[..., 13] = xi
    obs[..., 14] = theta_dot
    obs[..., 15:18] = prev_action
    if n_neighbors > 0:
        _neighbor_features(obs[..., OWN_DIM:], x, c, s, table, valid, age, n_neighbors)
    np.clip(obs, -OBS_CLIP, OBS_CLIP, out=obs)
    return obs.astype(np.float32)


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
    """Fill ``out`` (B, N, 8 K) with the K nearest neighbours' features from received messages."""
    bsz, n = x.shape[1], x.shape[2]
    dx = table[2] - x[0][..., None]  # (B, receiver, sender), m
    dy = table[3] - x[1][..., None]
    dist = np.where(valid, np.hypot(dx, dy), 1e200)
    dist[:, np.arange(n), np.arange(n)] = np.inf  # never observe yourself
    order = np.argsort(dist, axis=-1, kind="stable")[..., :k]  # (B, N, K)
    flat = order + (np.arange(bsz * n) * n).reshape(bsz, n, 1)
    src = np.stack([valid, dx, dy, table[4], table[5], table[6], age]).reshape(7, -1)
    ok_f, pdx_e, pdy_e, psi_j, uj, vj, age_k = src[:, flat]
    ok = ok_f > 0.5
    cb, sb = c[..., None], s[..., None]
    pdx, pdy = _to_body(cb, sb, pdx_e, pdy_e)
    dpsi = psi_j - x[2][..., None]
    cj, sj = np.cos(psi_j), np.sin(psi_j)
    vxe = cj * uj - sj * vj - (c * x[3] - s * x[4])[..., None]  # earth-frame relative velocity
    vye = sj * uj + cj * vj - (s * x[3] + c * x[4])[..., None]
    rvx, rvy = _to_body(cb, sb, vxe, vye)
    feats = out.reshape(out.shape[:2] + (k, PER_NEIGHBOR))
    feats[..., 0] = pdx / NB_POS_SCALE
    feats[..., 1] = pdy / NB_POS_SCALE
    feats[..., 2] = np.sin(dpsi)
    feats[..., 3] = np.cos(dpsi)
    feats[..., 4] = rvx / NB_VEL_SCALE
    feats[..., 5] = rvy / NB_VEL_SCALE
    feats[..., 6] = np.minimum(age_k, 100.0) / AGE_SCALE
    feats[..., 7] = ok
    feats[~ok] = 0.0
