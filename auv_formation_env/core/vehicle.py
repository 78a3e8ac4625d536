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

The compiled right-hand side :func:`plant_rhs` works on a flat state of V vehicles (6 V,) laid out
component by component, ``x, y, psi, u, v, r`` (m, m, rad, m/s, m/s, rad/s) each over all V vehicles, and
forces ``tau`` (3 V,) = ``X, Y, N`` (N, N, N m) likewise: one copy's fleet, or the fleets of a chunk of
copies at once (the batched step, ``core.physics``; the loop over vehicles vectorises with the core's own
sin/cos, ``core.mathfn``); :data:`plant_rk4` is its
stepper from the core's one RK4 (``core.rk4``). The array functions
``state_derivative``/``rk4_step`` evaluate the same kernels on component-first (6, B, N) arrays, and the
matrix helpers (``coriolis_matrix`` ...) take ``nu`` as ``(..., 3)`` (baselines, tests).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from .jit import njit
from .mathfn import sincos
from .rk4 import make_rk4

__all__ = [
    "VehicleParams",
    "coriolis_matrix",
    "damping_matrix",
    "kinetic_energy",
    "hydro_coefficients",
    "inverse_mass",
    "mass_diagonal",
    "plant_rhs",
    "plant_rk4",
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
            "Yuv": ("<= 0 (kg/m: sway damping in forward motion must dissipate)", lambda x: x <= 0),
            "Nur": ("<= 0 (kg m/rad: yaw damping in forward motion must dissipate)", lambda x: x <= 0),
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


def hydro_coefficients(params: VehicleParams) -> np.ndarray:
    """The nine nonzero Table-6 force coefficients of :meth:`VehicleParams.force_coefficients`, (9,):
    [X_uu, X_vr + m, Y_vv, Y_uv, Y_ur - m, N_vv, N_rr, N_uv, N_ur] (the order ``plant_rhs`` reads)."""
    c = params.force_coefficients()
    return np.array([c[0, 0], c[3, 0], c[1, 1], c[4, 1], c[5, 1], c[1, 2], c[2, 2], c[4, 2], c[5, 2]])


@njit
def inverse_mass(m_diag: np.ndarray, rp2: float, dm: np.ndarray, minv: np.ndarray) -> None:
    """minv (N, 3) = 1 / diag(M + delta_M) with the payload dm (N,) (kg) at gyration radius^2 rp2 (spec §2)."""
    for i in range(dm.shape[0]):
        minv[i, 0] = 1.0 / (m_diag[0] + dm[i])
        minv[i, 1] = 1.0 / (m_diag[1] + dm[i])
        minv[i, 2] = 1.0 / (m_diag[2] + dm[i] * rp2)


@njit
def plant_rhs(x: np.ndarray, t: float, args: tuple, out: np.ndarray) -> None:
    """d/dt of the state x (6 V,) of V vehicles, component by component: x[k V + i] is component k of
    vehicle i, k over [x, y, psi, u, v, r] (m, m, rad, m/s, m/s, rad/s); out has the same layout.

    ``args`` = (tau (3 V,) N/N m, minv (3 V,), dm (V,) kg, hc (9,) from ``hydro_coefficients``,
    current (2 V,) earth-frame m/s at each vehicle, has_current), tau, minv and current component by
    component too. The loop over vehicles vectorises in this layout, with the current loaded whatever
    ``has_current`` says and LLVM allowed enough run-time overlap checks (``core.jit.LLVM_OPTIONS``); laid
    out vehicle by vehicle, with tau (V, 3), it ran scalar (LLVM versioned it on the run-time row length
    being 1). Kinematics (Eq. 2) use the velocity over ground nu;
    kinetics (Eq. 1) use nu_r = nu - R^T v_c, nu_dot = nu_r_dot - r S nu_c, and the Table-6 force sum::

        X = Xuu u|u| + (Xvr + m) v r                       (+ dm v r, payload Coriolis)
        Y = Yvv v|v| + Yuv u v + (Yur - m) u r             (- dm u r)
        N = Nvv v|v| + Nrr r|r| + Nuv u v + Nur u r
    """
    tau, minv, dm, hc, current, has_current = args
    n = dm.shape[0]
    for i in range(n):
        psi, u, v, r = x[2 * n + i], x[3 * n + i], x[4 * n + i], x[5 * n + i]
        s, c = sincos(psi)
        out[i] = c * u - s * v
        out[n + i] = s * u + c * v
        out[2 * n + i] = r
        cx, cy = current[i], current[n + i]  # loaded unconditionally: a conditional load blocks vectorising
        nuc_u = c * cx + s * cy if has_current else 0.0
        nuc_v = c * cy - s * cx if has_current else 0.0
        ur = u - nuc_u if has_current else u
        vr = v - nuc_v if has_current else v
        uu, vv, rr = ur * abs(ur), vr * abs(vr), r * abs(r)
        f_vr, f_uv, f_ur = vr * r, ur * vr, ur * r
        fx = hc[0] * uu + hc[1] * f_vr + tau[i] + dm[i] * f_vr
        fy = hc[2] * vv + hc[3] * f_uv + hc[4] * f_ur + tau[n + i] - dm[i] * f_ur
        fn = hc[5] * vv + hc[6] * rr + hc[7] * f_uv + hc[8] * f_ur + tau[2 * n + i]
        out[3 * n + i] = fx * minv[i] + r * nuc_v
        out[4 * n + i] = fy * minv[n + i] - r * nuc_u
        out[5 * n + i] = fn * minv[2 * n + i]


plant_rk4 = make_rk4(plant_rhs)


class DynamicsCoefficients:
    """Per-agent constants of the right-hand side for the array functions below (tests, tools).

    ``hc`` (9,) the Table-6 force coefficients; ``minv`` (B, N, 3) the inverse of diag(M~); ``dm`` (B, N)
    the payload (kg), which also multiplies the payload's rigid-body Coriolis force.
    """

    __slots__ = ("dm", "hc", "minv")

    def __init__(self, params: VehicleParams, dm: np.ndarray) -> None:
        self.hc = hydro_coefficients(params)
        self.dm = np.array(dm, dtype=float)
        self.minv = 1.0 / mass_diagonal(params, self.dm)


@njit
def _rhs_batch(x, tau, minv, dm, hc, current, has_current, out) -> None:
    for b in range(x.shape[0]):
        plant_rhs(x[b], 0.0, (tau[b], minv[b], dm[b], hc, current[b], has_current), out[b])


@njit
def _rk4_batch(x, tau, minv, dm, hc, current, has_current, h, work) -> None:
    for b in range(x.shape[0]):
        plant_rk4(x[b], 0.0, h, (tau[b], minv[b], dm[b], hc, current[b], has_current), work)


def _batch_args(x: np.ndarray, tau: np.ndarray, k: DynamicsCoefficients, current: np.ndarray | None) -> tuple:
    """Component-first (6, B, N) / (3, B, N) / (2, B, 1) arrays to the kernels' per-copy layout (B, c N):
    copy by copy, component by component (``plant_rhs``)."""
    b, n = x.shape[1], x.shape[2]

    def per_copy(a: np.ndarray) -> np.ndarray:  # (c, B, N) -> (B, c N)
        return np.ascontiguousarray(np.asarray(a, dtype=float).transpose(1, 0, 2)).reshape(b, -1)

    minv = per_copy(np.broadcast_to(k.minv, (b, n, 3)).transpose(2, 0, 1))
    dm = np.ascontiguousarray(np.broadcast_to(k.dm, (b, n)))
    cur = np.zeros((b, 2 * n)) if current is None else per_copy(np.broadcast_to(current, (2, b, n)))
    return per_copy(x), per_copy(tau), minv, dm, k.hc, cur, current is not None


def _from_copies(xb: np.ndarray, b: int, n: int) -> np.ndarray:
    """(B, 6 N) per-copy state back to component-first (6, B, N)."""
    return xb.reshape(b, 6, n).transpose(1, 0, 2).copy()


def state_derivative(
    x: np.ndarray, tau: np.ndarray, k: DynamicsCoefficients, current: np.ndarray | None
) -> np.ndarray:
    """Time derivative of the fleet state, component-first: ``x`` (6, B, N) = rows x, y, psi, u, v, r,
    ``tau`` (3, B, N), ``current`` (2, B, 1) earth-frame (m/s) or None (evaluates :func:`plant_rhs`)."""
    args = _batch_args(x, tau, k, current)
    out = np.empty_like(args[0])
    _rhs_batch(*args, out)
    return _from_copies(out, x.shape[1], x.shape[2])


def rk4_step(
    x: np.ndarray,
    tau: np.ndarray,
    k: DynamicsCoefficients,
    current: np.ndarray | None,
    h: float,
) -> np.ndarray:
    """One RK4 step of length ``h`` (s) with ``tau`` and the current held (ZOH, spec §5.5); shapes as in
    :func:`state_derivative`; the simulator's own stepper :data:`plant_rk4`."""
    args = _batch_args(x, tau, k, current)
    xb = args[0]
    _rk4_batch(*args, float(h), np.empty((5, xb.shape[1])))
    return _from_copies(xb, x.shape[1], x.shape[2])
