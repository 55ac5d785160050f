"""The plant's parameters (``SIM_*``), declared as an :class:`eigenquad_core.params.ParamTable`,
and what setting them changes (failsafe, sensor noise, position-fix timing).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from eigenquad_core import link, params
from eigenquad_core.params import Param, ParamTable
from sitl_plant.emulation import KINDS

M = link.mavlink


class SettingsMixin:
    """The PlantServer's SIM_* parameters."""

    def _make_param_table(self) -> ParamTable:
        """The plant's SIM_* parameters (read-only ones have no setter); SIM_EMULATE (0 none, 1 px4,
    2 ardupilot) is always there: it says that the vehicle is this simulator.  With ``--emulate``
    the emulated autopilot's own parameters come first (:mod:`sitl_plant.emulation`)."""
        plant = self.plant
        emulated = self.emulation.params() if self.emulation is not None else []
        return ParamTable(emulated + [
            Param("SIM_EMULATE", lambda: float(KINDS.index(self.emulate))),
            Param("SIM_ACT_TIMEOUT", lambda: self.actuator_timeout, self._set_timeout, 0.01, 60),
            Param("SIM_FS_CMD", lambda: self.fs_command, self._set_fs_command, 0.0, 1.0),
            Param("SIM_NOISE", lambda: self.noise_scale, self._set_noise, 0.0, 100.0),
            Param("SIM_IMU_RATE", lambda: plant.rate / plant.imu_every),
            Param("SIM_MAG_RATE", lambda: plant.rate / plant.imu_every / self.mag_every,
                  self._set_mag_rate, 1.0, plant.rate / plant.imu_every),
            Param("SIM_GPS_RATE", lambda: plant.rate / plant.position_every,
                  lambda v: self._set_fix_timing(rate=v), 0.1, plant.rate),
            Param("SIM_GPS_DELAY", lambda: plant.position_delay,
                  lambda v: self._set_fix_timing(delay=v), 0.0, 1.0),
            Param("SIM_GPS_FIRSTFIX", lambda: plant.first_fix,
                  lambda v: self._set_fix_timing(first_fix=v), 0.0, 600.0),
            # The position fix removed (1) or back (0): a dropout in force while set; ArduPilot's
            # SITL name before 4.7, and SIM_GPS1_ENABLE (the inverse) as 4.7 names it.
            Param("SIM_GPS_DISABLE", lambda: 1.0 if self.gps_disabled else 0.0,
                  lambda v: self._set_gps_disabled(v != 0.0), 0.0, 1.0),
            Param("SIM_GPS1_ENABLE", lambda: 0.0 if self.gps_disabled else 1.0,
                  lambda v: self._set_gps_disabled(v == 0.0), 0.0, 1.0),
            Param("SIM_PHYS_RATE", lambda: plant.rate),
            Param("SIM_CTRL_RATE", lambda: self.control_rate),
            Param("SIM_LOCKSTEP", lambda: 1.0 if self.lockstep else 0.0),
            Param("SIM_MASS", lambda: plant.airframe.mass),
            Param("SIM_MOTORS", lambda: float(self.n)),
            Param("SIM_GRAVITY", lambda: plant.dynamics.gravity),
            # ArduPilot's name and meaning (1 all checks, 0 none), which ground stations read
            # (MAVProxy warns "Arming checks disabled" without it): here the one pre-arm check,
            # a 3D position fix.
            Param("ARMING_CHECK", lambda: 1.0 if self.arming_check else 0.0,
                  self._set_arming_check, 0.0, 1.0),
        ])

    def _set_arming_check(self, value: float) -> None:
        self.arming_check = value != 0.0
        self._say(M.MAV_SEVERITY_INFO, "pre-arm check " + ("on" if self.arming_check else "off"))

    def _on_param_list(self, m, addr) -> None:
        if self._for_us(m):
            for msg in self.param_table.list_messages():
                self._reply(msg, addr)

    def _on_param_read(self, m, addr) -> None:
        if not self._for_us(m):
            return
        i = self.param_table.read(m)
        if i is not None:
            self._reply(self.param_table.value_message(i), addr)

    def _on_param_set(self, m, addr) -> None:
        if not self._for_us(m):
            return
        i, outcome = self.param_table.set(m)  # in range and writable: applied
        if outcome == params.UNKNOWN:
            return
        if outcome == params.NOT_FINITE:  # counted as a bad value, not answered
            raise link.LinkError(f"PARAM_SET {self.param_table.params[i].name} = "
                                 f"{m.param_value!r}")
        self._reply(self.param_table.value_message(i), addr)

    def _set_gps_disabled(self, disabled: bool) -> None:
        """SIM_GPS_DISABLE / SIM_GPS1_ENABLE: no position fix is delivered while disabled (one
        more fix dropout in force, as a scenario's dropout event)."""
        if disabled != self.gps_disabled:
            self.gps_disabled = disabled
            self.plant.dropouts += 1 if disabled else -1
            self._say(M.MAV_SEVERITY_WARNING, "position fix " + ("off" if disabled else "on"))

    def _set_timeout(self, value: float) -> None:
        self.actuator_timeout = value

    def _set_mag_rate(self, rate: float) -> None:
        """SIM_MAG_RATE (Hz): the magnetometer in every round(IMU rate / rate)-th HIL_SENSOR
        only, as simulators of slower magnetometers send it (PX4's Gazebo models: 100 Hz beside a
        250 Hz IMU); the others leave its fields_updated bits clear."""
        imu_rate = self.plant.rate / self.plant.imu_every
        self.mag_every = max(1, round(imu_rate / rate))

    def _set_fs_command(self, value: float) -> None:
        self.fs_command = value
        if self.fs_active:
            self._motors()

    def _set_fix_timing(self, rate=None, delay=None, first_fix=None) -> None:
        """SIM_GPS_RATE (Hz), SIM_GPS_DELAY (s) and SIM_GPS_FIRSTFIX (s of simulated time):
        override the airframe's [position_sensor] rate, delay and first_fix from now on."""
        p = self.plant
        p.set_position_timing(p.rate / p.position_every if rate is None else rate,
                              p.position_delay if delay is None else delay,
                              p.first_fix if first_fix is None else first_fix)

    def _set_noise(self, scale: float, startup: bool = False) -> None:
        """Scale every sensor noise (and, at start-up, the turn-on biases) by ``scale``."""
        from sitl_plant.sensors import GaussianStream, Imu, PositionSensor

        p = self.plant
        b, pb = self._imu_base, self._pos_base
        keep = ("rate",) if startup else ("rate", "gyro_turn_on_bias", "accel_turn_on_bias")
        scaled = {f.name: getattr(b, f.name) * scale
                  for f in dataclasses.fields(b) if f.name not in keep}
        imu_params = dataclasses.replace(b, **scaled)
        pos_params = dataclasses.replace(pb, position_noise=pb.position_noise * scale,
                                         velocity_noise=pb.velocity_noise * scale,
                                         position_drift=pb.position_drift * scale)
        stream = p.imu.noise
        if stream is None:
            stream = GaussianStream(np.random.default_rng([self.seed, 2]))
        old = p.imu
        p.imu = Imu(imu_params, stream, old.field_ned)  # the home's field, not the default's
        p.imu.faults = old.faults  # scenario events on the IMU stay in force
        if not startup:
            p.imu.gyro_bias, p.imu.accel_bias = old.gyro_bias, old.accel_bias
        old_drift, old_scale = p.position_sensor.drift, self.noise_scale
        p.position_sensor = PositionSensor(pos_params, stream)
        if not startup and old_scale > 0.0:  # the wander goes on, at the new scale
            p.position_sensor.drift = tuple(d * scale / old_scale for d in old_drift)
        self.noise_scale = scale
