"""The plant's clock: the step loop, in lockstep (each control tick waits for its motor
command; simulated time is the only clock) or paced by the wall clock, with the failsafe timing
(no answer within ``--actuator-timeout``: real time until commands return).
"""

from __future__ import annotations

import os
import select
import time

from eigenquad_core import link

M = link.mavlink

DEFAULT_CONTROL_RATE = 250.0  # Hz, lockstep control ticks (mavlink protocol)
MAX_LAG = 0.2  # s: real time more than this late re-anchors the clock instead of bursting
LANDED_AFTER = 0.5  # s airborne before a touchdown counts as a landing (not a bounce)


class ClockMixin:
    """The PlantServer's step loop and waits (lockstep or real time)."""

    def _wait_io(self, timeout: float) -> None:
        """Block until input, a signal or ``timeout`` s; handle whatever arrived."""
        self.link.poll(time.monotonic())  # a serial device that vanished: look for it again
        fd = self.link.fileno()  # None: a TCP client link down, a serial device not there
        if self.shaper is not None:  # wake up for the next held-back packet
            timeout = min(timeout, self.shaper.next_release() - time.perf_counter())
        try:
            if fd is None:
                raise ValueError("not connected")
            ready, _, _ = select.select([fd, self._wake_r], [], [], max(timeout, 0.0))
        except (OSError, ValueError):
            ready = []
            time.sleep(min(max(timeout, 0.0), 0.01))
        if self._wake_r in ready:
            try:
                os.read(self._wake_r, 512)
            except OSError:
                pass
        self._receive()

    def _wait_for_peer(self) -> None:
        """Until the first HEARTBEAT from a peer (sending ours at 1 Hz if the link allows)."""
        next_hb = time.perf_counter()
        while not self.peer_seen and not self.stop:
            now = time.perf_counter()
            if self.link.talks_first and now >= next_hb and not self.px4:
                self._send(self._heartbeat(0))  # so that the peer learns our address
                next_hb = now + 1.0
            self._wait_io(min(1.0, next_hb - now) if self.link.talks_first else 1.0)

    def _wait_answer(self) -> None:
        """Lockstep: block until the tick's motor command arrives, or fail safe after a timeout."""
        self.answered = False
        if self.pending is not None:
            commands, armed_flag = self.pending
            self.pending = None
            self.answered = True
            self._accept(commands, armed_flag)
            return
        self.awaiting = self._usec()
        deadline = time.perf_counter() + self.actuator_timeout
        while not self.answered and not self.stop:
            remaining = deadline - time.perf_counter()
            if remaining <= 0:
                self._failsafe(f"no motor command for tick {self.awaiting} us within "
                               f"{self.actuator_timeout:g} s (wall); running in real time")
                break
            self._wait_io(remaining)
        self.awaiting = None

    def run(self) -> None:
        p = self.plant
        self._wait_for_peer()
        self.wall_start = time.perf_counter()
        self.cpu_start = time.process_time()
        self.last_cmd_time = 0.0
        self._motors()
        total = None if self.duration is None else round(self.duration * p.rate)
        dt = p.dt
        control_every, record_every = self.control_every, self.record_every
        lockstep = self.lockstep
        emulation = self.emulation
        anchor_wall, anchor_step = self.wall_start, 0
        paced = not lockstep
        self._queue = [] if lockstep else None
        while not self.stop:
            k = p.steps
            t_us = round(p.time * 1e6)
            if t_us >= self._next_any:
                self._streams(t_us)
            self._sensors()
            if k % record_every == 0:
                self._record()
            if total is not None and k >= total:
                break
            tick = k % control_every == 0
            if tick:
                self.ticks += 1
            if lockstep and not self.fs_active and self.hil_peer:
                if paced:  # lockstep is back: the clock no longer paces
                    paced = False
                    self._queue = []
                if tick:
                    self._flush()
                    self._wait_answer()
                    if self.fs_active:
                        paced = True
                        anchor_wall, anchor_step = time.perf_counter(), k
                        self._flush()
                        self._queue = None
            else:
                if not paced:
                    paced = True
                    anchor_wall, anchor_step = time.perf_counter(), k
                    self._flush()
                    self._queue = None
                target = anchor_wall + (k + 1 - anchor_step) * dt
                now = time.perf_counter()
                if now - target > MAX_LAG:  # hopelessly late (stopped, overloaded): re-anchor
                    anchor_wall, anchor_step = now, k + 1
                    target = now
                while True:
                    remaining = target - time.perf_counter()
                    if remaining <= 0 or self.stop:
                        self._receive()
                        break
                    self._wait_io(remaining)
                if (not lockstep and self.armed and not self.fs_active and emulation is None
                        and p.time - self.last_cmd_time > self.actuator_timeout):
                    self._failsafe(f"no motor command for {self.actuator_timeout:g} s")
            if self.stop:
                break
            if emulation is not None:  # the emulated autopilot flies this step
                emulation.step()
            p.step()
            if p.events is not None and p.events.said:  # a scenario event: said at its time
                for text in p.take_event_messages():
                    self._say(M.MAV_SEVERITY_WARNING, text)
            if len(p.touchdowns) != self._touchdowns:
                self._touchdown()
            elif self._airborne_since is None and not p.on_ground:
                self._airborne_since = p.time
        self._flush()
        self._queue = None
        self.wall_end = time.perf_counter()
        self.cpu_end = time.process_time()

    def _touchdown(self) -> None:
        p = self.plant
        self._touchdowns = len(p.touchdowns)
        td = p.touchdowns[-1]
        airborne = p.time - (p.time if self._airborne_since is None else self._airborne_since)
        self._airborne_since = None
        if td.crash:
            self._say(M.MAV_SEVERITY_CRITICAL, f"crash: touchdown at {td.speed:.2f} m/s")
        elif airborne >= LANDED_AFTER:  # not a bounce or a hop
            self._say(M.MAV_SEVERITY_INFO, f"landed at {td.speed:.2f} m/s")
