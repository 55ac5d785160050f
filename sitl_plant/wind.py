"""Dryden turbulence, the low-altitude form of MIL-HDBK-1797, defined at hover.

A hovering vehicle has no airspeed to carry it through a frozen turbulence field, so the field is
defined at a *nominal* airspeed ``V`` and a fixed height ``h`` (both given by the scenario event):
the length scales and intensities are fixed for the flight.  Low altitude (h < 1000 ft, h in feet
in the handbook's formulas)::

    L_u = 2 L_v = h / (0.177 + 0.000823 h)^1.2        2 L_w = h
    σ_u = σ_v = σ_w / (0.177 + 0.000823 h)^0.4

and the shaping filters (MIL-HDBK-1797's form, driven by unit white noise)::

    H_u(s) = σ_u √(2 L_u / (π V)) / (1 + (L_u/V) s)
    H_v(s) = σ_v √(2 L_v / (π V)) (1 + 2√3 (L_v/V) s) / (1 + 2 (L_v/V) s)²
    H_w(s) = σ_w √(2 L_w / (π V)) (1 + 2√3 (L_w/V) s) / (1 + 2 (L_w/V) s)²

Each has variance ``∫₀^∞ |H(jω)|² dω = σ²``.  scipy.signal discretizes them once (zero-order hold
at the physics step); the discrete filters' input gain is then set so that each output's
stationary variance is exactly σ² (from the discrete Lyapunov equation: the hold changes the
variance slightly when ``dt`` is not small against ``L/V``), and each starts from its stationary
distribution (the filter's state drawn from its stationary covariance).  u lies along the
nominal airspeed's direction (the heading of the mean wind when the event has one, else north),
v to its right, w down.  Samples come in blocks (one ``scipy.signal.lfilter`` call per block and
axis) from the event's own generator ([seed, 3, event index]): one seed, one gust history.
"""

from __future__ import annotations

import functools
import math

import numpy as np

FOOT = 0.3048  # m
BLOCK = 4096  # samples generated per filter call


def dryden_scales(sigma_w: float, altitude: float) -> tuple[tuple[float, float, float],
                                                            tuple[float, float, float]]:
    """MIL-HDBK-1797 low-altitude intensities and length scales.

    Parameters
    ----------
    sigma_w : float
        m/s, vertical intensity σ_w.
    altitude : float
        m above ground (converted to feet for the handbook's formulas).

    Returns
    -------
    sigmas : tuple of 3 float
        m/s, (σ_u, σ_v, σ_w).
    lengths : tuple of 3 float
        m, (L_u, L_v, L_w) of the 1797 form (L_v = L_u / 2, L_w = h / 2).
    """
    h = altitude / FOOT
    k = 0.177 + 0.000823 * h
    l_u = h / k**1.2 * FOOT
    sigma_uv = sigma_w / k**0.4
    return (sigma_uv, sigma_uv, sigma_w), (l_u, l_u / 2.0, altitude / 2.0)


def shaping_filters(sigmas, lengths, airspeed: float):
    """The continuous shaping filters as (numerator, denominator) polynomials in s.

    Parameters
    ----------
    sigmas : sequence of 3 float
        m/s, (σ_u, σ_v, σ_w).
    lengths : sequence of 3 float
        m, (L_u, L_v, L_w).
    airspeed : float
        m/s, nominal airspeed V.
    """
    su, sv, sw = sigmas
    lu, lv, lw = lengths
    v = airspeed
    tu = lu / v
    out = [([su * math.sqrt(2.0 * tu / math.pi)], [tu, 1.0])]
    for sigma, length in ((sv, lv), (sw, lw)):
        t = 2.0 * length / v
        gain = sigma * math.sqrt(t / math.pi)
        out.append(([gain * math.sqrt(3.0) * t, gain], [t * t, 2.0 * t, 1.0]))
    return out


