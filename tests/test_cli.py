"""The eigenquad command line, run as a user runs it: real processes, real files."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
DEFAULT_AIRFRAME = (ROOT / "mixer" / "airframes" / "default.toml").read_text()
HOVER = (ROOT / "eigenquad_core" / "scenarios" / "hover.toml").read_text()


def eigenquad(*args, cwd=None):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run([sys.executable, "-m", "eigenquad.cli", *args], capture_output=True,
                          text=True, env=env, cwd=cwd, timeout=300)


def test_help_on_every_subcommand():
    top = eigenquad("--help")
    assert top.returncode == 0 and "sim" in top.stdout and "bench" in top.stdout
    sim = eigenquad("sim", "--help")
    assert sim.returncode == 0
    for option in ("--scenario", "--airframe", "--controller", "--seed", "--log"):
        assert option in sim.stdout


def test_sim_prints_a_result_table():
    run = eigenquad("sim", "--scenario", "yaw", "--airframe", "quad-x")
    assert run.returncode == 0, run.stderr
    header, row = run.stdout.strip().splitlines()[:2]
    assert "settle s" in header and "path ratio" in header
    assert row.split()[:3] == ["yaw", "eigenaxis", "quad-x"]


def _one_line_error(run, *words):
    assert run.returncode == 2
    assert "Traceback" not in run.stderr
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1, run.stderr
    for w in words:
        assert w in lines[0]
    return lines[0]


AIRFRAME_CASES = {
    "missing key": (DEFAULT_AIRFRAME.replace("mass = 1.5", ""), "mass", "missing"),
    "wrong type": (DEFAULT_AIRFRAME.replace("mass = 1.5", 'mass = "heavy"'), "mass", "number"),
    "negative": (DEFAULT_AIRFRAME.replace("mass = 1.5", "mass = -1.5"), "mass", "positive"),
    "unknown key": (DEFAULT_AIRFRAME.replace("mass = 1.5", "mass = 1.5\nmas = 2"), "mas",
                    "unknown"),
    "bad spin": (DEFAULT_AIRFRAME.replace('spin = "cw"', 'spin = "up"', 1), "rotor[1].spin",
                 "cw"),
    "rotors on a line": (DEFAULT_AIRFRAME.replace("[0.0, 0.25, 0.0]", "[0.5, 0.0, 0.0]")
                         .replace("[0.0, -0.25, 0.0]", "[-0.5, 0.0, 0.0]"), "rotor", "roll"),
    "too weak": (DEFAULT_AIRFRAME.replace("max_speed = 1100.0", "max_speed = 700.0"),
                 "max_speed", "weight"),
    "not toml": ("mass = = 1", "", "TOML"),
    "negative fix delay": (DEFAULT_AIRFRAME.replace("delay = 0.0 ", "delay = -0.1 "),
                           "position_sensor.delay", "at least"),
    "zero fix rate": (DEFAULT_AIRFRAME.replace("rate = 50.0", "rate = 0.0"),
                      "position_sensor.rate", "positive"),
}


@pytest.mark.parametrize("case", sorted(AIRFRAME_CASES))
def test_bad_airframe_is_one_line_exit_2_and_nothing_written(tmp_path, case):
    text, key, problem = AIRFRAME_CASES[case]
    path = tmp_path / "bad.toml"
    path.write_text(text)
    log = tmp_path / "flight.tlog"
    run = eigenquad("sim", "--airframe", str(path), "--log", str(log))
    _one_line_error(run, str(path), key, problem)
    assert not log.exists()


SCENARIO_CASES = {
    "negative duration": (HOVER.replace("duration = 10.0", "duration = -1.0"), "duration"),
    "unknown key": (HOVER.replace("duration = 10.0", "duration = 10.0\nspeed = 3"), "speed"),
    "bad motors": (HOVER.replace('motors = "hover"', 'motors = "fast"'), "initial.motors"),
}


@pytest.mark.parametrize("case", sorted(SCENARIO_CASES))
def test_bad_scenario_is_one_line_exit_2(tmp_path, case):
    text, key = SCENARIO_CASES[case]
    path = tmp_path / "bad.toml"
    path.write_text(text)
    _one_line_error(eigenquad("sim", "--scenario", str(path)), str(path), key)


def test_bad_command_line_values():
    _one_line_error(eigenquad("sim", "--seed", "abc"), "--seed", "abc")
    _one_line_error(eigenquad("fly", "--controller", "pid"), "--controller", "pid")
    _one_line_error(eigenquad("no-such-command"), "no-such-command")
    for bad in ("-5", "nan", "inf", "fast"):
        _one_line_error(eigenquad("sim", "--rate", bad), "--rate")
    _one_line_error(eigenquad("sim", "--rate", "1000", "--control-rate", "300"),
                    "--control-rate")
    _one_line_error(eigenquad("sim", "--scenario", "no-such-scenario"), "no-such-scenario",
                    "shipped")


def test_log_is_a_tlog_in_simulated_time(tmp_path):
    os.environ["MAVLINK20"] = "1"
    from pymavlink import mavutil

    log = tmp_path / "hover.tlog"
    short = tmp_path / "short.toml"
    short.write_text(HOVER.replace("duration = 10.0", "duration = 1.0"))
    run = eigenquad("sim", "--scenario", str(short), "--log", str(log))
    assert run.returncode == 0, run.stderr
    conn = mavutil.mavlink_connection(str(log), dialect="common")
    counts: dict[str, int] = {}
    last_stamp = -1.0
    while (msg := conn.recv_match()) is not None:
        name = msg.get_type()
        counts[name] = counts.get(name, 0) + 1
        stamp = msg._timestamp
        assert stamp >= last_stamp  # records in simulated-time order
        last_stamp = stamp
        if name == "ATTITUDE_QUATERNION":
            assert abs(msg.time_boot_ms / 1000.0 - stamp) < 1e-3
        if name in ("HIL_SENSOR", "HIL_ACTUATOR_CONTROLS"):
            assert abs(msg.time_usec / 1e6 - stamp) < 1e-6
    assert last_stamp == pytest.approx(1.0)  # the flight's 1 s, not the wall clock
    assert counts["ATTITUDE_QUATERNION"] >= 100 and counts["LOCAL_POSITION_NED"] >= 100
    assert counts["HIL_SENSOR"] == 1001  # 1 kHz IMU, t = 0 .. 1 s
    assert counts["HIL_ACTUATOR_CONTROLS"] == 1001  # every command the controller produced


def test_bench_control_prints_figures_and_the_baseline_ratio():
    run = eigenquad("bench", "control", "--scenarios", "yaw", "--attitude-airframes", "")
    assert run.returncode == 0, run.stderr
    lines = run.stdout.splitlines()
    assert lines[0].split()[:3] == ["scenario", "controller", "airframe"]
    assert [ln.split()[1] for ln in lines[1:3]] == ["eigenaxis", "euler"]
    assert any(ln.startswith("closed loop, in-process:") and "steps/s" in ln for ln in lines)
    assert any(ln.startswith("ratio closed/bare:") for ln in lines)


def test_bench_sitl_prints_every_figure_beside_the_transport_bound():
    run = eigenquad("bench", "sitl", "--duration", "2", "--startup-repeats", "1")
    assert run.returncode == 0, run.stderr
    out = run.stdout
    for figure in ("round trips/s", "control  250 Hz:", "control 1000 Hz:",
                   "motor command latency: median", "ratio to the bare round trip",
                   "IMU stream: mean period", "companion start-up (process start to first motor",
                   "pymavlink.dialects.v20.common\"", "cold gain cache"):
        assert figure in out, out
    m = re.search(r"warm gain cache (\d+) ms; bare .* (\d+) ms; ratio ([0-9.]+)", out)
    assert m and float(m.group(3)) == pytest.approx(int(m.group(1)) / int(m.group(2)), rel=0.05)


def test_bench_control_prints_both_path_ratios_on_the_attitude_targets():
    run = eigenquad("bench", "control", "--scenarios", "hover", "--attitude-targets", "1",
                    "--attitude-airframes", "quad-x")
    assert run.returncode == 0, run.stderr
    lines = run.stdout.splitlines()
    head = lines.index(next(ln for ln in lines if ln.startswith("attitude set-points")))
    assert lines[head + 1].split()[:2] == ["airframe", "target"]
    rows = [ln.split() for ln in lines[head + 2:head + 6]]
    assert [r[1] for r in rows[:2]] == ["attitude", "attitude-large"]
    for r in rows[:2]:  # eigenaxis and Euler path ratios side by side, both reached
        eigen, euler = float(r[3]), float(r[4])
        assert eigen <= 1.02 and 1.0 <= euler
    assert any(ln.startswith("quad-x: 1 random targets") and "reached 1/1; euler" in ln
               and ln.endswith("reached 1/1") for ln in lines)


def test_bench_control_bad_values_are_one_line_exit_2():
    tool = [sys.executable, str(Path(__file__).resolve().parent.parent / "tools"
                                / "bench_control.py")]
    for args, words in ((["--attitude-targets", "-1"], ("--attitude-targets", "-1")),
                        (["--attitude-airframes", "nope"], ("nope", "airframe"))):
        _one_line_error(subprocess.run(tool + args, capture_output=True, text=True, timeout=120),
                        *words)
