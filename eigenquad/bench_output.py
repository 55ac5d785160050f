"""The companion's two command paths on an emulated PX4, side by side.

``eigenquad bench output`` (or ``python tools/bench_output.py``) flies, in one run and in
lockstep (same seed, so each flight is one flight), the plant as ``--emulate px4`` against the
companion with ``--output rates`` (SET_ATTITUDE_TARGET body rates and thrust, flown by the
emulated autopilot's rate loop) and with ``--output motors`` (SET_ACTUATOR_CONTROL_TARGET group 0:
normalized moments and thrust into its mixer, PX4 1.13's actuator offboard), and prints for each
the position RMS of ``hover`` (hold 10 m) and ``hover-ground`` (take off, hold 5 m), the settle
time of ``step`` (2 m with a 90° turn, to 5 cm), and the ratios rates / motors (the target: within
1.5).  The emulated autopilot's estimate is the true state, so a still hover is held to a few mm by
both paths (the rates path's thrust learning reads the accelerometer, whose bias moves it by a
millimetre); that ratio is taken against at least :data:`HOVER_FLOOR`.

The scenario's time is the companion's: it starts when the companion begins flying (armed in
OFFBOARD, after its neutral set-point stream and the mode switch), which it prints as "flying the
scenario at vehicle time X s"; the plant's record is cut from there for the scenario's duration.
"""

from __future__ import annotations

import re
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from eigenquad.cli import OneLineParser
from eigenquad.fly import free_udp_port

ROOT = Path(__file__).resolve().parent.parent
SCENARIOS = ("hover", "hover-ground", "step")
HOVER_FLOOR = 0.005  # m: a still hover's RMS below this is at the level of the IMU's bias
_CRASH = re.compile(r"t=([0-9.]+) s: crash")
_START = re.compile(r"flying the scenario at vehicle time ([0-9.]+) s")


def fly_emulated(scenario: str, output: str, emulate: str = "px4", seed: int = 1,
                 timeout: float = 600.0, log: str | None = None) -> dict:
    """One lockstep flight of the companion against ``eigenquad plant --emulate``; its metrics.

    Parameters
    ----------
    scenario : str
        Scenario name or path.
    output : str
        The companion's ``--output`` (motors or rates).
    emulate : str
        px4, ardupilot or none (the generic plant, whose scenario starts at vehicle time 0).
    seed : int
        Both processes' seed.
    timeout : float
        s the companion may take.
    log : str or None
        The companion's ``--log`` file, if one is wanted.

    Returns
    -------
    dict
        :func:`eigenquad.metrics.evaluate`'s row (``crashed`` within the scenario's time), plus
        ``start`` (vehicle s at which the scenario began), ``companion`` and ``plant`` (their
        stderr) and ``landed_disarmed`` (the plant's, at its end).
    """
    from eigenquad.metrics import evaluate
    from eigenquad.sim import Flight
    from eigenquad_core.scenario import load_scenario
    from mixer.airframe import load_airframe

    port = free_udp_port()
    env = {"PYTHONPATH": str(ROOT), "MAVLINK20": "1"}
    import os

    env = dict(os.environ, **env)
    with tempfile.TemporaryDirectory() as tmp:
        result = Path(tmp) / "r.npz"
        cli = [sys.executable, "-m", "eigenquad.cli"]
        plant_log = open(Path(tmp) / "plant.txt", "w+")  # a file: a full pipe would stall it
        plant = subprocess.Popen(
            [*cli, "plant", "--connect", f"udpin:127.0.0.1:{port}", "--emulate", emulate,
             "--scenario", scenario, "--seed", str(seed), "--result", str(result)],
            env=env, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=plant_log,
            text=True)
        comp = subprocess.Popen(
            [*cli, "companion", "--connect", f"udpout:127.0.0.1:{port}", "--scenario", scenario,
             "--seed", str(seed), "--output", output, *(("--log", log) if log else ())],
            env=env, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE, text=True)
        try:
            _, comp_err = comp.communicate(timeout=timeout)
        finally:
            plant.terminate()
            plant.communicate(timeout=60)
            for p in (comp, plant):
                if p.poll() is None:
                    p.kill()
            plant_log.seek(0)
            plant_err = plant_log.read()
            plant_log.close()
        if comp.returncode != 0:
            raise RuntimeError(f"companion exit {comp.returncode}:\n{comp_err}")
        m = _START.search(comp_err)
        if m is None and emulate != "none":
            raise RuntimeError(f"the companion never flew:\n{comp_err}")
        start = float(m.group(1)) if m is not None else 0.0
        with np.load(result) as res:
            data = {k: np.asarray(res[k], dtype=float) for k in
                    ("time", "position", "velocity", "attitude", "rates", "commands")}
            landed = bool(res["landed_disarmed"])
    sc, af = load_scenario(scenario), load_airframe("default")
    # A crash within the scenario's time (a plant run on after the companion's disarm in the air
    # drops the vehicle: not the flight's).
    crashed = any(float(t) <= start + sc.duration for t in _CRASH.findall(plant_err))
    keep = (data["time"] >= start - 1e-9) & (data["time"] <= start + sc.duration + 1e-9)
    data = {k: v[keep] for k, v in data.items()}
    data["time"] = data["time"] - start
    flight = Flight(sc, af, "eigenaxis", data=data, crashed=crashed, landed=False,
                    steps=len(data["time"]) - 1)
    row = evaluate(flight)
    row.update(start=start, companion=comp_err, plant=plant_err, landed_disarmed=landed)
    return row


def main(argv: list[str] | None = None) -> int:
    """Print hover position RMS and step settle time of both paths and their ratios."""
    p = OneLineParser(prog="eigenquad bench output", description=__doc__.split("\n\n")[0])
    p.add_argument("--seed", type=int, default=1)
    args = p.parse_args(argv)
    rows = {output: {sc: fly_emulated(sc, output, seed=args.seed) for sc in SCENARIOS}
            for output in ("motors", "rates")}
    print(f"emulated PX4, lockstep, seed {args.seed}: hover position RMS (m) and step settle "
          "time (s, to 5 cm)")
    print(f"{'output':8s} | {'hover RMS':>10s} | {'hover-ground RMS':>16s} | {'step settle':>11s} "
          f"| {'step overshoot %':>16s}")
    for output, r in rows.items():
        print(f"{output:8s} | {r['hover']['position_rms']:10.5f} | "
              f"{r['hover-ground']['position_rms']:16.4f} | {r['step']['settle_time']:11.2f} | "
              f"{r['step'].get('overshoot', float('nan')):16.1f}")
    m, r = rows["motors"], rows["rates"]
    ratios = {sc: r[sc][key] / max(m[sc][key], floor) for sc, key, floor in (
        ("hover", "position_rms", HOVER_FLOOR), ("hover-ground", "position_rms", 0.0),
        ("step", "settle_time", 0.0))}
    print(f"ratio rates / motors: hover RMS {ratios['hover']:.2f} (against at least "
          f"{HOVER_FLOOR * 1e3:g} mm: the emulated autopilot's estimate is the true state, so "
          f"both hold a still hover to a few mm), hover-ground RMS {ratios['hover-ground']:.2f}, "
          f"step settle {ratios['step']:.2f} (target: each <= 1.5)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
