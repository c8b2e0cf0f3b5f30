"""sin and cos together, for the world model's kernels: within 1 ulp of libm, and cheaper than
its two calls under numba (about 10 ns against 17 ns for a random heading on the development
machine; the kernels call it in a loop of independent headings, where it overlaps better).

Headings are the kernels' only trigonometry, which cost more than every other check together
when each call went to libm. This is the musl / fdlibm scheme: reduce the argument
by pi/2 (Cody-Waite, pi/2 in three parts, so the reduced argument is good to about 118 bits for
|x| < 1e5) and evaluate the fdlibm minimax kernels on [-pi/4, pi/4] with the reduction's tail.
Arguments with |x| >= 1e5 (and non-finite ones) go to libm.
"""

from __future__ import annotations

import math

from numba import njit

# fdlibm / musl __sin and __cos coefficients (minimax on [-pi/4, pi/4], error < 1 ulp).
_S1 = -1.66666666666666324348e-01
_S2 = 8.33333333332248946124e-03
_S3 = -1.98412698298579493134e-04
_S4 = 2.75573137070700676789e-06
_S5 = -2.50507602534068634195e-08
_S6 = 1.58969099521155010221e-10
_C1 = 4.16666666666666019037e-02
_C2 = -1.38888888888741095749e-03
_C3 = 2.48015872894767294178e-05
_C4 = -2.75573143513906633035e-07
_C5 = 2.08757232129817482790e-09
_C6 = -1.13596475577881948265e-11
# pi/2 in three 33-bit pieces and their tails (musl __rem_pio2).
_INVPIO2 = 6.36619772367581382433e-01
_PIO2_1 = 1.57079632673412561417e00
_PIO2_2 = 6.07710050630396597660e-11
_PIO2_2T = 2.02226624879595063154e-21
_TOINT = 1.5 / 2.220446049250313e-16  # adding and subtracting it rounds to an integer


@njit(cache=True, inline="always")
def ksin(x, y):
    """sin(x + y) for |x| <= pi/4, y the tail of x (|y| << |x|)."""
    z = x * x
    w = z * z
    r = _S2 + z * (_S3 + z * _S4) + z * w * (_S5 + z * _S6)
    v = z * x
    return x - ((z * (0.5 * y - v * r) - y) - v * _S1)


@njit(cache=True, inline="always")
def kcos(x, y):
    """cos(x + y) for |x| <= pi/4, y the tail of x."""
    z = x * x
    w = z * z
    r = z * (_C1 + z * (_C2 + z * _C3)) + w * w * (_C4 + z * (_C5 + z * _C6))
    hz = 0.5 * z
    w = 1.0 - hz
    return w + (((1.0 - w) - hz) + (z * r - x * y))


@njit(cache=True, inline="always")
def _reduced_sincos(x, fn):
    """``(sin r, cos r)`` of r = x - fn pi/2 (fn the nearest integer to x / (pi/2), |fn| < 2^17)."""
    # Two rounds of Cody-Waite: fn * _PIO2_1 is exact (33-bit pieces, |fn| < 2^17).
    r = x - fn * _PIO2_1
    w = fn * _PIO2_2
    t = r
    r = t - w
    w = fn * _PIO2_2T - ((t - r) - w)
    y0 = r - w
    y1 = (r - y0) - w
    return ksin(y0, y1), kcos(y0, y1)


@njit(cache=True, inline="always")
def sincos(x):
    """``(sin x, cos x)``, each within 1 ulp (libm for |x| >= 1e5 or non-finite x)."""
    if not abs(x) < 1e5:
        return math.sin(x), math.cos(x)
    # Nearest integer to x / (pi/2); 0 for |x| <= pi/4, where the reduction below is exact.
    fn = x * _INVPIO2 + _TOINT - _TOINT
    n = int(fn)
    s, c = _reduced_sincos(x, fn)
    # Quadrant n mod 4 without branches (random headings would mispredict them).
    swap = (n & 1) != 0
    sign_s = 1.0 - (n & 2)
    sign_c = 1.0 - ((n + 1) & 2)
    return (c if swap else s) * sign_s, (s if swap else c) * sign_c


@njit(cache=True, inline="always")
def sincos_bounded(x):
    """:func:`sincos` for |x| < 1e5 only (the caller screens the rest), branch-free and in floats
    so that a loop over headings can vectorise; bit-identical to :func:`sincos` there."""
    fn = x * _INVPIO2 + _TOINT - _TOINT
    s, c = _reduced_sincos(x, fn)
    q = fn - 4.0 * math.floor(0.25 * fn)  # quadrant, 0..3
    swap = q == 1.0 or q == 3.0
    so = c if swap else s
    co = s if swap else c
    return (-so if q >= 2.0 else so), (-co if q == 1.0 or q == 2.0 else co)
