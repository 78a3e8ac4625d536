"""Passivity-based formation controller (paper Eqs. 20-31, corrected as in spec §5.1).

Wang et al. / Arcak / Ihle-Arcak-Fossen structure. With the env's formation reference (designation
vector l_i, Eqs. 20-22 with errata 10-11: the rotation uses the path tangent angle) and
eta~ = eta - eta_d (heading wrapped), eta~_dot = R nu - eta_d_dot::

    tau_bar_i = M_eta eta_d_ddot + (C_eta + D_eta) eta_d_dot - K_d eta~_dot + alpha_i        (Eq. 31, erratum 14:
                                                                                     M_eta (v0_dot + f_ddot))
    alpha_i = -[ a_i0 phi(eta~_i) + sum_j a_ij(t) phi(eta~_i - eta~_j) ]                      (Eq. 26)
    phi(z) = K_p * z_max * tanh(z / z_max) per axis (linear where z_max = inf)              (spec [choice])
    tau_i = R^T tau_bar_i = M R^T eta_d_ddot + (C(nu) - r M S) R^T eta_d_dot + D(nu) R^T eta_d_dot
            + R^T (-K_d eta~_dot + alpha_i)                                               (errata 1-3)

Closed loop (invariant I11): M_eta eta~_ddot + (C_eta + D_eta + K_d) eta~_dot = alpha, passive from
alpha to eta~_dot. Eq. 27's e_i = eta~_dot (erratum 13: v_0,i is the reference FRP velocity).

Neighbour terms: eta~_j is computed from j's last received acoustic message (``infos[i]["messages"]``,
valid and not older than ``message_timeout``) as eta_j - eta_d,j(theta_j) with j's public designation
vector, after dead-reckoning the message over its age (see ``BaseController.neighbour_errors``). The
leader term uses a_i0 = the config's ``leader_access`` (the controller cannot see theta_0, so the
paper's range rule |theta_i - theta_0| < R for j = 0, which never binds in the paper scenarios, is not
applied to it).

Presets: ``"paper"``: K_d = diag(2, 1, 1) (paper) with the spec's saturated spring K_p = (0.5, 0.5,
2000), z_max = (50 m, 50 m, inf) (the paper gives no K_p, spec §5.1 [choice]). ``"tuned"``: stronger
damping and springs that converge faster on the paper circle (documented in ``baselines/README.md``).
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from .base import BaseController, FleetState, smooth_sat

__all__ = ["PassivityController"]


class PassivityController(BaseController):
    """Passivity-based controller of spec §5.1. Options: ``K_d``, ``K_p``, ``z_max`` (3 entries each),
    ``neighbours`` (bool: use the inter-vehicle coupling), ``message_timeout`` (s, None: the env's)."""

    name: ClassVar[str] = "passivity"
    PRESETS: ClassVar[dict[str, dict[str, Any]]] = {
        "paper": {
            "K_d": (2.0, 1.0, 1.0),
            "K_p": (0.5, 0.5, 2000.0),
            "z_max": (50.0, 50.0, np.inf),
            "neighbours": True,
            "message_timeout": None,
        },
        "tuned": {
            "K_d": (1000.0, 1000.0, 4000.0),
            "K_p": (50.0, 50.0, 4000.0),
            "z_max": (30.0, 30.0, np.inf),
            "neighbours": True,
            "message_timeout": None,
        },
    }

    def _setup(self) -> None:
        p = self.params
        self.K_d = np.broadcast_to(np.asarray(p["K_d"], float), (3,)).copy()
        self.K_p = np.broadcast_to(np.asarray(p["K_p"], float), (3,)).copy()
        self.z_max = np.broadcast_to(np.asarray(p["z_max"], float), (3,)).copy()
        self.alpha = np.zeros((self.n, 3))

    def phi(self, z: np.ndarray) -> np.ndarray:
        """Saturated coordination spring phi(z) = K_p z_max tanh(z / z_max) (spec §5.1 [choice])."""
        return self.K_p * smooth_sat(z, self.z_max)

    def compute_tau(self, st: FleetState) -> np.ndarray:
        e = st.eta_err
        alpha = -self.leader_access[:, None] * self.phi(e)
        if self.params["neighbours"] and self.n > 1:
            ej, a = self.neighbour_errors(st, self.params["message_timeout"])
            diff = e[:, None, :] - ej
            diff[..., 2] = np.angle(np.exp(1j * diff[..., 2]))  # wrapped heading difference
            alpha -= np.einsum("ij,ijk->ik", a, self.phi(diff))
        self.alpha = alpha
        R = st.R
        nu = st.nu
        C, D = self.model_terms(nu)
        vd_b = np.einsum("nji,nj->ni", R, st.eta_d_dot)  # R^T eta_d_dot
        ad_b = np.einsum("nji,nj->ni", R, st.eta_d_ddot)  # R^T eta_d_ddot
        r = nu[:, 2]
        # - r M S x = - r M [-x2, x1, 0] = r [m11 x2, -m22 x1, 0]
        rms = np.stack([r * self.M[0] * vd_b[:, 1], -r * self.M[1] * vd_b[:, 0], np.zeros_like(r)], axis=-1)
        fb = np.einsum("nji,nj->ni", R, -self.K_d * st.eta_err_dot + alpha)
        return self.M * ad_b + np.einsum("nij,nj->ni", C + D, vd_b) + rms + fb
