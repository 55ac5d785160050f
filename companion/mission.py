"""Scenario set-points to controller targets over time, with landing and land detection.

A position set-point with ``land = true`` descends at :attr:`LandingParams.descent_speed` over the
set-point's north/east, lets the target sink below the ground so the vehicle presses onto it, and
calls the vehicle landed once its estimated vertical speed has stayed below
:attr:`LandingParams.still_speed` for :attr:`LandingParams.still_time` with the target already
below its start height by the altitude it had (as PX4's land detector: no vertical motion while
asking to descend).  After that the mission asks for the motors off.
"""

from __future__ import annotations

from dataclasses import dataclass

from companion.controller import Target


@dataclass(frozen=True)
class LandingParams:
    descent_speed: float = 0.7  # m/s
    still_speed: float = 0.15  # m/s
    still_time: float = 0.5  # s
    press: float = 1.0  # m the target may go below the set-point (the ground)


class Mission:
    """Follows a scenario's set-points; knows when the vehicle has landed."""

    def __init__(self, scenario, landing: LandingParams = LandingParams()):
        self.scenario, self.landing = scenario, landing
        self.landed = False
        self._land_start: tuple[float, float] | None = None  # (time, z) when descent began
        self._still_since: float | None = None

    def target(self, time: float, estimate) -> Target | None:
        """The controller target at time t (s); None once landed (motors off)."""
        if self.landed:
            return None
        sp = self.scenario.setpoint_at(time)
        if sp.attitude is not None:
            return Target(attitude=sp.attitude, thrust=sp.thrust)
        if not sp.land:
            self._land_start = None
            return Target(position=sp.position, yaw=sp.yaw)
        return self._land_target(time, sp, estimate)

    def _land_target(self, time, sp, estimate) -> Target:
        lp = self.landing
        if self._land_start is None:
            self._land_start = (time, estimate.position[2])
        t0, z0 = self._land_start
        z = min(z0 + lp.descent_speed * (time - t0), sp.position[2] + lp.press)
        descending = z < sp.position[2] + lp.press
        pressing = z > sp.position[2]
        if pressing and abs(estimate.velocity[2]) < lp.still_speed:
            self._still_since = time if self._still_since is None else self._still_since
            if time - self._still_since >= lp.still_time:
                self.landed = True
        else:
            self._still_since = None
        vz = lp.descent_speed if descending else 0.0
        return Target(position=(sp.position[0], sp.position[1], z), yaw=sp.yaw,
                      velocity=(0.0, 0.0, vz))
