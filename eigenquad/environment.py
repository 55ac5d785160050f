"""The world both processes assume: the Earth's magnetic field at the flying site.

The plant's magnetometer measures this field and the companion's estimator compares with it, as a
real flight controller compares with a world magnetic model at its location.
"""

EARTH_FIELD_NED = (0.21, 0.0, 0.42)  # gauss: a mid-latitude field, declination zero
