"""The core's one integrator: the classical fourth-order Runge-Kutta step (spec §5.5), compiled.

``make_rk4(deriv)`` returns a compiled ``step(x, t, h, args, work)`` that advances the flat float64 state
``x`` (n,) in place by ``h`` for the right-hand side ``deriv(x, t, args, out)``, which writes dx/dt into
``out``. ``args`` is whatever tuple the right-hand side needs; ``work`` is caller-owned scratch of shape
(5, n), so a step allocates nothing. The plant (``vehicle.plant_rhs``), the consensus
(``consensus.consensus_rhs``) and the virtual leader (``consensus.leader_rhs``) each get their stepper from
here::

    k1 = f(x, t), k2 = f(x + h/2 k1, t + h/2), k3 = f(x + h/2 k2, t + h/2), k4 = f(x + h k3, t + h)
    x <- x + (h / 6) (k1 + 2 (k2 + k3) + k4)
"""

from __future__ import annotations

from collections.abc import Callable

from .jit import njit

__all__ = ["make_rk4"]


def make_rk4(deriv: Callable) -> Callable:
    """Compiled RK4 stepper for the compiled right-hand side ``deriv(x, t, args, out)``."""

    @njit
    def rk4_step(x, t, h, args, work) -> None:
        n = x.shape[0]
        k1, k2, k3, k4, y = work[0], work[1], work[2], work[3], work[4]
        half = 0.5 * h
        deriv(x, t, args, k1)
        for i in range(n):
            y[i] = x[i] + half * k1[i]
        deriv(y, t + half, args, k2)
        for i in range(n):
            y[i] = x[i] + half * k2[i]
        deriv(y, t + half, args, k3)
        for i in range(n):
            y[i] = x[i] + h * k3[i]
        deriv(y, t + h, args, k4)
        sixth = h / 6.0
        for i in range(n):
            x[i] = x[i] + sixth * (k1[i] + 2.0 * (k2[i] + k3[i]) + k4[i])

    return rk4_step
