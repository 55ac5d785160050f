"""The companion's parameters: the controller's gains and limits (``EQ_*``) as a
:class:`eigenquad_core.params.ParamTable`, and the gain re-design a PARAM_SET starts.

A valid PARAM_SET re-designs the gains (FlightController.configure) before the next tick when the
design is in the gain cache (:mod:`companion.gain_cache`), else in a background thread while the
present gains fly on, applied when it is done; an invalid one is refused (STATUSTEXT, PARAM_VALUE
with the unchanged value).
"""

from __future__ import annotations

import dataclasses
import math
import threading

from companion.vehicle_link import (
    _ID_PARAM_REQUEST_LIST,
    _ID_PARAM_REQUEST_READ,
    COMPANION_COMPONENT,
)
from eigenquad_core import link, params
from eigenquad_core.params import Param, ParamTable
from eigenquad_core.transport import Link, param_name

mavlink = link.mavlink


@dataclasses.dataclass(frozen=True)
class ConfigParam:
    """A controller setting as a MAVLink parameter: ``config.<section>.<field> * scale``."""

    name: str  # ≤ 16 characters
    section: str  # "axis", "slew" or "position" (ControllerConfig fields), or "estimator"
    field: str
    low: float  # allowed range, in parameter units (after scale)
    high: float
    scale: float = 1.0


PARAMS = (
    ConfigParam("EQ_ATT_ANGLE", "axis", "angle", 1e-4, 3.0),
    ConfigParam("EQ_ATT_RATE", "axis", "rate", 1e-3, 50.0),
    ConfigParam("EQ_ATT_INT", "axis", "integral", 1e-4, 100.0),
    ConfigParam("EQ_ATT_ACCEL", "axis", "accel", 1e-2, 1e4),
    ConfigParam("EQ_SLEW_RATE", "slew", "max_rate", 0.1, 50.0),
    ConfigParam("EQ_SLEW_ACC", "slew", "accel_fraction", 0.01, 1.0),
    ConfigParam("EQ_SLEW_BW", "slew", "bandwidth", 0.1, 200.0),
    ConfigParam("EQ_SLEW_TAU", "slew", "rate_time", 1e-4, 1.0),
    ConfigParam("EQ_SLEW_ILIM", "slew", "integral_limit", 0.0, 10.0),
    ConfigParam("EQ_SLEW_IWIN", "slew", "integral_window", 0.0, math.pi),
    ConfigParam("EQ_POS_P", "position", "position_scale", 1e-3, 100.0),
    ConfigParam("EQ_POS_V", "position", "velocity_scale", 1e-3, 100.0),
    ConfigParam("EQ_POS_I", "position", "integral_scale", 1e-3, 1e4),
    ConfigParam("EQ_POS_ACC", "position", "accel_scale", 1e-3, 100.0),
    ConfigParam("EQ_TILT_MAX", "position", "max_tilt", 1.0, 89.0, 180.0 / math.pi),
    ConfigParam("EQ_POS_HACC", "position", "max_horizontal_accel", 0.1, 50.0),
    ConfigParam("EQ_POS_UPACC", "position", "max_up_accel", 0.1, 50.0),
    ConfigParam("EQ_POS_DNACC", "position", "max_down_accel", 0.1, 9.0),
    ConfigParam("EQ_POS_ERR", "position", "max_error", 0.01, 100.0),
    ConfigParam("EQ_POS_ILIM", "position", "integral_limit", 0.0, 100.0),
    # The estimator's, not the controller's: the assumed age of a position fix on arrival, s
    # (default: the airframe's [position_sensor] delay).  Held by the node, not ControllerConfig.
    ConfigParam("EQ_POS_DELAY", "estimator", "position_delay", 0.0, 1.0),
)


def param_value(config, p: ConfigParam) -> float:
    """The value parameter p has in a controller configuration, in its MAVLink units."""
    return getattr(getattr(config, p.section), p.field) * p.scale


def with_param(config, p: ConfigParam, value: float):
    """``config`` with one parameter changed (value in parameter units)."""
    section = dataclasses.replace(getattr(config, p.section), **{p.field: value / p.scale})
    return dataclasses.replace(config, **{p.section: section})


