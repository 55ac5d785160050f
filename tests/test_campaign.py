"""Monte Carlo campaigns on real Dask clusters: exactly-once results through worker loss and
interruption, resumption, refusal of a changed spec, an external scheduler, exact replay.

Kept small (2 cores shared): flights of 1-2 s, a few dozen in all.
"""

from __future__ import annotations

import json
import math
import os
import queue
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from dataclasses import replace
from pathlib import Path

import pytest

from eigenquad import campaign
from eigenquad.campaign_report import Z95, wilson_interval
from eigenquad.describe import airframe_table, scenario_table, write_toml
from eigenquad_core.scenario import load_scenario
from mixer.airframe import load_airframe

ROOT = Path(__file__).resolve().parent.parent
SMOKE = (ROOT / "eigenquad" / "campaigns" / "smoke.toml").read_text()
SHORT = {"duration = 2.0": "duration = 1.0", "attitude_by = 1.0": "attitude_by = 0.5",
         "attitude_deg = 7.0": "attitude_deg = 5.0"}  # level by 0.5 s: most upsets fail it
WAIT = 600.0  # s: generous bound on any event waited for (a 3x slower, loaded machine)


def eigenquad(*args, **kw):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run([sys.executable, "-m", "eigenquad.cli", *args], capture_output=True,
                          text=True, env=env, timeout=WAIT, **kw)


def start(*args) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.Popen(list(args), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=env, start_new_session=True)


def rows_of(out: Path) -> list[dict]:
    from eigenquad.campaign_run import read_flights

    table = read_flights(out)
    return table.to_pylist() if table is not None else []


def assert_exactly_once(rows, flights, controllers=("eigenaxis",)):
    keys = [(r["index"], r["controller"]) for r in rows]
    assert sorted(keys) == sorted((i, c) for i in range(flights) for c in controllers)


def spec_file(tmp_path: Path, changes: dict) -> Path:
    """The smoke campaign with some lines changed, as a file."""
    text = SMOKE
    for old, new in changes.items():
        assert old in text
        text = text.replace(old, new)
    path = tmp_path / "spec.toml"
    path.write_text(text)
    return path


# -- the statistics -------------------------------------------------------------------------------


