"""The C-library and CPython functions for compiled code (eigenquad_core.compiled) give CPython's
floats exactly: ``math.hypot`` (CPython's own algorithm, which glibc's ``hypot`` does not
reproduce), ``x ** 2`` and ``math.remainder``, over hundreds of thousands of arguments of every
scale, subnormals and the special values."""

from __future__ import annotations

import math

import numba
import numpy as np
import pytest

from eigenquad_core import compiled

SPECIAL = [math.nan, math.inf, -math.inf, 0.0, -0.0, 1.0, -1.0, 5e-324, 1e308, -2.5]


@numba.njit(cache=True)
def _hypot_all(a, b, out):
    for i in range(a.size):
        out[i] = compiled.hypot(a[i], b[i])


@numba.njit(cache=True)
def _libm_hypot_all(a, b, out):
    for i in range(a.size):
        out[i] = math.hypot(a[i], b[i])


@numba.njit(cache=True)
def _square_all(a, out):
    for i in range(a.size):
        out[i] = compiled.pow(a[i], 2.0)


@numba.njit(cache=True)
def _remainder_all(a, b, out):
    for i in range(a.size):
        out[i] = compiled.remainder(a[i], b[i])


def _legs(n: int):
    rng = np.random.default_rng(1)
    return {
        "unit scale": (rng.normal(size=n), rng.normal(size=n)),
        "all scales": (rng.normal(size=n) * 10.0 ** rng.uniform(-300, 300, n),
                       rng.normal(size=n) * 10.0 ** rng.uniform(-300, 300, n)),
        "nearly equal": (lambda a: (a, a * (1.0 + rng.normal(size=n) * 1e-9)))(rng.normal(size=n)),
        "integers": (rng.integers(-99, 99, n).astype(float),
                     rng.integers(-99, 99, n).astype(float)),
        "subnormal": (rng.normal(size=n) * 1e-310, rng.normal(size=n) * 1e-312),
    }


def _same_bits(a, b) -> bool:
    return bool(np.all(np.asarray(a).view(np.int64) == np.asarray(b).view(np.int64)))


@pytest.mark.parametrize("case", list(_legs(1)))
def test_hypot_is_cpythons(case):
    a, b = _legs(200_000)[case]
    out, libm = np.empty(a.size), np.empty(a.size)
    _hypot_all(a, b, out)
    reference = np.array([math.hypot(x, y) for x, y in zip(a.tolist(), b.tolist())])
    assert _same_bits(out, reference)
    if case != "integers":  # the C library's hypot is another rounding (why this one exists)
        _libm_hypot_all(a, b, libm)
        assert not _same_bits(libm, reference)


def test_hypot_special_values():
    for x in SPECIAL:
        for y in SPECIAL:
            out = np.empty(1)
            _hypot_all(np.array([x]), np.array([y]), out)
            assert _same_bits(out, [math.hypot(x, y)]), (x, y)


def test_square_and_remainder_are_cpythons():
    rng = np.random.default_rng(2)
    a = np.concatenate([rng.normal(size=100_000) * 10.0 ** rng.uniform(-150, 150, 100_000),
                        [v for v in SPECIAL if abs(v) < 1e300]])  # CPython raises beyond
    b = np.concatenate([rng.uniform(0.5, 10.0, 100_000), [2 * math.pi] * (a.size - 100_000)])
    out = np.empty(a.size)
    _square_all(a, out)
    assert _same_bits(out, [x ** 2 for x in a.tolist()])
    finite = np.isfinite(a)
    _remainder_all(a[finite], b[finite], out[:finite.sum()])
    assert _same_bits(out[:finite.sum()], [math.remainder(x, y) for x, y in
                                          zip(a[finite].tolist(), b[finite].tolist())])
