"""Adaptive sliding-mode controller with payload estimation (paper Eqs. 48-77, corrected as in spec §5.3).

The unknown is the payload mass Delta_m of each AUV (spec §2; paper Eqs. 48-51 with errata 20-22: a
signed delta_M = diag(dm, dm, dm r_p^2) and its rigid-body Coriolis dm C_B(nu)). With the estimate
Delta^ (kg) and B = diag(1, 1, r_p^2)::

    M^ = M + Delta^ B,   C^(nu) = C(nu) + Delta^ C_B(nu),   C_B(nu) = [[0,0,-v],[0,0,u],[v,-u,0]]
    a_b = R^T (eta_r_ddot - W s - K sat(s / phi)) - r S nu         (Eq. 56 with -W s, errata 17/28;
                                                                    Eq. 57 sat, erratum 24)
    tau = M^ a_b + C^(nu) nu + D(nu) nu                            (certainty equivalence; Eq. 58 must use
                                                                    M^, not the unknown M~: erratum 25)
    Y   = B a_b + C_B(nu) nu                                       (regressor)
    Delta^_dot = -(1/gamma_l) (R^T s)^T Y, projected on [lo, hi]   (Eq. 77, sign and vector form fixed:
                                                                    erratum 31; errata 29-30 for Eqs. 67-75)

The closed loop is M~ R^T (s_dot + W s + K sat) = -(Delta_m - Delta^) Y, and
V = 1/2 s_b^T M~ s_b + 1/2 gamma_l (Delta_m - Delta^)^2 is ultimately bounded (Theorem 1, "UUB").
Discretisation (spec §5.5 step 5): Delta^_{k+1} = Proj(Delta^_k + dt Delta^_dot_k), after tau_k.

Defaults (spec §0/§5.3 [choice]): phi = 0.05, gamma_l = 1e-6, projection [-200, 200] kg, Delta^(0) = 0.
``frozen_estimate`` (kg, scalar or (N,)) disables adaptation and holds Delta^ there: with the true
payload this is exactly the SMC-sat loop without payload (invariant I10).
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from .base import FleetState
from .sliding_mode import PAPER_K, PAPER_W, SlidingModeController

__all__ = ["AdaptiveSlidingModeController"]


class AdaptiveSlidingModeController(SlidingModeController):
    """ASMC of spec §5.3. ``estimate``: the payload estimate Delta^ (N,) in kg.

    Options (besides ``Lambda``, ``W``, ``K``, ``phi`` of the SMC; ``switch`` is fixed to "sat"):
    ``gamma_l`` (adaptation gain 1/gamma_l), ``bounds`` (projection interval, kg), ``estimate_init`` (kg),
    ``frozen_estimate`` (None, or kg: no adaptation), ``gyration_radius`` (r_p of B, m; default the
    nominal ``config.vehicle.payload_gyration_radius``).
    """

    name: ClassVar[str] = "asmc"
    _COMMON: ClassVar[dict[str, Any]] = {
        "Lambda": (1.0, 1.0, 1.0),
        "switch": "sat",
        "phi": 0.05,
        "gamma_l": 1e-6,
        "bounds": (-200.0, 200.0),
        "estimate_init": 0.0,
        "frozen_estimate": None,
        "gyration_radius": None,
    }
    PRESETS: ClassVar[dict[str, dict[str, Any]]] = {
        "paper": {**_COMMON, "W": PAPER_W, "K": PAPER_K},
        "tuned": {**_COMMON, "W": tuple(10 * w for w in PAPER_W), "K": tuple(10 * k for k in PAPER_K)},
    }

    def _setup(self) -> None:
        super()._setup()
        if self.switch != "sat":
            raise ValueError("the adaptive SMC uses the sat boundary layer (switch='sat')")
        p = self.params
        self.gamma_l = float(p["gamma_l"])
        if self.gamma_l <= 0:
            raise ValueError("gamma_l must be > 0")
        self.bounds = (float(p["bounds"][0]), float(p["bounds"][1]))
        rp = self.vehicle.payload_gyration_radius if p["gyration_radius"] is None else float(p["gyration_radius"])
        self.B = np.array([1.0, 1.0, rp * rp])
        self.frozen = p["frozen_estimate"] is not None
        self._estimate = np.zeros(self.n)

    def reset(self, seed: int | None = None) -> None:
        super().reset(seed)
        p = self.params
        init = p["frozen_estimate"] if p["frozen_estimate"] is not None else p["estimate_init"]
        self._estimate = np.broadcast_to(np.asarray(init, float), (self.n,)).copy()

    @property
    def estimate(self) -> np.ndarray:
        """Payload estimate Delta^ per AUV (N,), kg."""
        return self._estimate.copy()

    def compute_tau(self, st: FleetState) -> np.ndarray:
        a_b, s = self.body_acceleration(st)
        self.s = s
        nu = st.nu
        C, D = self.model_terms(nu)
        u, v, r = nu[:, 0], nu[:, 1], nu[:, 2]
        cb_nu = np.stack([-v * r, u * r, np.zeros_like(u)], axis=-1)  # C_B(nu) nu
        dhat = self._estimate
        tau = (self.M + dhat[:, None] * self.B) * a_b + np.einsum("nij,nj->ni", C + D, nu) + dhat[:, None] * cb_nu
        if not self.frozen:
            Y = self.B * a_b + cb_nu  # regressor (N, 3)
            s_b = np.einsum("nji,nj->ni", st.R, s)  # R^T s
            rate = -np.sum(s_b * Y, axis=1) / self.gamma_l
            self._estimate = np.clip(dhat + self.dt * rate, *self.bounds)
        return tau