def test_wilson_interval_matches_published_values():
    # 8 of 10: (0.4902, 0.9433), 50 of 100: (0.4038, 0.5962) (Wilson 1927; as in statsmodels'
    # proportion_confint(method="wilson")); 0 of n: upper bound z^2 / (n + z^2) in closed form.
    lo, hi = wilson_interval(8, 10)
    assert (round(lo, 4), round(hi, 4)) == (0.4902, 0.9433)
    lo, hi = wilson_interval(50, 100)
    assert (round(lo, 4), round(hi, 4)) == (0.4038, 0.5962)
    lo, hi = wilson_interval(0, 10)
    assert lo == 0.0 and hi == pytest.approx(Z95**2 / (10 + Z95**2), rel=1e-12)
    lo, hi = wilson_interval(10, 10)
    assert hi == pytest.approx(1.0) and lo == pytest.approx(10 / (10 + Z95**2), rel=1e-12)
    # It narrows as 1/sqrt(n) for a fixed proportion.
    widths = [wilson_interval(n // 4, n)[1] - wilson_interval(n // 4, n)[0] for n in (400, 1600)]
    assert widths[0] / widths[1] == pytest.approx(2.0, rel=0.02)


# -- sampling -------------------------------------------------------------------------------------


def test_a_flight_depends_on_base_seed_and_index_alone():
    small = campaign.load_campaign("smoke", flights=3)
    large = campaign.load_campaign("smoke", flights=40)
    a, b = campaign.sample_flight(small, 2), campaign.sample_flight(large, 2)
    assert a.params == b.params and a.seed == b.seed == 2
    assert a.scenario == b.scenario and a.airframe == b.airframe
    heavy = campaign.load_campaign("smoke", flights=3, airframe="heavy-x")
    assert heavy.airframe.name != small.airframe.name and heavy.digest != small.digest
    assert campaign.sample_flight(heavy, 2).params == a.params  # the same draws, another frame
    other = campaign.sample_flight(campaign.load_campaign("smoke", seed=7), 2)
    assert other.params["mass_scale"] != a.params["mass_scale"] and other.seed == 9
    # Within the spec's ranges, and applied to the airframe.
    base = load_airframe("default")
    for i in range(20):
        s = campaign.sample_flight(large, i)
        assert 0.9 <= s.params["mass_scale"] <= 1.1
        assert s.airframe.mass == base.mass * s.params["mass_scale"]
        assert all(abs(s.params[c]) <= 3.0 for c in ("p0", "q0", "r0"))
        assert s.scenario.initial.body_rates == (s.params["p0"], s.params["q0"], s.params["r0"])
        assert 0.0 <= s.airframe.position_sensor.delay <= 0.05


def test_initial_attitude_is_uniform_on_so3():
    # Uniform on SO(3): each quaternion component squared has mean 1/4, and the tilt of body z
    # from NED z has cos(tilt) uniform on -1..1 (mean 0, mean square 1/3).
    import numpy as np

    qs = np.array([campaign.uniform_rotation(np.random.default_rng([1, i])) for i in range(4000)])
    assert np.allclose((qs**2).mean(axis=0), 0.25, atol=0.02)
    cos_tilt = 1.0 - 2.0 * (qs[:, 1] ** 2 + qs[:, 2] ** 2)
    assert abs(cos_tilt.mean()) < 0.04 and abs((cos_tilt**2).mean() - 1 / 3) < 0.03


def test_realized_flight_files_load_back_to_the_same_dataclasses(tmp_path):
    spec = campaign.load_campaign("smoke")
    for i in range(5):
        s = campaign.sample_flight(spec, i)
        write_toml(tmp_path / "s.toml", scenario_table(s.scenario), "a comment")
        write_toml(tmp_path / "a.toml", airframe_table(s.airframe))
        sc, af = load_scenario(str(tmp_path / "s.toml")), load_airframe(str(tmp_path / "a.toml"))
        assert replace(sc, source=s.scenario.source) == s.scenario
        assert replace(af, source=s.airframe.source) == s.airframe


def test_judge_ranks_the_first_failing_criterion():
    c = campaign.Criteria(10.0, 2.0, 1.0, 5.0, False)
    ok = {"clearance": 30.0, "crashed": False, "attitude_error_after": 5.0,
          "position_error_after": 0.5, "impact_speed": math.nan}
    assert campaign.judge(ok, c) == {"passed": True, "failed": "", "margin": 0.5}
    late = dict(ok, attitude_error_after=15.0, position_error_after=3.0)
    assert campaign.judge(late, c) == {"passed": False, "failed": "attitude", "margin": -0.5}
    touched = dict(late, clearance=0.0, impact_speed=0.5)  # a soft touch fails, a crash is worse
    assert campaign.judge(touched, c) == {"passed": False, "failed": "ground", "margin": -0.25}
    crash = campaign.judge(dict(touched, crashed=True, impact_speed=6.0), c)
    assert crash["margin"] == -3.0 and crash["failed"] == "ground"


# -- bad specs ------------------------------------------------------------------------------------


@pytest.mark.parametrize("old, new, words", [
    ("seed = 0", "sead = 0", ("sead", "unknown key")),
    ("flights = 8", "flihgts = 8", ("flights", "missing")),
    ("inertia_scale = {uniform = [0.9, 1.1]}", "inertia_scale = {uniform = [1.1, 0.9]}",
     ("vary.inertia_scale.uniform", "below")),
    ("mass_scale = {normal", "mass_scale = {normall", ("vary.mass_scale", "give one of")),
    ('scenario = "upset"', 'scenario = "no-such"', ("scenario", "no such scenario")),
    ("attitude_by = 1.0", "attitude_by = 5.0", ("pass.attitude_by", "after the end")),
    ('scenario = "upset"', 'scenario = "mission"', ("duration", "set-point at 5 s")),
    ("thrust_coefficient_scale = {uniform = [0.95, 1.05]}",
     "thrust_coefficient_scale = {uniform = [0.4, 1.05]}", ("vary", "cannot lift")),
])
def test_a_bad_spec_is_one_line_naming_file_and_key(tmp_path, old, new, words):
    assert old in SMOKE
    path = tmp_path / "bad.toml"
    path.write_text(SMOKE.replace(old, new))
    run = eigenquad("campaign", str(path), "--out", str(tmp_path / "out"))
    assert run.returncode == 2 and "Traceback" not in run.stderr
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1, run.stderr
    assert str(path) in lines[0]
    for w in words:
        assert w in lines[0]
    assert not (tmp_path / "out").exists()


# -- on real clusters -----------------------------------------------------------------------------


def test_a_killed_worker_loses_no_flight_and_doubles_none(tmp_path):
    """Two worker processes; after the first part is written one is killed (SIGKILL): Dask runs
    its batches again, and the Parquet rows hold every flight exactly once."""
    from eigenquad.campaign_run import local_cluster, run

    spec = campaign.load_campaign(str(spec_file(tmp_path, SHORT)),
                                  flights=12)
    assert spec.batches == 6
    cluster, client = local_cluster(2)
    killed = []
    try:
        pids = client.run(os.getpid)

        def kill_one(b):
            if not killed:
                pid = next(iter(pids.values()))
                os.kill(pid, signal.SIGKILL)
                killed.append(pid)

        result = run(spec, tmp_path / "out", client, on_part=kill_one)
        after = client.run(os.getpid)
    finally:
        client.close()
        cluster.close()
    assert killed and killed[0] not in after.values()  # a worker process really died
    assert not result.interrupted and result.batches_written == 6
    rows = rows_of(tmp_path / "out")
    assert_exactly_once(rows, 12)
    assert all(r["steps"] == 1000 for r in rows)
    assert sorted(p.name for p in (tmp_path / "out" / "flights").iterdir()) == \
        [f"part-{b:05d}.parquet" for b in range(6)]


def test_a_batch_that_kills_every_worker_it_meets_is_reported_not_a_traceback(tmp_path):
    """A batch whose flight takes its worker down each time (Dask gives up on it with
    KilledWorker): the other batches are written, and the run says which batch was lost."""
    from dataclasses import fields

    from eigenquad.campaign_run import local_cluster, run

    class Deadly(campaign.CampaignSpec):  # local, so it travels to the workers by value
        def batch_indices(self, b):
            if b == 1:
                os._exit(3)  # what a segfault in a flight looks like to Dask
            return super().batch_indices(b)

    base = campaign.load_campaign(str(spec_file(tmp_path, SHORT)), flights=6)
    spec = Deadly(**{f.name: getattr(base, f.name) for f in fields(base)})
    cluster, client = local_cluster(2)
    try:
        result = run(spec, tmp_path / "out", client)
    finally:
        client.close()
        cluster.close()
    assert list(result.lost) == [1] and "KilledWorker" in result.lost[1]
    assert result.batches_written == spec.batches - 1
    written = {r["batch"] for r in rows_of(tmp_path / "out")}
    assert written == set(range(spec.batches)) - {1}


def _wait_for(predicate, proc, what):
    deadline = time.monotonic() + WAIT
    while not predicate():
        if proc.poll() is not None:
            raise AssertionError(f"ended before {what}: {proc.stderr.read()}")
        if time.monotonic() > deadline:
            raise AssertionError(f"no {what} within {WAIT:g} s")
        time.sleep(0.05)


def test_stopped_campaign_resumes_and_its_worst_flight_replays(tmp_path):
    out = tmp_path / "out"
    # 200 batches: batched flights are quick, and the stop must land while batches remain.
    flights = 400
    proc = start(sys.executable, "-m", "eigenquad.cli", "campaign", "smoke", "--out", str(out),
                 "--workers", "1", "--json", "--flights", str(flights))
    parts = out / "flights"
    _wait_for(lambda: parts.is_dir() and any(parts.glob("part-*.parquet")), proc, "a part file")
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=WAIT)
    assert proc.returncode == 130, err
    assert "interrupted" in err and "run again to resume" in err
    kept = {p.name: p.read_bytes() for p in parts.glob("part-*.parquet")}
    assert 1 <= len(kept) < flights // 2
    first = rows_of(out)
    run = eigenquad("campaign", "smoke", "--out", str(out), "--workers", "1", "--json",
                    "--flights", str(flights))
    assert run.returncode == 0, run.stderr
    summary = json.loads(run.stdout)
    assert summary["resumed_batches"] == len(kept)
    assert summary["flights_flown_now"] == flights - len(first)
    assert {p.name: p.read_bytes() for p in parts.glob("part-*.parquet")
            if p.name in kept} == kept  # what was written stays as it was
    rows = rows_of(out)
    assert_exactly_once(rows, flights)
    assert summary["flights"] == flights and summary["passed"] + summary["failed"] == flights
    assert summary["passed"] == sum(r["passed"] for r in rows)
    assert summary["vehicle_steps_per_second"] > 0 and summary["wall_s"] > 0
    assert all((out / n).stat().st_size > 10000 for n in ("histograms.png", "failures.png"))
    # The worst flight, replayed from its two files, flies to the very same metrics.
    worst = summary["worst"][0]
    assert summary["worst_seeds"][0] == worst["seed"]
    assert worst["seed"] == worst["index"] and not next(
        r for r in rows if r["index"] == worst["index"])["passed"]
    row = next(r for r in rows if r["index"] == worst["index"])
    sc, af = out / "worst_1_scenario.toml", out / "worst_1_airframe.toml"
    again = campaign.fly_flight(load_scenario(str(sc)), load_airframe(str(af)),
                                worst["controller"], worst["seed"],
                                campaign.load_campaign("smoke").settings)
    for key, value in again.items():
        assert value == row[key] or (value != value and row[key] != row[key]), key
    sim = subprocess.run(worst["replay"].replace("eigenquad", f"{sys.executable} -m "
                                                 "eigenquad.cli", 1).split(),
                         capture_output=True, text=True, timeout=WAIT,
                         env=dict(os.environ, PYTHONPATH=str(ROOT)))
    header, line = sim.stdout.strip().splitlines()[:2]

    def cell(label):  # the table is right-aligned: a value ends where its label ends
        end = header.index(label) + len(label)
        return line[:end].split()[-1]

    assert cell("pos rms m") == f"{row['position_rms']:.3f}"
    assert cell("final pos m") == f"{row['final_position_error']:.3f}"
    assert cell("final att deg") == f"{row['final_attitude_error']:.2f}"
    assert cell("alt loss m") == f"{row['altitude_loss']:.2f}"


def test_a_changed_spec_refuses_and_fresh_starts_over(tmp_path):
    out = tmp_path / "out"
    path = spec_file(tmp_path, {**SHORT, "flights = 8": "flights = 2"})
    first = eigenquad("campaign", str(path), "--out", str(out), "--workers", "1", "--json")
    assert first.returncode == 0, first.stderr
    assert json.loads(first.stdout)["flights_flown_now"] == 2
    again = eigenquad("campaign", str(path), "--out", str(out), "--workers", "1", "--json")
    assert json.loads(again.stdout)["flights_flown_now"] == 0  # all there: nothing flown
    path.write_text(path.read_text().replace("attitude_deg = 5.0", "attitude_deg = 25.0"))
    refused = eigenquad("campaign", str(path), "--out", str(out), "--workers", "1")
    assert refused.returncode == 2 and "Traceback" not in refused.stderr
    assert len(refused.stderr.strip().splitlines()) == 1 and "--fresh" in refused.stderr
    other_seed = eigenquad("campaign", str(path), "--out", str(out), "--seed", "3")
    assert other_seed.returncode == 2
    fresh = eigenquad("campaign", str(path), "--out", str(out), "--workers", "1", "--fresh",
                      "--json", "--controller", "eigenaxis,euler")
    assert fresh.returncode == 0, fresh.stderr
    summary = json.loads(fresh.stdout)
    assert summary["resumed_batches"] == 0 and summary["flights"] == 4
    assert summary["sampled_flights"] == 2
    assert summary["pairs"]["pairs"] == 2
    rows = rows_of(out)
    assert_exactly_once(rows, 2, ("eigenaxis", "euler"))
    for i in range(2):  # the pair flew the same sampled flight with the same seed
        a, b = (r for r in rows if r["index"] == i)
        assert a["seed"] == b["seed"] and a["mass_scale"] == b["mass_scale"]
        assert a["position_rms"] != b["position_rms"]


class _Lines:
    """A process's stderr lines, read in a thread, waited for with a timeout."""

    def __init__(self, proc):
        self.q: queue.Queue = queue.Queue()
        self.seen: list[str] = []
        threading.Thread(target=self._read, args=(proc.stderr,), daemon=True).start()

    def _read(self, stream):
        for line in stream:
            self.q.put(line)

    def wait_for(self, text) -> str:
        deadline = time.monotonic() + WAIT
        while time.monotonic() < deadline:
            try:
                line = self.q.get(timeout=1.0)
            except queue.Empty:
                continue
            self.seen.append(line)
            if text in line:
                return line
        raise AssertionError(f"no line with {text!r}: {''.join(self.seen)}")


def test_campaign_on_a_separately_started_scheduler_and_worker(tmp_path):
    dask = shutil.which("dask", path=str(Path(sys.executable).parent)) or shutil.which("dask")
    assert dask, "the dask command comes with dask[distributed]"
    scheduler = start(dask, "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard")
    procs = [scheduler]
    try:
        line = _Lines(scheduler).wait_for("Scheduler at:")
        address = line.split("Scheduler at:")[1].split()[0]
        assert address.startswith("tcp://127.0.0.1:")
        worker = start(dask, "worker", address, "--nthreads", "1", "--nworkers", "1",
                       "--no-dashboard", "--host", "127.0.0.1")
        procs.append(worker)
        _Lines(worker).wait_for("Registered to")
        path = spec_file(tmp_path, SHORT)
        run = eigenquad("campaign", str(path), "--scheduler", address, "--out",
                        str(tmp_path / "out"), "--flights", "4", "--json")
        assert run.returncode == 0, run.stderr
        summary = json.loads(run.stdout)
        assert summary["flights"] == 4 and summary["flights_flown_now"] == 4
        assert_exactly_once(rows_of(tmp_path / "out"), 4)
        assert worker.poll() is None and scheduler.poll() is None  # the cluster outlives it
    finally:
        for p in reversed(procs):
            p.send_signal(signal.SIGTERM)
        for p in reversed(procs):
            try:
                p.wait(timeout=60)
            except subprocess.TimeoutExpired:
                p.kill()


def test_bench_campaign_prints_its_figures():
    run = eigenquad("bench", "campaign", "--campaign", "smoke", "--flights", "2", "--batch", "1",
                    "--sample", "1", "--workers", "1")
    assert run.returncode == 0, run.stderr
    out = run.stdout
    assert "per-flight loop, in process" in out and "baseline:" in out
    assert "batched, in process" in out
    assert "LocalCluster, 1 worker" in out and "2 flights" in out
    figures = [float(m) for m in re.findall(r"flights/min, +([0-9.]+) vehicle-steps/s", out)]
    assert len(figures) == 3 and all(f > 0 for f in figures)  # per flight, batched, 1 worker
    bad = eigenquad("bench", "campaign", "--workers", "0")
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1


def test_campaign_help_names_every_option():
    run = eigenquad("campaign", "--help")
    assert run.returncode == 0
    for option in ("--workers", "--scheduler", "--out", "--flights", "--airframe", "--seed",
                   "--controller", "--fresh", "--json"):
        assert option in run.stdout
    both = eigenquad("campaign", "smoke", "--workers", "1", "--scheduler", "tcp://127.0.0.1:1")
    assert both.returncode == 2 and "not allowed with" in both.stderr
    bad = eigenquad("campaign", "smoke", "--controller", "eigenaxis,pid")
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1


def test_a_known_failure_region_shows_in_the_results(tmp_path):
    """The overload campaign loads the frame up to 1.8 times its mass (thrust-to-weight 1.9 down
    to 1.07): light frames right themselves and hold the point, the failures are all heavy."""
    out = tmp_path / "out"
    run = eigenquad("campaign", "overload", "--flights", "12", "--out", str(out), "--workers",
                    "1", "--json")
    assert run.returncode == 0, run.stderr
    rows = rows_of(out)
    assert_exactly_once(rows, 12)
    heavy = [r for r in rows if r["mass_scale"] > 1.4]
    light = [r for r in rows if r["mass_scale"] < 1.35]
    assert heavy and light
    assert all(r["passed"] for r in light)
    assert not all(r["passed"] for r in heavy)
    mean = lambda rs: sum(r["margin"] for r in rs) / len(rs)  # noqa: E731
    assert mean(heavy) < mean(light) - 0.5
    summary = json.loads(run.stdout)
    assert summary["failed"] == sum(not r["passed"] for r in rows)
    assert set(summary["worst_seeds"][:2]) <= {r["seed"] for r in heavy}  # the worst are heavy
