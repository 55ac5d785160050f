"""Replay benchmark: log reading throughput against the tools users have, in one run.

``eigenquad bench replay`` (or ``python tools/bench_replay.py``) times whole processes, side by side
on the same machine and moment (figures on a shared machine are noisy: the ratios are the result):

* tlog (default: the 2.7 MB dronekit log): pymavlink's ``mavlogdump.py --quiet``, a plain
  pymavlink ``recv_match`` loop, and ``eigenquad replay --json`` (the bulk numpy framer), each
  with the number of valid messages it read;
* damage: the same tlog with one good record stamped far in the future just before a bad packet
  at 30% of the file (pymavlink's timestamp scan then skips the rest), messages read by each;
* ULog: ``eigenquad replay --json`` against a python process that imports pyulog and loads the
  log (the floor for anything built on pyulog).

Each command runs ``--repeat`` times; the best (least disturbed) wall time is reported.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

from eigenquad.cli import OneLineParser

# The real logs it reads: the folder EIGENQUAD_LOGS names, else the checkout's own copies
# (tests/data/logs, kept in the repository so that a clone runs alone), else shared/logs beside it.
_CHECKOUT = Path(__file__).resolve().parent.parent
LOGS = Path(os.environ.get("EIGENQUAD_LOGS")
            or next((d for d in (_CHECKOUT / "tests" / "data" / "logs",
                                 _CHECKOUT.parent / "shared" / "logs") if d.is_dir()),
                    _CHECKOUT / "tests" / "data" / "logs"))
TLOG = LOGS / "real_arducopter_quad_3dr_dronekit_flight_replay.tlog"
ULOG = LOGS / "real_px4_quad_fmuv6c_battery_brownout.ulg"

RECV_LOOP = """
import os, sys
os.environ['MAVLINK20'] = '1'
from pymavlink import mavutil
m = mavutil.mavlink_connection(sys.argv[1], dialect='ardupilotmega')
n = 0
while (msg := m.recv_match()) is not None:
    n += msg.get_type() != 'BAD_DATA'
print(n)
"""
PYULOG_LOAD = "import sys, pyulog; pyulog.ULog(sys.argv[1])"


def timed(cmd: list[str], repeat: int) -> tuple[float, str]:
    """Best wall time (s) of ``repeat`` runs of a command, and its last stdout."""
    best, out = float("inf"), ""
    env = dict(os.environ, MAVLINK20="1")
    for _ in range(repeat):
        t0 = time.perf_counter()
        p = subprocess.run(cmd, capture_output=True, text=True, env=env)
        best = min(best, time.perf_counter() - t0)
        if p.returncode != 0:
            raise RuntimeError(f"{' '.join(cmd)}: exit {p.returncode}: {p.stderr.strip()[-300:]}")
        out = p.stdout
    return best, out


def mavlogdump() -> str:
    """Path of pymavlink's mavlogdump.py next to this interpreter (pip installs it there)."""
    path = Path(sys.executable).parent / "mavlogdump.py"
    if not path.exists():
        raise FileNotFoundError(f"{path}: pymavlink's mavlogdump.py not found next to python")
    return str(path)


def bogus_stamp_copy(path: str, out: str) -> int:
    """Write a copy of a tlog whose good record before the first skip past 30% of the file
    carries a timestamp 2**62 µs (year 146 000): the frame itself stays valid.  The number of
    valid frames in the original."""
    import struct

    import numpy as np

    from eigenquad_core.tlog_frames import frame_file

    data = bytearray(Path(path).read_bytes())
    f = frame_file(bytes(data))
    later = [a for a, _ in f.skips if a > 0.3 * len(data)]
    at = later[0] if later else int(0.3 * len(data))
    i = max(int(np.searchsorted(f.start, at)) - 1, 0)
    s = int(f.start[i]) - 8
    data[s:s + 8] = struct.pack(">Q", 2 ** 62)
    Path(out).write_bytes(bytes(data))
    return len(f.start)


def damage(path: str, py: str, ours: list[str]) -> None:
    """Messages pymavlink and eigenquad read from a copy with one bogus timestamp."""
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        copy = str(Path(tmp) / "bogus_stamp.tlog")
        total = bogus_stamp_copy(path, copy)
        _, out = timed([py, "-c", RECV_LOOP, copy], 1)
        n_pymav = int(out.strip())
        _, out = timed([*ours, copy, "--json"], 1)
        d = json.loads(out)
    print(f"damage: one good record stamped 2**62 us before a bad packet at 30% of the file "
          f"({total} valid frames):")
    print(f"  pymavlink recv_match: {n_pymav} messages ({100 * (1 - n_pymav / total):.0f}% lost, "
          "nothing said)")
    print(f"  eigenquad replay:     {d['messages']} messages; reports: {'; '.join(d['damage'])}")


def main(argv: list[str] | None = None) -> int:
    """Run the replay benchmark and print its figures; exit status 0 (2 for a missing log)."""
    p = OneLineParser(prog="eigenquad bench replay", description=__doc__.split("\n")[0])
    p.add_argument("--tlog", default=str(TLOG), metavar="FILE.tlog")
    p.add_argument("--ulog", default=str(ULOG), metavar="FILE.ulg")
    p.add_argument("--repeat", type=int, default=3, help="runs per command (best is kept)")
    args = p.parse_args(argv)
    for f in (args.tlog, args.ulog):
        if not Path(f).is_file():
            print(f"eigenquad bench replay: {f}: no such log", file=sys.stderr)
            return 2
    py = sys.executable
    ours = [py, "-m", "eigenquad.cli", "replay"]
    size = Path(args.tlog).stat().st_size / 1e6
    print(f"tlog {args.tlog} ({size:.1f} MB), best of {args.repeat} whole-process runs:")
    t_dump, _ = timed([py, mavlogdump(), "--quiet", args.tlog], args.repeat)
    t_loop, out = timed([py, "-c", RECV_LOOP, args.tlog], args.repeat)
    n_pymav = int(out.strip())
    t_ours, out = timed([*ours, args.tlog, "--json"], args.repeat)
    d = json.loads(out)
    rows = [("mavlogdump.py --quiet", t_dump, n_pymav), ("pymavlink recv_match loop", t_loop,
                                                         n_pymav),
            ("eigenquad replay --json", t_ours, d["messages"])]
    print(f"  {'':28s} {'wall s':>8s} {'messages':>9s} {'msg/s':>9s} {'vs mavlogdump':>14s}")
    for name, t, n in rows:
        print(f"  {name:28s} {t:8.3f} {n:9d} {n / t:9.0f} {t_dump / t:13.1f}x")
    print(f"  eigenquad: {d['bad_packets']} bad packets {d['bad_ids']}, "
          f"{d['skipped_bytes']} bytes skipped, {len(d['clock_resets'])} clock reset(s); "
          f"{d['messages'] - n_pymav:+d} messages vs pymavlink")
    damage(args.tlog, py, ours)
    size = Path(args.ulog).stat().st_size / 1e6
    print(f"ulog {args.ulog} ({size:.1f} MB):")
    t_pyulog, _ = timed([py, "-c", PYULOG_LOAD, args.ulog], args.repeat)
    t_ulog, out = timed([*ours, args.ulog, "--json"], args.repeat)
    n = json.loads(out)["messages"]
    print(f"  {'python: import pyulog; ULog(path)':36s} {t_pyulog:8.3f} s")
    print(f"  {'eigenquad replay --json':36s} {t_ulog:8.3f} s  ({n} messages)  "
          f"{t_ulog / t_pyulog:.2f}x pyulog's load (target <= 1.5x)")
    return 0
