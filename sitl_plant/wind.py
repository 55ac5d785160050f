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
distribution (each filter first runs for ten of its slowest time constants).  u lies along the
nominal airspeed's direction (the heading of the mean wind when the event has one, else north),
v to its right, w down.  Samples come in blocks (one ``scipy.signal.lfilter`` call per block and
axis) from the event's own generator ([seed, 3, event index]): one seed, one gust history.
"""

from __future__ import annotations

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
        from scipy import linalg, signal

        self.sigmas, self.lengths = dryden_scales(sigma_w, altitude)
        self.rng = rng
        self._c, self._s = math.cos(heading), math.sin(heading)
        self.filters = []  # [b, a, zi] of each axis, discrete, b scaled to the exact variance
        for (num, den), sigma in zip(shaping_filters(self.sigmas, self.lengths, airspeed),
                                     self.sigmas):
            b, a, _ = signal.cont2discrete((num, den), dt, method="zoh")
            # Stationary variance for unit-variance white input, from the same filter discretized
            # as a state space: P = A P Aᵀ + B Bᵀ, var = C P Cᵀ + D².
            A, B, C, D, _ = signal.cont2discrete(signal.tf2ss(num, den), dt, method="zoh")
            P = linalg.solve_discrete_lyapunov(A, B @ B.T)
            var = float((C @ P @ C.T + D @ D.T)[0, 0])
            b = np.atleast_1d(np.squeeze(b)) * (sigma / math.sqrt(var))
            self.filters.append([b, np.asarray(a, dtype=float), np.zeros(len(a) - 1)])
        # Start from the stationary distribution: run each filter for ten of its slowest time
        # constants first (L_u / V is the slowest), in whole blocks.
        slowest = max(self.lengths[0], 2.0 * self.lengths[1], 2.0 * self.lengths[2]) / airspeed
        for _ in range(math.ceil(10.0 * slowest / dt / BLOCK)):
            self._block()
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