class ParamsMixin:
    """The Node's parameter protocol and background gain design."""

    def _make_param_table(self) -> ParamTable:
        """The companion's PARAM table: :data:`PARAMS` read from, and set into, its
        configuration (EQ_POS_DELAY: the estimator's fix delay)."""
        def entry(spec: ConfigParam) -> Param:
            if spec.section == "estimator":
                return Param(spec.name, lambda: self.position_delay, self._set_position_delay,
                             spec.low, spec.high)
            return Param(spec.name, lambda: param_value(self.config, spec),
                         lambda value: self._set_config_param(spec, value), spec.low, spec.high)

        entries = [entry(spec) for spec in PARAMS]
        return ParamTable(entries)

    def _on_param(self, m, reply_to: Link) -> None:
        """PARAM_REQUEST_LIST / READ / SET addressed to the companion (or to every component)."""
        mid = m.get_msgId()
        if mid == _ID_PARAM_REQUEST_LIST:
            for msg in self.param_table.list_messages():
                self._send(msg, reply_to)
        elif mid == _ID_PARAM_REQUEST_READ:
            index = self.param_table.read(m)
            if index is not None:
                self._param_value(index, reply_to)
            elif m.target_component == COMPANION_COMPONENT:
                self._statustext(mavlink.MAV_SEVERITY_WARNING,
                                 f"no parameter {param_name(m.param_id)!r}")
        else:
            self._param_set(m, reply_to)

    def _param_value(self, index: int, to: Link) -> None:
        self._send(self.param_table.value_message(index), to)

    def _param_set(self, m, to: Link) -> None:
        index, outcome = self.param_table.set(m)
        if outcome == params.UNKNOWN:
            if m.target_component != 0:
                self._statustext(mavlink.MAV_SEVERITY_WARNING,
                                 f"no parameter {param_name(m.param_id)!r}")
            return
        if outcome != params.SET:  # not finite, or out of range
            p, value = self.param_table.params[index], float(m.param_value)
            self.bad_values += 1
            self._statustext(mavlink.MAV_SEVERITY_WARNING,
                             f"{p.name} {value:g} refused: {p.low:g}..{p.high:g}")
        self._param_value(index, to)

    def _set_position_delay(self, value: float) -> None:
        """EQ_POS_DELAY: the estimator takes it from its next fix."""
        self.position_delay = self.flight.estimator.position_delay = value
        self.report(f"parameter EQ_POS_DELAY = {value:g}")

    def _set_config_param(self, p: ConfigParam, value: float) -> None:
        """A controller parameter: re-design its gains, or refuse it (STATUSTEXT)."""
        config = with_param(self.config, p, value)
        from companion import gain_cache

        fc = self.flight.fc
        flying = fc.config  # designed (held in memory): what to fall back on
        try:
            # Re-designs the gains; the single-threaded loop applies it from the next tick on.
            # Only from the gain cache here: a design python-control must make is made in a
            # background thread while the present gains fly on (_design_done applies it).
            with gain_cache.only_cached():
                fc.configure(config)
        except gain_cache.NotCached:
            fc.configure(flying)
            self.config = config
            self.report(f"parameter {p.name} = {value:g} (designing its gains)")
            self._design_in_background()
        except Exception as exc:
            fc.configure(flying)
            self._statustext(mavlink.MAV_SEVERITY_WARNING, f"{p.name} {value:g} refused")
            self.once(f"param:{p.name}", f"{p.name} = {value:g} refused: {exc}")
        else:
            self.config = config
            self.report(f"parameter {p.name} = {value:g}")

    def _design_in_background(self) -> None:
        """Design the gains of self.config in a thread (one at a time)."""
        if self.designing is not None:
            return  # _design_done starts the next one for the newest configuration
        from companion.lqr_axis import design_attitude
        from companion.position import design_position

        config, job = self.config, {}

        def work():
            try:
                design_attitude(self.airframe, self.period_us * 1e-6, config.axis)
                design_position(config.position)
            except Exception as exc:
                job["error"] = exc

        job["config"], job["thread"] = config, threading.Thread(target=work, daemon=True)
        self.designing = job
        job["thread"].start()

    def _design_done(self) -> None:
        """Apply a background design once it is ready (from _wall_duties)."""
        job = self.designing
        if job is None or job["thread"].is_alive():
            return
        self.designing = None
        fc = self.flight.fc
        if "error" in job:
            self.config = fc.config
            self._statustext(mavlink.MAV_SEVERITY_WARNING, "parameter refused")
            self.report(f"parameters refused: {job['error']}")
            return
        if job["config"] is self.config:
            fc.configure(self.config)  # from the cache now
            self.report("new gains designed and applied")
        else:
            self._design_in_background()  # set again meanwhile: design the newest
