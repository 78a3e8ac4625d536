"""3-DOF (surge, sway, yaw) marine-craft dynamics, batched over ``(batch, agents)``.

Implements the body-frame model of the spec §1.2-1.3 (paper Eqs. 1-9, with the errata of spec §8,
items 1-7), in Fossen's notation::

    eta_dot = R(psi) nu                                    (paper Eq. 2, 7)
    M nu_r_dot + C(nu_r) nu_r + D(nu_r) nu_r = tau         (paper Eq. 1, body frame)
    M = M_RB + M_A = diag(m11, m22, m33)

with ``nu_r = nu - R(psi)^T v_c`` the velocity relative to an irrotational ocean current ``v_c``
(earth frame), held constant over one integration step (Fossen 2011, Property 8.1: with a current that
is constant in {n}, the rigid-body terms may be written in ``nu_r``). The Table-6 coefficients follow
Prestero's total-coefficient convention, so Fossen's C_A is *not* added on top of them (spec §1.2).

A payload ``dm`` (kg) rigidly attached at the CG changes ``M -> M + diag(dm, dm, dm r_p^2)`` and adds
its rigid-body Coriolis ``dm C_B(nu)`` (spec §2, corrected paper Eqs. 48-51).

The integrator works on a fleet state ``x`` stored component-first, ``(6, B, N)`` = rows
``x, y, psi, u, v, r`` (m, m, rad, m/s, m/s, rad/s), and forces ``tau`` ``(3, B, N)`` = ``X, Y, N``
(N, N, N m). The matrix helpers (``coriolis_matrix`` ...) take ``nu`` as ``(..., 3)``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

__all__ = [
    "VehicleParams",
    "coriolis_matrix",
    "damping_matrix",
    "kinetic_energy",
    "mass_diagonal",
    "rk4_step",
    "state_derivative",
]


@dataclass(frozen=True)
class VehicleParams:
    """Hydrodynamic parameters of one AUV (SNAME names, paper Table 6, Infante class).

    Units: kg, m, kg m^2; quadratic coefficients in kg/m (or kg m^2/rad^2), cross terms in kg or
    kg/rad. ``Iz`` is not in Table 6: the spec's choice m (L/4)^2 (spec §1.4) is the default.
    """

    m: float = 2234.5  # mass (kg)
    L: float = 4.215  # length (m)
    Iz: float | None = None  # yaw inertia (kg m^2); None -> m (L/4)^2 = 2481.16
    Xudot: float = -141.9  # kg
    Yvdot: float = -1715.4  # kg
    Nrdot: float = -1349.0  # kg m^2/rad
    Xuu: float = -35.4  # kg/m
    Yvv: float = -667.5  # kg/m
    Nrr: float = -310.0  # kg m^2/rad^2
    Nvv: float = 433.8  # kg
    Xvr: float = 1715.4  # kg/rad (total: added mass only, = -Yvdot)
    Yur: float = 103.4  # kg/rad (total: added-mass cross term and fin lift)
    Nur: float = -1427.0  # kg m/rad
    Yuv: float = -346.76  # kg/m
    Nuv: float = -686.08  # kg (total: body and fin lift and Munk moment)
    payload_gyration_radius: float = 0.0  # r_p (m): payload yaw inertia dm r_p^2 (spec §2)

    def __post_init__(self) -> None:
        """Strict types and the signs the model needs; every error names the field and what is allowed."""
        rules = {  # field: (allowed, test); every field must also be a finite real number
            "m": ("> 0 (kg)", lambda x: x > 0),
            "L": ("> 0 (m)", lambda x: x > 0),
            "Iz": ("> 0 (kg m^2), or None for m (L/4)^2", lambda x: x > 0),
            "Xuu": ("< 0 (kg/m: quadratic surge damping must dissipate)", lambda x: x < 0),
            "Yvv": ("< 0 (kg/m: quadratic sway damping must dissipate)", lambda x: x < 0),
            "Nrr": ("< 0 (kg m^2/rad^2: quadratic yaw damping must dissipate)", lambda x: x < 0),
            "payload_gyration_radius": (">= 0 (m)", lambda x: x >= 0),
        }
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if value is None and f.name == "Iz":
                continue
            allowed, test = rules.get(f.name, ("", lambda x: True))
            what = f"a finite real number {allowed}".rstrip()
            if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)):
                raise TypeError(f"VehicleParams.{f.name} must be {what}, got {type(value).__name__} {value!r}")
            if not math.isfinite(value) or not test(value):
                raise ValueError(f"VehicleParams.{f.name} must be {what}, got {value!r}")
        derived = {"Iz_value": self.Iz_value, "m11 = m - Xudot": self.m11, "m22 = m - Yvdot": self.m22,
                   "m33 = Iz - Nrdot": self.m33}
        for name, value in derived.items():
            if not (math.isfinite(value) and value > 0):
                raise ValueError(
                    f"VehicleParams: {name} = {value!r} must be finite and > 0 (the rigid-body plus added mass M "
                    f"must be positive definite; Xudot, Yvdot, Nrdot are usually < 0), got m = {self.m!r}, "
                    f"Xudot = {self.Xudot!r}, Yvdot = {self.Yvdot!r}, Iz = {self.Iz!r}, Nrdot = {self.Nrdot!r}"
                )

    # --- derived constants (spec §1.3, invariant I0) -------------------------------------------
    @property
    def Iz_value(self) -> float:
        """Yaw inertia I_z (kg m^2); m (L/4)^2 when not given (spec §1.4)."""
        return self.m * (self.L / 4.0) ** 2 if self.Iz is None else float(self.Iz)

    @property
    def m11(self) -> float:
        """m - X_udot (kg)."""
        return self.m - self.Xudot

    @property
    def m22(self) -> float:
        """m - Y_vdot (kg)."""
        return self.m - self.Yvdot

    @property
    def m33(self) -> float:
        """I_z - N_rdot (kg m^2)."""
        return self.Iz_value - self.Nrdot

    @property
    def Xvr_lift(self) -> float:
        """X_vr^L = X_vr + Y_vdot: lift part of the surge cross term (spec §1.3)."""
        return self.Xvr + self.Yvdot

    @property
    def Yur_lift(self) -> float:
        """Y_ur^L = Y_ur - X_udot (kg/rad), 245.30 for Table 6."""
        return self.Yur - self.Xudot

    @property
    def Nuv_lift(self) -> float:
        """N_uv^L = N_uv - (Y_vdot - X_udot) (kg), 887.42 for Table 6."""
        return self.Nuv - (self.Yvdot - self.Xudot)

    def force_coefficients(self) -> np.ndarray:
        """Coefficients (6, 3) mapping ``[u|u|, v|v|, r|r|, v r, u v, u r]`` to ``[X, Y, N]`` (N, N m).

        This is ``-(C(nu) + D(nu)) nu`` written as the Table-6 force sum (spec §1.2)::

            X = Xuu u|u| + (Xvr + m) v r
            Y = Yvv v|v| + Yuv u v + (Yur - m) u r
            N = Nvv v|v| + Nrr r|r| + Nuv u v + Nur u r
        """
        coef = np.zeros((6, 3))
        coef[0, 0] = self.Xuu
        coef[3, 0] = self.Xvr + self.m
        coef[1, 1] = self.Yvv
        coef[4, 1] = self.Yuv
        coef[5, 1] = self.Yur - self.m
        coef[1, 2] = self.Nvv
        coef[2, 2] = self.Nrr
        coef[4, 2] = self.Nuv
        coef[5, 2] = self.Nur
        return coef


def mass_diagonal(params: VehicleParams, dm: np.ndarray | float = 0.0) -> np.ndarray:
    """Diagonal of M~ = M + delta_M, shape ``dm.shape + (3,)`` (kg, kg, kg m^2) (spec §2, Eq. 48-49)."""
    dm = np.asarray(dm, dtype=float)
    rp2 = params.payload_gyration_radius**2
    return np.stack([params.m11 + dm, params.m22 + dm, params.m33 + dm * rp2], axis=-1)


def coriolis_matrix(params: VehicleParams, nu: np.ndarray, dm: np.ndarray | float = 0.0) -> np.ndarray:
    """C~(nu) = C_RB + C_A + dm C_B, shape ``(..., 3, 3)``, skew-symmetric (spec §1.3, §2)."""
    nu = np.asarray(nu, dtype=float)
    dm = np.asarray(dm, dtype=float)
    u, v = nu[..., 0], nu[..., 1]
    c = np.zeros(nu.shape[:-1] + (3, 3))
    c[..., 0, 2] = -(params.m22 + dm) * v
    c[..., 1, 2] = (params.m11 + dm) * u
    c[..., 2, 0] = -c[..., 0, 2]
    c[..., 2, 1] = -c[..., 1, 2]
    return c


def damping_matrix(params: VehicleParams, nu: np.ndarray) -> np.ndarray:
    """D(nu) = D_NL, shape ``(..., 3, 3)``: the Table-6 terms less their added-mass parts (spec §1.3)."""
    nu = np.asarray(nu, dtype=float)
    u, v, r = nu[..., 0], nu[..., 1], nu[..., 2]
    d = np.zeros(nu.shape[:-1] + (3, 3))
    d[..., 0, 0] = -params.Xuu * np.abs(u)
    d[..., 0, 2] = -params.Xvr_lift * v
    d[..., 1, 1] = -(params.Yvv * np.abs(v) + params.Yuv * u)
    d[..., 1, 2] = -params.Yur_lift * u
    d[..., 2, 1] = -(params.Nvv * np.abs(v) + params.Nuv_lift * u)
    d[..., 2, 2] = -(params.Nrr * np.abs(r) + params.Nur * u)
    return d


def kinetic_energy(params: VehicleParams, nu: np.ndarray, dm: np.ndarray | float = 0.0) -> np.ndarray:
    """T = 1/2 nu^T M~ nu (J), shape ``nu.shape[:-1]``."""
    nu = np.asarray(nu, dtype=float)
    return 0.5 * np.sum(mass_diagonal(params, dm) * nu * nu, axis=-1)


class DynamicsCoefficients:
    """Per-agent constants of the right-hand side, rebuilt whenever a payload changes.

    ``coef_t`` (3, 6) maps the quadratic velocity features to forces; ``minv`` (3, B, N) is the
    inverse of diag(M~); ``dm`` (B, N) multiplies the payload's rigid-body Coriolis force.
    """

    __slots__ = ("coef_t", "dm", "minv", "has_payload")

    def __init__(self, params: VehicleParams, dm: np.ndarray) -> None:
        self.coef_t = np.ascontiguousarray(params.force_coefficients().T)
        self.dm = np.array(dm, dtype=float)
        self.minv = np.moveaxis(1.0 / mass_diagonal(params, self.dm), -1, 0).copy()
        self.has_payload = bool(np.any(self.dm != 0.0))


_PROD_A = np.array([4, 3, 3])  # rows of x holding v, u, u
_PROD_B = np.array([5, 4, 5])  # rows of x holding r, v, r  -> features v r, u v, u r


def state_derivative(
    x: np.ndarray, tau: np.ndarray, k: DynamicsCoefficients, current: np.ndarray | None
) -> np.ndarray:
    """Time derivative of the fleet state.

    Layout is component-first ("structure of arrays"): ``x`` is ``(6, B, N)`` = rows
    ``x, y, psi, u, v, r`` and ``tau`` is ``(3, B, N)``; every row is a contiguous (B, N) block, which
    measured 2-3.5x faster than the interleaved ``(B, N, 6)`` layout. ``current`` is the earth-frame
    current ``(2, B, 1)`` (m/s) or None for still water. Kinematics (Eq. 2) use the velocity over
    ground ``nu``; kinetics use ``nu_r = nu - R^T v_c`` and ``nu_dot = nu_r_dot - r S nu_c``.
    """
    c = np.cos(x[2])
    s = np.sin(x[2])
    u = x[3]
    v = x[4]
    out = np.empty_like(x)
    np.subtract(c * u, s * v, out=out[0])
    np.add(s * u, c * v, out=out[1])
    out[2] = x[5]
    if current is None:
        rel = x
    else:
        nuc_u = c * current[0] + s * current[1]
        nuc_v = c * current[1] - s * current[0]
        rel = x.copy()
        rel[3] -= nuc_u
        rel[4] -= nuc_v
    feats = np.empty((6,) + x.shape[1:])
    nu_r = rel[3:6]
    np.multiply(nu_r, np.abs(nu_r), out=feats[0:3])  # u|u|, v|v|, r|r|
    np.multiply(rel[_PROD_A], rel[_PROD_B], out=feats[3:6])  # v r, u v, u r
    forces = (k.coef_t @ feats.reshape(6, -1)).reshape(tau.shape)
    forces += tau
    if k.has_payload:
        # dm C_B(nu_r) nu_r = dm [-v r, u r, 0] moves to the right-hand side with a minus sign.
        forces[0] += k.dm * feats[3]
        forces[1] -= k.dm * feats[5]
    np.multiply(forces, k.minv, out=out[3:6])
    if current is not None:
        out[3] += x[5] * nuc_v
        out[4] -= x[5] * nuc_u
    return out


def rk4_step(
    x: np.ndarray,
    tau: np.ndarray,
    k: DynamicsCoefficients,
    current: np.ndarray | None,
    h: float,
) -> np.ndarray:
    """One classical Runge-Kutta step of length ``h`` (s), ``tau`` and the current held (ZOH, spec §5.5).

    Shapes as in :func:`state_derivative` (component-first).
    """
    k1 = state_derivative(x, tau, k, current)
    k2 = state_derivative(x + (0.5 * h) * k1, tau, k, current)
    k3 = state_derivative(x + (0.5 * h) * k2, tau, k, current)
    k4 = state_derivative(x + h * k3, tau, k, current)
    k2 += k3
    k2 *= 2.0
    k2 += k1
    k2 += k4
    k2 *= h / 6.0
    return x + k2