class DrydenGust:
    """Dryden gust velocity, NED m/s, one sample per physics step.

    Parameters
    ----------
    sigma_w : float
        m/s, vertical intensity σ_w (σ_u, σ_v follow from the altitude).
    altitude : float
        m, the height that fixes the length scales.
    airspeed : float
        m/s, nominal airspeed V of the frozen field.
    dt : float
        s, sample interval (the physics step).
    rng : numpy.random.Generator
        This event's own generator.
    heading : float
        rad, direction of u (north 0, east π/2).
    """

    def __init__(self, sigma_w: float, altitude: float, airspeed: float, dt: float,
                 rng: np.random.Generator, heading: float = 0.0):
        self.sigmas, self.lengths = dryden_scales(sigma_w, altitude)  # m/s, m
        self.rng = rng
        self._c, self._s = math.cos(heading), math.sin(heading)
        self.filters = []  # [b, a, zi] of each axis, discrete, b scaled to the exact variance
        for b, a, chol in _discrete_filters(sigma_w, altitude, airspeed, dt):
            # lfilter's zi is the realization's state: drawn from its stationary distribution,
            # the output is stationary from the first sample.
            self.filters.append([b, a, chol @ rng.standard_normal(len(chol))])
        self._buf: list[tuple[float, float, float]] = []
        self._i = 0

    def _block(self) -> None:
        from scipy.signal import lfilter

        noise = self.rng.standard_normal((3, BLOCK))
        axes = []
        for k, f in enumerate(self.filters):
            y, f[2] = lfilter(f[0], f[1], noise[k], zi=f[2])
            axes.append(y)
        u, v, w = axes
        c, s = self._c, self._s
        self._buf = list(zip((c * u - s * v).tolist(), (s * u + c * v).tolist(), w.tolist()))
        self._i = 0

    def samples(self, n: int) -> np.ndarray:
        """The next n gust velocities as an (n, 3) array, m/s, NED (as n calls of next).

        Parameters
        ----------
        n : int
            Number of samples.
        """
        return np.array([self.next() for _ in range(n)])

    def next(self) -> tuple[float, float, float]:
        """The gust velocity for the next step, m/s, NED."""
        if self._i >= len(self._buf):
            self._block()
        self._i += 1
        return self._buf[self._i - 1]


@functools.lru_cache(maxsize=64)
def _discrete_filters(sigma_w: float, altitude: float, airspeed: float, dt: float) -> tuple:
    """Each axis' discrete filter (b, a) scaled to its exact stationary variance, and the
    Cholesky factor of its stationary state covariance (computed once per set of parameters:
    ``cont2discrete``'s matrix exponential costs more than a flight's second)."""
    from scipy import linalg, signal

    sigmas, lengths = dryden_scales(sigma_w, altitude)
    out = []
    for (num, den), sigma in zip(shaping_filters(sigmas, lengths, airspeed), sigmas):
        b, a, _ = signal.cont2discrete((num, den), dt, method="zoh")
        b, a = np.atleast_1d(np.squeeze(b)), np.asarray(a, dtype=float)
        b, a = b / a[0], a / a[0]
        A, B, C, D = _lfilter_state_space(b, a)
        # Stationary state covariance for unit-variance white input: P = A P Aᵀ + B Bᵀ; the
        # output's variance is C P Cᵀ + D².  The gain makes it σ² exactly.
        P = linalg.solve_discrete_lyapunov(A, np.outer(B, B))
        gain = sigma / math.sqrt(float(C @ P @ C + D * D))
        chol = np.linalg.cholesky(P + 1e-18 * np.trace(P) * np.eye(len(P)))
        out.append((b * gain, a, gain * chol))
    return tuple(out)


def _lfilter_state_space(b, a):
    """The state space whose state is ``scipy.signal.lfilter``'s ``zi`` (transposed direct form
    II, ``a[0] = 1``): ``y_k = b0 x_k + z_k[0]``,
    ``z_{k+1}[i] = z_k[i+1] + b[i+1] x_k − a[i+1] y_k``.

    Parameters
    ----------
    b, a : numpy.ndarray
        Numerator and denominator, same length n + 1, ``a[0] = 1``.

    Returns
    -------
    A : (n, n) array
    B : (n,) array
    C : (n,) array
    D : float
    """
    n = len(a) - 1
    b = np.concatenate([np.zeros(n + 1 - len(b)), b])
    A = np.eye(n, k=1)
    A[:, 0] -= a[1:]
    B = b[1:] - a[1:] * b[0]
    C = np.eye(n)[0]
    return A, B, C, float(b[0])
