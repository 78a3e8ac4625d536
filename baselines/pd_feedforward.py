"""A practitioner's reference: velocity-vector (LOS-type) guidance + feed-forward speed / heading loops.

Not from the paper: this is the simple, well-tuned controller a marine-robotics engineer would write
first, to calibrate how good the paper's controllers (and learned policies) really are. It uses the
same nominal model (spec §1.3) for feed-forward and works in both action modes (in ``thrust_yaw`` mode
the sway force is simply not commanded) and under actuator limits.

Per AUV, with e = p - p_d (earth frame, the env's formation slot) and the reference eta_d_dot,
eta_d_ddot (spec §4.4-4.5):

1. guidance: v_cmd = p_d_dot - U_c e / sqrt(|e|^2 + Delta^2)   (a saturated P term: at most U_c m/s,
   slope U_c / Delta near the slot);
2. course: psi_cmd = atan2(v_cmd) - beta, with the side-slip beta = atan2(v, u) (course, not heading,
   so that a turning vehicle does not keep a lateral offset);
3. heading loop: r_cmd = psi_d_dot - k_psi wrap(psi - psi_cmd) (clipped to +- r_max), then
   N = m33 (psi_d_ddot - k_r (r - r_cmd)) + [C(nu) nu + D(nu) nu]_N;
4. speed loop: u_cmd = v_cmd . (cos psi, sin psi), feed-forward u_dot_ff = p_d_ddot . (cos psi, sin psi),
   X = m11 (u_dot_ff - k_u (u - u_cmd)) + [C nu + D nu]_X;
5. sway (``force`` mode only): Y = m22 (-k_v (v - v_cmd_lat)) + [C nu + D nu]_Y.

Presets: ``"tuned"`` (the default env: dt 0.5 s, actuator limits, acoustic comms) and ``"paper"``
(identical gains: the reference has no printed gains; the name exists for the uniform preset API).
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from auv_formation_env.core.paths import wrap_angle

from .base import BaseController, FleetState

__all__ = ["PDFeedforwardController"]

_TUNED: dict[str, Any] = {
    "U_c": 0.8,  # m/s, largest guidance correction speed
    "Delta": 8.0,  # m, guidance softening length (slope U_c / Delta 1/s near the slot)
    "k_psi": 0.4,  # 1/s, heading error -> yaw-rate command
    "r_max": 0.3,  # rad/s
    "k_r": 0.6,  # 1/s, yaw-rate loop
    "k_u": 0.3,  # 1/s, surge-speed loop
    "k_v": 0.3,  # 1/s, sway-speed loop (force mode)
    "sideslip": True,  # course (heading minus side-slip) instead of heading
}


class PDFeedforwardController(BaseController):
    """Guidance + feed-forward speed/heading controller (see the module docstring)."""

    name: ClassVar[str] = "pd"
    per_vehicle: ClassVar[bool] = True  # each vehicle's law reads its own state and slot reference only
    PRESETS: ClassVar[dict[str, dict[str, Any]]] = {"paper": dict(_TUNED), "tuned": dict(_TUNED)}

    def compute_tau(self, st: FleetState) -> np.ndarray:
        p = self.params
        e = st.eta_err[:, :2]
        vd = st.eta_d_dot[:, :2]
        ad = st.eta_d_ddot[:, :2]
        dist = np.sqrt(np.sum(e * e, axis=1) + p["Delta"] ** 2)
        v_cmd = vd - p["U_c"] * e / dist[:, None]
        psi = st.eta[:, 2]
        nu = st.nu
        u, v, r = nu[:, 0], nu[:, 1], nu[:, 2]
        c, s = np.cos(psi), np.sin(psi)
        beta = np.arctan2(v, np.maximum(u, 0.1)) if p["sideslip"] else 0.0
        speed = np.hypot(v_cmd[:, 0], v_cmd[:, 1])
        psi_cmd = np.where(speed > 1e-3, np.arctan2(v_cmd[:, 1], v_cmd[:, 0]), st.eta_d[:, 2]) - beta
        r_cmd = np.clip(st.eta_d_dot[:, 2] - p["k_psi"] * wrap_angle(psi - psi_cmd), -p["r_max"], p["r_max"])
        u_cmd = v_cmd[:, 0] * c + v_cmd[:, 1] * s
        v_lat = -v_cmd[:, 0] * s + v_cmd[:, 1] * c
        u_dot_ff = ad[:, 0] * c + ad[:, 1] * s
        C, D = self.model_terms(nu)
        hydro = np.einsum("nij,nj->ni", C + D, nu)
        tau = np.empty((len(e), 3))
        tau[:, 0] = self.M[0] * (u_dot_ff - p["k_u"] * (u - u_cmd)) + hydro[:, 0]
        if self.action_mode == "force":
            tau[:, 1] = self.M[1] * (-p["k_v"] * (v - v_lat)) + hydro[:, 1]
        else:
            tau[:, 1] = 0.0
        tau[:, 2] = self.M[2] * (st.eta_d_ddot[:, 2] - p["k_r"] * (r - r_cmd)) + hydro[:, 2]
        return tau
