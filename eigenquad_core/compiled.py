"""C-library functions for numba-compiled code, called as CPython calls them.

Compiled code here must give the same floats as the Python it mirrors (one seed, one flight in the
single-flight and the batched paths).  Three operations need help:

* ``x ** y``: CPython calls the C library's ``pow``; compiled, ``x ** 2`` becomes ``x * x`` (LLVM
  folds ``pow(x, 2.0)`` even when called by name), which differs from ``pow(x, 2.0)`` by an ulp
  about once in a thousand.  :func:`pow` calls the C library's ``pow`` under a name LLVM does not
  know.
* ``math.remainder``, which numba does not compile: :func:`remainder` is the C library's
  ``remainder``, the function CPython's ``math.remainder`` is on every platform with C99 (the
  IEEE remainder is exact, so every correct implementation gives the same float).  Importing this
  module also teaches numba ``math.remainder`` itself, as this function, so that a Python
  function calling it (:func:`companion.attitude.euler_difference`) compiles as it is written.
* ``math.hypot``: CPython has its own algorithm, not the C library's ``hypot`` (which rounds
  differently about once in two hundred): :func:`hypot` is CPython's, compiled.

The quaternion algebra (:mod:`eigenquad_core.quaternion`) squares through its ``_square``, which
compiled code gets here as :func:`pow` (an overload), so that a compiled quaternion function gives
the floats of the Python one.

Both C functions are registered as symbols (not ctypes pointers, which would keep numba from
caching the compiled code that calls them).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import math

from llvmlite import binding, ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic, overload, register_jitable

from eigenquad_core import quaternion

_libm = ctypes.CDLL(ctypes.util.find_library("m"))
binding.add_symbol("eigenquad_libm_pow", ctypes.cast(_libm.pow, ctypes.c_void_p).value)
binding.add_symbol("eigenquad_libm_remainder",
                   ctypes.cast(_libm.remainder, ctypes.c_void_p).value)


def _binary(symbol: str):
    """An intrinsic calling the C function ``double symbol(double, double)``."""

    def typer(typingctx, x, y):
        sig = types.float64(types.float64, types.float64)

        def codegen(context, builder, signature, args):
            fnty = ir.FunctionType(ir.DoubleType(), [ir.DoubleType(), ir.DoubleType()])
            fn = cgutils.get_or_insert_function(builder.module, fnty, symbol)
            return builder.call(fn, args)

        return sig, codegen

    return typer


pow = intrinsic(_binary("eigenquad_libm_pow"))  # noqa: A001 - the C library's name
pow.__doc__ = "The C library's pow(x, y) for two float64, as CPython's ``x ** y``."
remainder = intrinsic(_binary("eigenquad_libm_remainder"))
remainder.__doc__ = "The C library's remainder(x, y) for two float64, as ``math.remainder``."


@overload(quaternion._square)
def _square(x):
    """Compiled :func:`eigenquad_core.quaternion._square`: ``pow(x, 2.0)``, as CPython's
    ``x ** 2``, so that compiled quaternion functions give the Python's floats."""
    return lambda x: pow(x, 2.0)


@overload(math.remainder)
def _math_remainder(x, y):
    """``math.remainder`` in compiled code: :func:`remainder` for two floats."""
    if isinstance(x, types.Float) and isinstance(y, types.Float):
        return lambda x, y: remainder(x, y)
    return None


_T27 = 134217729.0  # 2**27 + 1: Veltkamp's splitter for a double's 53 bits


@register_jitable
def hypot(x, y):
    """CPython's ``math.hypot(x, y)`` for two float64, compiled.

    CPython does not call the C library's ``hypot``: it has its own algorithm (``vector_norm`` of
    ``Modules/mathmodule.c``, 3.10 and 3.11: a lossless scaling by a power of two, Veltkamp's
    split of each term, three compensated sums and one correction step), which rounds differently
    from glibc's about once in a few thousand.  This is that algorithm, step for step.

    Parameters
    ----------
    x, y : float
        The legs.

    Returns
    -------
    float
        ``√(x² + y²)``, as CPython rounds it.
    """
    ax, ay = abs(x), abs(y)
    top = 0.0
    if ax > top:
        top = ax
    if ay > top:
        top = ay
    if math.isinf(top):
        return top
    if math.isnan(ax) or math.isnan(ay):
        return math.nan
    if top == 0.0:
        return top
    _, max_e = math.frexp(top)
    if max_e < -1023:  # a subnormal largest leg: ldexp(1, -max_e) would overflow
        csum, frac1 = 1.0, 0.0
        for v in (ax, ay):
            t = v / top
            t = t * t
            old = csum
            csum += t
            frac1 += (old - csum) + t
        return top * math.sqrt(csum - 1.0 + frac1)
    scale = math.ldexp(1.0, -max_e)
    csum, frac1, frac2, frac3 = 1.0, 0.0, 0.0, 0.0
    for v in (ax, ay):
        v = v * scale
        t = v * _T27
        hi = t - (t - v)
        lo = v - hi
        v = hi * hi
        old = csum
        csum += v
        frac1 += (old - csum) + v
        v = 2.0 * hi * lo
        old = csum
        csum += v
        frac2 += (old - csum) + v
        frac3 += lo * lo
    h = math.sqrt(csum - 1.0 + (frac1 + frac2 + frac3))
    t = h * _T27
    hi = t - (t - h)
    lo = h - hi
    v = -hi * hi
    old = csum
    csum += v
    frac1 += (old - csum) + v
    v = -2.0 * hi * lo
    old = csum
    csum += v
    frac2 += (old - csum) + v
    v = -lo * lo
    old = csum
    csum += v
    frac3 += (old - csum) + v
    v = csum - 1.0 + (frac1 + frac2 + frac3)
    return (h + v / (2.0 * h)) / scale


# The quaternion algebra's one home, callable from compiled code: every plain-float function of
# :mod:`eigenquad_core.quaternion` registered once, here (register_jitable compiles the Python
# source itself where compiled code calls it), so kernels call ``quaternion.mul`` and friends as
# Python does.  Importing this module is what makes them callable.
for _f in (quaternion.mul, quaternion.conj, quaternion.norm, quaternion.normalize,
           quaternion.rotate, quaternion.rotate_inverse, quaternion.from_rotation_vector,
           quaternion.as_rotation_vector, quaternion.from_yaw, quaternion.from_euler,
           quaternion.as_euler, quaternion.body_z, quaternion.body_rates_from_euler_rates,
           quaternion.angle_between, quaternion.from_two_vectors):
    register_jitable(_f)
