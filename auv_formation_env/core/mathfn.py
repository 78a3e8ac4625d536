"""The core's own tanh, sin/cos and atan2: plain float arithmetic that the compiler can vectorise, and that gives
the same bits on every machine.

glibc's ``tanh``, ``sin``, ``cos`` and ``atan2`` are calls the compiler cannot vectorise, and their results depend on
the glibc version and on the CPU (glibc dispatches to FMA builds where the CPU has FMA). The kernels of the
batched step integrate the consensus and the plant of a whole chunk of copies at once (``core.sim``); there
the elementwise loops over vehicles vectorise with these functions inlined (a 4-wide AVX2 loop measured
2.5x faster per tanh than the libm-based one) and, more importantly, the chunk's independent vehicles fill
the pipeline where one copy's three vehicles left it waiting on dependent libm calls.

* :func:`tanh`: ``expm1(2|x|)`` from a Cody-Waite reduction by ln 2 and a degree-14 Taylor polynomial on
  ``|r| <= ln 2 / 2`` (by Estrin's scheme since 0.6.3), then ``e / (e + 2)`` with the sign of x. At most 3
  ulp from the correctly rounded value (measured on 8 million samples from 1e-8 to 30,
  ``tests/test_mathfn.py``); absolute error below 2.3e-16. NaN gives NaN, +-inf gives +-1, -0.0 gives -0.0.
  The scale 2^k of the reduction is built from the float's bits (:func:`_pow2_bits`).
* :func:`sincos`: reduction by pi/2 in three 33-bit parts and a tail (fdlibm's ``__ieee754_rem_pio2``
  constants; the products are exact for ``|x| < 2^20 pi / 2``, and the reduced angle stays within an ulp
  also next to the multiples of pi/2), fdlibm's ``__kernel_sin`` / ``__kernel_cos`` polynomials on ``|r| <= pi / 4``
  and the quadrant chosen without branches. At most 2 ulp (same test) for ``|x| <= MAX_ANGLE``; beyond it
  (a heading of more than 10^5 turns) the reduction loses accuracy gradually. NaN and +-inf give NaN.
* :func:`atan2`: fdlibm's ``atan2`` (``e_atan2.c`` over ``s_atan.c``: t = |y / x| reduced to |r| < 7/16
  around 0, 1/2, 1, 3/2 or inf, a degree-11 polynomial in r^2, then the quadrant) with its branches turned
  into selects. At most 1.5 ulp from the correctly rounded value (the same test, 1.2 million pairs over every
  quadrant and ratios from 1e-300 to 1e300); glibc's atan2 is correctly rounded, and the two differ in the
  last bit for about one pair in ten. Signed zeros, infinities and NaN as in C99 (and glibc). Since 0.6.3 the
  path heading of the reference (``paths.path_heading``), whose loop over a chunk's agents it vectorises:
  glibc's call was 4-5 % of the batched step.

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

from .jit import njit, njit_inline

__all__ = ["MAX_ANGLE", "atan2", "sincos", "sincos_array", "tanh"]

# tanh -------------------------------------------------------------------------------------------------
_LN2_HI = 6.93147180369123816490e-01  # ln 2, its upper 32 bits (fdlibm)
_LN2_LO = 1.90821492927058770002e-10  # ln 2 - _LN2_HI
_INV_LN2 = 1.44269504088896338700e00
_TANH_ONE = 20.0  # |x| from which tanh(x) rounds to +-1 (1 - tanh(20) = 8.5e-18 < 2^-54)


_E2, _E3, _E4, _E5 = 0.5, 1.0 / 6.0, 1.0 / 24.0, 1.0 / 120.0  # 1/k!, the coefficients of _expm1_reduced
_E6, _E7, _E8, _E9 = 1.0 / 720.0, 1.0 / 5040.0, 1.0 / 40320.0, 1.0 / 362880.0
_E10, _E11, _E12 = 1.0 / 3628800.0, 1.0 / 39916800.0, 1.0 / 479001600.0
_E13, _E14 = 1.0 / 6227020800.0, 1.0 / 87178291200.0


@njit
def _expm1_reduced(r: float) -> float:
    """expm1(r) for |r| <= ln 2 / 2: r + r^2 (1/2! + r/3! + ... + r^12/14!) (truncation below 2^-60 r).

    The degree-12 polynomial in the parentheses by Estrin's scheme (pairs, then r^2, r^4, r^8): its longest
    chain of dependent operations is 8 long where Horner's was 24, and a vectorised tanh took 4.3 ns instead of
    5.4 (0.6.3; the bound of 3 ulp holds, and 0.3 % of the arguments of the ulp test change in the last bit).
    """
    r2 = r * r
    r4 = r2 * r2
    p01 = _E2 + _E3 * r
    p23 = _E4 + _E5 * r
    p45 = _E6 + _E7 * r
    p67 = _E8 + _E9 * r
    p89 = _E10 + _E11 * r
    p1011 = _E12 + _E13 * r
    q0 = p01 + p23 * r2
    q1 = p45 + p67 * r2
    q2 = p89 + p1011 * r2
    p = (q0 + q1 * r4) + (q2 + _E14 * r4) * (r4 * r4)
    return r + r2 * p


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


# atan2 -------------------------------------------------------------------------------------------------
# fdlibm's s_atan.c: atan(0.5), atan(1), atan(1.5), atan(inf), each as a double and its remainder, and the
# coefficients aT[0..10] of its polynomial on |r| < 7/16
_ATAN_HI = (4.63647609000806093515e-01, 7.85398163397448278999e-01, 9.82793723247329054082e-01,
            1.57079632679489655800e00)
_ATAN_LO = (2.26987774529616870924e-17, 3.06161699786838301793e-17, 1.39033110312309984516e-17,
            6.12323399573676603587e-17)
_AT0, _AT1, _AT2 = 3.33333333333329318027e-01, -1.99999999998764832476e-01, 1.42857142725034663711e-01
_AT3, _AT4, _AT5 = -1.11111104054623557880e-01, 9.09088713343650656196e-02, -7.69187620504482999495e-02
_AT6, _AT7, _AT8 = 6.66107313738753120669e-02, -5.83357013379057348645e-02, 4.97687799461593236017e-02
_AT9, _AT10 = -3.65315727442169155270e-02, 1.62858201153657823623e-02
_ATAN_BIG = 2.0**66  # fdlibm: atan(t) rounds to its atan(inf) from here on
_ATAN_HUGE = 2.0**60  # |y / x| from which atan2 is +-pi / 2 to the last bit
_PI = 3.1415926535897931160e00
_PI_LO = 1.2246467991473531772e-16  # pi - _PI
_PI_O_2 = 1.5707963267948965580e00
_PI_O_4 = 7.8539816339744827900e-01


if numba.config.DISABLE_JIT:

    def _ratio(a: float, b: float) -> float:
        """a / b for a, b >= 0 (or NaN) as compiled code divides (``error_model="numpy"``): inf or NaN for b = 0
        where plain Python raises."""
        if b == 0.0:
            return math.inf if a > 0.0 else math.nan
        return a / b
else:

    @njit
    def _ratio(a: float, b: float) -> float:
        """a / b (b = 0 gives inf or NaN: the core compiles with ``error_model="numpy"``)."""
        return a / b


@njit
def _atan_nonneg(t: float) -> float:
    """atan(t) for t >= 0 (or NaN): fdlibm's ``atan``, its reduction to |r| < 7/16 around 0, 1/2, 1, 3/2 or
    inf written as one formula r = (p t - q) / (u + v t) whose constants are chosen (each choice gives fdlibm's
    own operations: r = t, (2 t - 1) / (2 + t), (t - 1) / (t + 1), (t - 1.5) / (1 + 1.5 t), -1 / t), then
    atan(c) - ((r s - atan_lo(c)) - r), which for c = 0 (both parts 0.0) is fdlibm's r - r s."""
    t = _ATAN_BIG if t >= _ATAN_BIG else t  # NaN stays NaN
    p, q, u, v, hi, lo = 1.0, 0.0, 1.0, 0.0, 0.0, 0.0
    if t >= 0.4375:
        p, q, u, v, hi, lo = 2.0, 1.0, 2.0, 1.0, _ATAN_HI[0], _ATAN_LO[0]
    if t >= 0.6875:
        p, q, u, v, hi, lo = 1.0, 1.0, 1.0, 1.0, _ATAN_HI[1], _ATAN_LO[1]
    if t >= 1.1875:
        p, q, u, v, hi, lo = 1.0, 1.5, 1.0, 1.5, _ATAN_HI[2], _ATAN_LO[2]
    if t >= 2.4375:
        p, q, u, v, hi, lo = 0.0, 1.0, 0.0, 1.0, _ATAN_HI[3], _ATAN_LO[3]
    r = (p * t - q) / (u + v * t)
    z = r * r
    w = z * z
    s1 = z * (_AT0 + w * (_AT2 + w * (_AT4 + w * (_AT6 + w * (_AT8 + w * _AT10)))))
    s2 = w * (_AT1 + w * (_AT3 + w * (_AT5 + w * (_AT7 + w * _AT9))))
    return hi - ((r * (s1 + s2) - lo) - r)


@njit_inline
def atan2(y: float, x: float) -> float:
    """atan2(y, x) in [-pi, pi] (module docstring: at most 1.5 ulp), branch-free: fdlibm's ``atan2``, its
    special cases (signed zeros, infinities, NaN) included. Each condition is tested once and combined with
    ``&`` and ``|``: with ``and``, ``or``, conditional expressions or a condition tested twice LLVM's
    if-conversion gave up, and the loops calling it stayed scalar."""
    ax, ay = abs(x), abs(y)
    t, pi_lo = _ratio(ay, ax), _PI_LO
    if ay == 0.0:  # atan2(+-0, anything) from t = 0 (also for x = +-0 or NaN: settled below)
        t = 0.0
    if (ax == math.inf) & (ay == math.inf):  # from t = 1: pi / 4, or pi - pi / 4 (fdlibm's 3 pi / 4)
        t, pi_lo = 1.0, 0.0
    z = _atan_nonneg(t)
    if (math.copysign(1.0, x) < 0.0) & (t <= _ATAN_HUGE):  # else (x = 0, y infinite or |y / x| > 2^60) pi / 2
        z = _PI - (z - pi_lo)
    z = math.copysign(z, y)
    if (x != x) | (y != y):
        z = x + y
    return z
