"""The core's own tanh and sin/cos: plain float arithmetic that the compiler can vectorise, and that gives the
same bits on every machine.

glibc's ``tanh``, ``sin`` and ``cos`` are calls the compiler cannot vectorise, and their results depend on
the glibc version and on the CPU (glibc dispatches to FMA builds where the CPU has FMA). The kernels of the
batched step integrate the consensus and the plant of a whole chunk of copies at once (``core.sim``); there
the elementwise loops over vehicles vectorise with these functions inlined (a 4-wide AVX2 loop measured
2.5x faster per tanh than the libm-based one) and, more importantly, the chunk's independent vehicles fill
the pipeline where one copy's three vehicles left it waiting on dependent libm calls.

* :func:`tanh`: ``expm1(2|x|)`` from a Cody-Waite reduction by ln 2 and a degree-14 Taylor polynomial on
  ``|r| <= ln 2 / 2``, then ``e / (e + 2)`` with the sign of x. At most 3 ulp from the correctly rounded
  value (measured on 8 million samples from 1e-8 to 30, ``tests/test_mathfn.py``); absolute error below
  2.3e-16. NaN gives NaN, +-inf gives +-1, -0.0 gives -0.0. The scale 2^k of the reduction is built from
  the float's bits (:func:`_pow2_bits`).
* :func:`sincos`: reduction by pi/2 in three 33-bit parts and a tail (fdlibm's ``__ieee754_rem_pio2``
  constants; the products are exact for ``|x| < 2^20 pi / 2``, and the reduced angle stays within an ulp
  also next to the multiples of pi/2), fdlibm's ``__kernel_sin`` / ``__kernel_cos`` polynomials on ``|r| <= pi / 4``
  and the quadrant chosen without branches. At most 2 ulp (same test) for ``|x| <= MAX_ANGLE``; beyond it
  (a heading of more than 10^5 turns) the reduction loses accuracy gradually. NaN and +-inf give NaN.

No fused multiply-adds (numba contracts nothing without ``fastmath``), so the scalar and the vector code of
the same loop, and every CPU, give the same bits.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from llvmlite import ir
from numba import types
from numba.extending import intrinsic

from .jit import njit

__all__ = ["MAX_ANGLE", "sincos", "sincos_array", "tanh"]

# tanh -------------------------------------------------------------------------------------------------
_LN2_HI = 6.93147180369123816490e-01  # ln 2, its upper 32 bits (fdlibm)
_LN2_LO = 1.90821492927058770002e-10  # ln 2 - _LN2_HI
_INV_LN2 = 1.44269504088896338700e00
_TANH_ONE = 20.0  # |x| from which tanh(x) rounds to +-1 (1 - tanh(20) = 8.5e-18 < 2^-54)


@njit
def _expm1_reduced(r: float) -> float:
    """expm1(r) for |r| <= ln 2 / 2: r + r^2 (1/2! + r/3! + ... + r^12/14!) (truncation below 2^-60 r)."""
    p = 1.0 / 87178291200.0
    p = p * r + 1.0 / 6227020800.0
    p = p * r + 1.0 / 479001600.0
    p = p * r + 1.0 / 39916800.0
    p = p * r + 1.0 / 3628800.0
    p = p * r + 1.0 / 362880.0
    p = p * r + 1.0 / 40320.0
    p = p * r + 1.0 / 5040.0
    p = p * r + 1.0 / 720.0
    p = p * r + 1.0 / 120.0
    p = p * r + 1.0 / 24.0
    p = p * r + 1.0 / 6.0
    p = p * r + 0.5
    return r + (r * r) * p


_TWO52 = 4503599627370496.0  # 2^52: k + 2^52 holds an integer 0 <= k < 2^52 in its low mantissa bits
_TWO52_BITS = 0x4330000000000000  # the bits of 2^52


@intrinsic
def _pow2_bits(typingctx, k):
    """2^k, exactly, for an integer-valued float 0 <= k < 1024 (tanh's k is at most 58): the bits of k + 2^52
    minus those of 2^52 are k; (k + 1023) << 52 are the bits of 2^k. Plain LLVM operations on the float's bits,
    which vectorise (numba's own ``<<`` checks the shift count, and an integer conversion of a float does not
    vectorise on AVX2). Until 0.5.1 the product of 2^(2^j) over k's six bits (the same value, 1.2-1.3x slower
    a tanh)."""
    def codegen(context, builder, signature, args):
        i64 = ir.IntType(64)
        biased = builder.bitcast(builder.fadd(args[0], ir.Constant(ir.DoubleType(), _TWO52)), i64)
        exponent = builder.sub(biased, ir.Constant(i64, _TWO52_BITS - 1023))
        return builder.bitcast(builder.shl(exponent, ir.Constant(i64, 52)), ir.DoubleType())

    return types.float64(types.float64), codegen


if numba.config.DISABLE_JIT:

    def _pow2(k: float) -> float:
        """:func:`_pow2_bits` in plain Python: the same exact power of two."""
        return math.ldexp(1.0, int(k))
else:

    @njit
    def _pow2(k: float) -> float:
        """:func:`_pow2_bits` (callable from Python too, e.g. by ``tanh.py_func``)."""
        return _pow2_bits(k)


@njit
def tanh(x: float) -> float:
    """tanh(x) (module docstring: at most 3 ulp), branch-free."""
    a = abs(x)
    y = 2.0 * _TANH_ONE if a >= _TANH_ONE else 2.0 * a  # NaN stays NaN
    k = np.floor(y * _INV_LN2 + 0.5)
    r = (y - k * _LN2_HI) - k * _LN2_LO
    s = _pow2(k)
    e = s * _expm1_reduced(r) + (s - 1.0)  # expm1(y) = 2^k expm1(r) + 2^k - 1
    return math.copysign(e / (e + 2.0), x)


# sin, cos ---------------------------------------------------------------------------------------------
MAX_ANGLE = 1.6e6  # rad (2^20 pi / 2): the reduction by pi / 2 is exact below
_TWO_OVER_PI = 6.36619772367581382433e-01
_PIO2_1 = 1.57079632673412561417e00  # pi/2, first 33 bits (fdlibm)
_PIO2_2 = 6.07710050630396597660e-11  # the next 33 bits
_PIO2_3 = 2.02226624871116645580e-21  # the next 33 bits
_PIO2_3T = 8.47842766036889956997e-32  # pi/2 - (_PIO2_1 + _PIO2_2 + _PIO2_3)
_S1, _S2, _S3 = -1.66666666666666324348e-01, 8.33333333332248946124e-03, -1.98412698298579493134e-04
_S4, _S5, _S6 = 2.75573137070700676789e-06, -2.50507602534068634195e-08, 1.58969099521155010221e-10
_C1, _C2, _C3 = 4.16666666666666019037e-02, -1.38888888888741095749e-03, 2.48015872894767294178e-05
_C4, _C5, _C6 = -2.75573143513906633035e-07, 2.08757232129817482790e-09, -1.13596475577881948265e-11


@njit
def sincos(x: float) -> tuple[float, float]:
    """(sin x, cos x) (module docstring: at most 2 ulp for |x| <= MAX_ANGLE), branch-free."""
    n = np.floor(x * _TWO_OVER_PI + 0.5)
    r = (((x - n * _PIO2_1) - n * _PIO2_2) - n * _PIO2_3) - n * _PIO2_3T  # |r| <= pi/4 (+ rounding)
    z = r * r
    s = r + (z * r) * (_S1 + z * (_S2 + z * (_S3 + z * (_S4 + z * (_S5 + z * _S6)))))
    if z == 0.0:  # sin(-0) = -0
        s = r
    c = 1.0 - (0.5 * z - (z * z) * (_C1 + z * (_C2 + z * (_C3 + z * (_C4 + z * (_C5 + z * _C6))))))
    q = n - 4.0 * np.floor(n * 0.25)  # quadrant 0, 1, 2, 3 (NaN for a non-finite x)
    odd = q == 1.0 or q == 3.0
    sin_x = c if odd else s
    cos_x = s if odd else c
    if q >= 2.0:
        sin_x = -sin_x
    if q == 1.0 or q == 2.0:
        cos_x = -cos_x
    return sin_x, cos_x


@njit
def sincos_array(x, sin_out, cos_out) -> None:
    """sin_out, cos_out (V,) = :func:`sincos` of each x (V,): one loop that vectorises (measured 2.2 ns per angle
    over 144 angles against 10 ns with the two results interleaved in one (V, 2) array, which does not)."""
    for v in range(x.shape[0]):
        s, c = sincos(x[v])
        sin_out[v] = s
        cos_out[v] = c
