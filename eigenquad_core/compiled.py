"""C-library functions for numba-compiled code, called as CPython calls them.

Compiled code here must give the same floats as the Python it mirrors (one seed, one flight in the
single-flight and the batched paths).  Two operations need help:

* ``x ** y``: CPython calls the C library's ``pow``; compiled, ``x ** 2`` becomes ``x * x`` (LLVM
  folds ``pow(x, 2.0)`` even when called by name), which differs from ``pow(x, 2.0)`` by an ulp
  about once in a thousand.  :func:`pow` calls the C library's ``pow`` under a name LLVM does not
  know.
* ``math.remainder``, which numba does not compile: :func:`remainder` is the C library's
  ``remainder``, the function CPython's ``math.remainder`` is on every platform with C99 (the
  IEEE remainder is exact, so every correct implementation gives the same float).  Importing this
  module also teaches numba ``math.remainder`` itself, as this function, so that a Python
  function calling it (:func:`companion.attitude.euler_difference`) compiles as it is written.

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
from numba.extending import intrinsic, overload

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
