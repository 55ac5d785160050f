"""Truth mode's check of the simulator's state message against the gyro.

In ``--estimator truth`` the companion takes attitude, position and velocity from the simulator's
HIL_STATE_QUATERNION but body rates from HIL_SENSOR's gyro, as a flight controller measures them.
A simulator whose state message uses another body convention (rates in FLU, say) then still flies;
:class:`RateCheck` notices the disagreement so that the companion can say so once.

The test is robust to noise and lag: a sample says something only while the vehicle rotates
(``max(|ω_state|, |ω_gyro|) > ROTATING``), it disagrees when ``|ω_state − ω_gyro|`` exceeds
``ABSOLUTE + RELATIVE · max(...)``, and only ``SUSTAIN`` disagreeing rotating samples in a row (no
agreeing one between) count as a disagreement.  Gyro noise (≈ 0.003 rad/s a sample on the shipped
airframes) and bias (≈ 0.005 rad/s) are far below ``ABSOLUTE``; a state message a few ms late
during a flip differs by well under ``RELATIVE`` of the rate.
"""

from __future__ import annotations

import math

ROTATING = 0.3  # rad/s: below this rate a sample tells nothing
ABSOLUTE = 0.1  # rad/s: allowed difference, above noise and bias
RELATIVE = 0.3  # of the rate: allowed difference, above lag and filtering
SUSTAIN = 25  # rotating samples in a row that disagree (0.1 s at 250 Hz)


class RateCheck:
    """Do a state message's body rates agree with the gyro? (see the module docstring)"""

    def __init__(self):
        self.run = 0  # disagreeing rotating samples in a row
        self.disagree = False  # established (stays True)

    def update(self, state_rates, gyro) -> bool:
        """Compare one pair of samples of the same instant.

        Parameters
        ----------
        state_rates : tuple of 3 float
            Body rates from the state message, rad/s, as received.
        gyro : tuple of 3 float
            Gyro, rad/s, body FRD.

        Returns
        -------
        bool
            True exactly once: at the sample that establishes the disagreement.
        """
        s, g = state_rates, gyro
        rate = max(math.sqrt(s[0] ** 2 + s[1] ** 2 + s[2] ** 2),
                   math.sqrt(g[0] ** 2 + g[1] ** 2 + g[2] ** 2))
        if rate < ROTATING:
            return False
        diff = math.sqrt((s[0] - g[0]) ** 2 + (s[1] - g[1]) ** 2 + (s[2] - g[2]) ** 2)
        if diff <= ABSOLUTE + RELATIVE * rate:
            self.run = 0
            return False
        self.run += 1
        if self.run >= SUSTAIN and not self.disagree:
            self.disagree = True
            return True
        return False
