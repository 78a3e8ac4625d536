"""Sliding-mode formation controller (paper Eqs. 33-47, corrected as in spec §5.2).

Per AUV, with the env's reference eta_d, eta_d_dot, eta_d_ddot (spec §4.4-4.5)::

    eta~ = eta - eta_d (heading wrapped),  eta~_dot = R nu - eta_d_dot
    s = eta~_dot + Lambda eta~,  eta_r_dot = eta_d_dot - Lambda eta~,  eta_r_ddot = eta_d_ddot - Lambda eta~_dot
                                                                       (Eqs. 33-35; the paper's Upsilon is Lambda)
    desired sliding dynamics  s_dot = -W s - K sw(s)                   (Eq. 45; Eq. 41's "+W s" is erratum 17)
    a_b = R^T (eta_r_ddot - W s - K sw(s)) - r S nu                    (exact equivalent control, body frame)
    tau = M a_b + C(nu) nu + D(nu) nu                                  (Eqs. 39-43 with errata 16: every
                                                                       earth-frame term mapped with R^T)

with sw = sgn (``switch="sgn"``, the paper) or sat(s / phi) (``switch="sat"``, boundary layer phi,
Eq. 57 with erratum 24). On the exact model without saturation each component of s obeys Eq. 46,
|s_j(t)| = (|s_j0| + k_j/w_j) e^{-w_j t} - k_j/w_j until it reaches 0 at
t_r = (1/w_j) ln(1 + w_j |s_j0| / k_j) (Eq. 47 corrected, erratum 19; invariant I9).

Presets: ``"paper"`` = the printed gains Lambda = I, W = diag(0.001, 0.002, 0.008), K = diag(0.001,
0.001, 0.001) (spec §0): slow, the reaching time from a 100 m error exceeds the 1800 s horizon.
``"tuned"`` = W and K x 10 (spec §5.2), which converges in a few hundred seconds.
SMC uses no designation vectors in the paper (run it with ``formation="none"``); with offsets it tracks
whatever eta_d the env gives (the ``smc_offsets`` option of the spec is just ``formation="paper"``).
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from .base import BaseController, FleetState, sat

__all__ = ["SlidingModeController"]

PAPER_W = (0.001, 0.002, 0.008)
PAPER_K = (0.001, 0.001, 0.001)


class SlidingModeController(BaseController):
    """SMC of spec §5.2 (paper Eqs. 33-47). Exposes the sliding variable ``s`` (N, 3) of the last step.

    Options: ``Lambda``, ``W``, ``K`` (3 diagonal entries each), ``switch`` ("sgn" or "sat"), ``phi``
    (boundary layer of "sat", in the units of s: m/s, m/s, rad/s).
    """

    name: ClassVar[str] = "smc"
    PRESETS: ClassVar[dict[str, dict[str, Any]]] = {
        "paper": {"Lambda": (1.0, 1.0, 1.0), "W": PAPER_W, "K": PAPER_K, "switch": "sgn", "phi": 0.05},
        "tuned": {
            "Lambda": (1.0, 1.0, 1.0),
            "W": tuple(10 * w for w in PAPER_W),
            "K": tuple(10 * k for k in PAPER_K),
            "switch": "sgn",
            "phi": 0.05,
        },
    }

    def _setup(self) -> None:
        p = self.params
        self.Lambda = np.broadcast_to(np.asarray(p["Lambda"], float), (3,)).copy()
        self.W = np.broadcast_to(np.asarray(p["W"], float), (3,)).copy()
        self.K = np.broadcast_to(np.asarray(p["K"], float), (3,)).copy()
        self.phi = np.broadcast_to(np.asarray(p["phi"], float), (3,)).copy()
        if p["switch"] not in ("sgn", "sat"):
            raise ValueError(f"switch must be 'sgn' or 'sat', got {p['switch']!r}")
        if np.any(self.phi <= 0):
            raise ValueError("phi must be > 0")
        self.switch = p["switch"]
        self.s = np.zeros((self.n, 3))

    def reset(self, seed: int | None = None) -> None:
        super().reset(seed)
        self.s = np.zeros((self.n, 3))

    def switching(self, s: np.ndarray) -> np.ndarray:
        """sgn(s) (Eq. 42-45) or sat(s / phi) (Eq. 57, erratum 24)."""
        return np.sign(s) if self.switch == "sgn" else sat(s / self.phi)

    def body_acceleration(self, st: FleetState) -> tuple[np.ndarray, np.ndarray]:
        """(a_b, s): the commanded body acceleration of the exact equivalent control, and s (N, 3)."""
        s = st.eta_err_dot + self.Lambda * st.eta_err
        eta_r_ddot = st.eta_d_ddot - self.Lambda * st.eta_err_dot
        acc = eta_r_ddot - self.W * s - self.K * self.switching(s)  # earth frame
        a_b = np.einsum("nji,nj->ni", st.R, acc)  # R^T acc
        r = st.nu[:, 2]
        # - r S nu = - r [-v, u, 0] = [r v, -r u, 0]
        a_b[:, 0] += r * st.nu[:, 1]
        a_b[:, 1] -= r * st.nu[:, 0]
        return a_b, s

    def compute_tau(self, st: FleetState) -> np.ndarray:
        a_b, s = self.body_acceleration(st)
        self.s = s
        C, D = self.model_terms(st.nu)
        return self.M * a_b + np.einsum("nij,nj->ni", C + D, st.nu)
