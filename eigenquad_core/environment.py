"""The world both processes assume: the Earth's magnetic field where the vehicle flies.

The field comes from the World Magnetic Model (WMM2025, through the ``pygeomag`` package, which
ships the coefficient file and runs offline) at a fixed date, so that one seed stays one flight
whatever day it is flown.  The plant's magnetometer measures the field at its home position; the
companion's estimator takes the declination of the same model at its own position fix and so
refers heading to true north, as PX4's EKF2 does with its WMM tables at the GPS position.

The model costs about 0.1 ms an evaluation: it is evaluated at set-up and at position fixes, never
in the physics or control loop (:class:`DeclinationCache` re-evaluates only after a long move).
"""

from __future__ import annotations

import math
from functools import lru_cache

DEFAULT_HOME = (47.397742, 8.545594, 488.0)  # deg, deg, m MSL (PX4 SITL's default home, Zurich)
MODEL_YEAR = 2026.0  # decimal year the field is evaluated at (inside WMM2025's 2025-2030 span)
MODEL_FILE = "wmm/WMM_2025.COF"  # pygeomag's name of its shipped WMM2025 coefficients
NANOTESLA_PER_GAUSS = 1e5
EARTH_RADIUS = 6378137.0  # m, for the cache's move distance
REEVALUATE_AFTER = 10_000.0  # m: declination changes by ~0.01°/km at mid latitudes


@lru_cache(maxsize=1)
def _model():
    from pygeomag import GeoMag  # imported on first use: the companion's start-up stays light

    return GeoMag(coefficients_file=MODEL_FILE)


@lru_cache(maxsize=64)
def _evaluate(lat_deg: float, lon_deg: float, alt_m: float):
    return _model().calculate(glat=lat_deg, glon=lon_deg, alt=alt_m * 1e-3, time=MODEL_YEAR)


def field_ned(lat_deg: float, lon_deg: float, alt_m: float,
              declination: float | None = None) -> tuple[float, float, float]:
    """The Earth's magnetic field (gauss, NED: north, east, down) at a place.

    Parameters
    ----------
    lat_deg, lon_deg : float
        Geodetic latitude and longitude, degrees (north and east positive).
    alt_m : float
        Altitude, m above mean sea level.
    declination : float, optional
        rad, east positive: the model's field turned about the vertical to this declination
        (its strength and inclination kept); None for the model's own.

    Returns
    -------
    tuple of 3 float
        Field in gauss along north, east and down (WMM2025 at :data:`MODEL_YEAR`).
    """
    r = _evaluate(lat_deg, lon_deg, alt_m)
    k = 1.0 / NANOTESLA_PER_GAUSS
    if declination is None:
        return (r.x * k, r.y * k, r.z * k)
    h = math.hypot(r.x, r.y) * k
    return (h * math.cos(declination), h * math.sin(declination), r.z * k)


def declination(lat_deg: float, lon_deg: float, alt_m: float) -> float:
    """Magnetic declination (rad, east positive): the heading of magnetic north from true north.

    Parameters
    ----------
    lat_deg, lon_deg : float
        Geodetic latitude and longitude, degrees.
    alt_m : float
        Altitude, m above mean sea level.

    Returns
    -------
    float
        ``atan2(B_east, B_north)`` of the model's field, rad.
    """
    n, e, _ = field_ned(lat_deg, lon_deg, alt_m)
    return math.atan2(e, n)


class DeclinationCache:
    """The declination at a moving position fix, evaluated only when the fix has moved far.

    The first call evaluates the model; later calls return the same value until the fix is more
    than :data:`REEVALUATE_AFTER` metres (horizontally) from where it was last evaluated.  A
    ``fixed`` declination (rad; a scenario's ``declination`` key, like PX4's EKF2_MAG_DECL set by
    hand) is returned instead of the model's.
    """

    def __init__(self, fixed: float | None = None):
        self.fixed = fixed
        self.value: float | None = fixed  # rad, None before the first fix
        self._at: tuple[float, float] | None = None  # lat, lon (deg) of the last evaluation

    def at(self, lat_deg: float, lon_deg: float, alt_m: float) -> float:
        """The declination (rad, east positive) at a fix.

        Parameters
        ----------
        lat_deg, lon_deg : float
            The fix's latitude and longitude, degrees.
        alt_m : float
            The fix's altitude, m MSL.

        Returns
        -------
        float
            Declination, rad.
        """
        if self.fixed is not None:
            return self.fixed
        last = self._at
        if last is not None:
            dn = math.radians(lat_deg - last[0])
            de = math.radians(lon_deg - last[1]) * math.cos(math.radians(last[0]))
            if EARTH_RADIUS * EARTH_RADIUS * (dn * dn + de * de) <= REEVALUATE_AFTER ** 2:
                return self.value
        self.value = declination(lat_deg, lon_deg, alt_m)
        self._at = (lat_deg, lon_deg)
        return self.value
