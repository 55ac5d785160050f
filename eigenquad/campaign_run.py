"""Running a campaign on Dask distributed, into a Parquet dataset that survives interruptions.

Batches of flights are Dask tasks (:func:`eigenquad.campaign.fly_batch`), keyed by the spec's
digest and the batch id.  The client alone writes: each result that comes back
(``as_completed``) becomes ``DIR/flights/part-BBBBB.parquet``, written to a temporary file,
fsynced and renamed into place (``os.replace``), once per batch id.  So a batch Dask runs again
after losing a worker is still written once, and a campaign stopped at any point (Ctrl-C, a kill)
resumes by skipping the batches whose part exists.  ``DIR/campaign.json`` holds the spec's
digest: a campaign started again in DIR with another spec refuses, unless ``--fresh``.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from eigenquad.campaign import CampaignSpec, fly_batch
from eigenquad_core.config import UsageError

STATE_FILE = "campaign.json"
FLIGHTS = "flights"


@dataclass
class RunResult:
    """What one invocation did."""

    batches_total: int
    batches_done_before: int  # parts already there at the start (resumed)
    batches_written: int  # parts written by this invocation
    flights_flown: int  # flights (rows) flown by this invocation
    steps_flown: int  # physics steps of those flights
    wall_s: float  # s, from the first task submitted to the last part written
    interrupted: bool = False
    lost: dict[int, str] = field(default_factory=dict)  # batch id -> why it was not flown


def part_path(out: Path, b: int) -> Path:
    """Where batch ``b``'s rows are written.

    Parameters
    ----------
    out : Path
        The campaign's directory.
    b : int
        Batch id.
    """
    return out / FLIGHTS / f"part-{b:05d}.parquet"


def prepare(out: Path, spec: CampaignSpec, fresh: bool) -> set[int]:
    """Make DIR ready: check (or, fresh, reset) its spec digest; the batch ids already written.

    Parameters
    ----------
    out : Path
        The campaign's directory (made if missing).
    spec : CampaignSpec
        The campaign.
    fresh : bool
        Remove what DIR holds of an earlier campaign and start over.

    Raises
    ------
    UsageError
        DIR holds results of another spec and ``fresh`` is false.
    """
    state = out / STATE_FILE
    if fresh and out.exists():
        shutil.rmtree(out / FLIGHTS, ignore_errors=True)
        for f in out.glob("worst_*"):
            f.unlink()
        state.unlink(missing_ok=True)
    if state.exists():
        try:
            digest = json.loads(state.read_text())["digest"]
        except (ValueError, KeyError):
            raise UsageError(f"{state}: not a campaign state file; --fresh to start over") \
                from None
        if digest != spec.digest:
            raise UsageError(f"{out} holds results of another campaign spec (or other --flights, "
                             "--airframe, --seed, --controller); --fresh to start over")
    (out / FLIGHTS).mkdir(parents=True, exist_ok=True)
    _atomic_write(state, json.dumps({"digest": spec.digest, "name": spec.name,
                                     "source": spec.source, "flights": spec.flights,
                                     "batches": spec.batches}, indent=1).encode())
    for tmp in (out / FLIGHTS).glob("*.tmp"):
        tmp.unlink()  # a write that an interruption cut short
    return {b for b in range(spec.batches) if part_path(out, b).exists()}


def _atomic_write(path: Path, data: bytes) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    _fsync_dir(path.parent)


def _fsync_dir(folder: Path) -> None:
    fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_part(out: Path, b: int, rows: list[dict]) -> None:
    """Write batch ``b``'s rows as one Parquet part, atomically (tmp, fsync, rename).

    Parameters
    ----------
    out : Path
        The campaign's directory.
    b : int
        Batch id.
    rows : list of dict
        One per flight and controller, all with the same keys.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    path = part_path(out, b)
    tmp = path.with_name(path.name + ".tmp")
    table = pa.Table.from_pylist(rows)
    with open(tmp, "wb") as f:
        pq.write_table(table, f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    _fsync_dir(path.parent)


def read_flights(out: Path):
    """Every row written so far, as a pyarrow Table (sorted by index, then controller).

    Parameters
    ----------
    out : Path
        The campaign's directory.
    """
    import pyarrow.parquet as pq

    parts = sorted((out / FLIGHTS).glob("part-*.parquet"))
    if not parts:
        return None
    import pyarrow as pa

    table = pa.concat_tables([pq.read_table(p) for p in parts])
    return table.sort_by([("index", "ascending"), ("controller", "ascending")])


def run(spec: CampaignSpec, out: Path, client, *, fresh: bool = False, progress: bool = False,
        on_part=None) -> RunResult:
    """Fly every batch not yet written, writing each part as its result comes back.

    Parameters
    ----------
    spec : CampaignSpec
        The campaign.
    out : Path
        Its directory.
    client : distributed.Client
        Connected to the cluster that flies.
    fresh : bool
        Start over (see :func:`prepare`).
    progress : bool
        Show a tqdm progress bar (on a terminal).
    on_part : callable, optional
        Called with the batch id after each part is written (tests use it to kill a worker).
    """
    from distributed import as_completed

    done = prepare(out, spec, fresh)
    todo = [b for b in range(spec.batches) if b not in done]
    result = RunResult(spec.batches, len(done), 0, 0, 0, 0.0)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=spec.flights, initial=sum(len(spec.batch_indices(b)) for b in done),
                   unit="flight", desc=spec.name, file=sys.stderr)
    start = time.perf_counter()
    futures = {client.submit(fly_batch, spec, b, key=f"campaign-{spec.digest[:16]}-{b}",
                             pure=False, retries=3): b for b in todo}
    written: set[int] = set()
    try:
        for future in as_completed(futures):
            b = futures[future]
            try:
                rows = future.result()
            except Exception as exc:  # noqa: BLE001 - a batch that killed its workers (Dask's
                # KilledWorker) or raised after its retries: the others fly on, nothing is lost
                result.lost[b] = f"{type(exc).__name__}: {exc}".splitlines()[0][:200]
                continue
            if b in written or part_path(out, b).exists():
                continue  # a batch run twice is written once
            write_part(out, b, rows)
            written.add(b)
            result.batches_written += 1
            result.flights_flown += len(rows)
            result.steps_flown += sum(r["steps"] for r in rows)
            if bar:
                bar.update(len(spec.batch_indices(b)))
            if on_part:
                on_part(b)
    except KeyboardInterrupt:
        result.interrupted = True
        client.cancel(list(futures))
    except OSError as exc:  # the scheduler went away (distributed's CommClosedError is an OSError)
        result.interrupted = True
        result.lost[-1] = f"lost the scheduler: {type(exc).__name__}: {exc}"
    finally:
        result.wall_s = time.perf_counter() - start
        if bar:
            bar.close()
    return result


def local_cluster(workers: int):
    """A LocalCluster of ``workers`` processes with one thread each, and its client.

    Parameters
    ----------
    workers : int
        Worker processes.
    """
    import logging

    from distributed import Client, LocalCluster

    dashboard = ":0" if _has_bokeh() else None
    # A Ctrl-C on a terminal reaches the whole process group: the workers start with SIGINT
    # ignored (inherited, and Python then keeps it so), the client alone stops and closes them.
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                               dashboard_address=dashboard, silence_logs=logging.ERROR)
    finally:
        signal.signal(signal.SIGINT, previous)
    return cluster, Client(cluster)


def _has_bokeh() -> bool:
    try:
        import bokeh  # noqa: F401
    except ImportError:
        return False
    return True


def dashboard_line(client) -> str | None:
    """The line that says where the Dask dashboard is, when bokeh is installed.

    Parameters
    ----------
    client : distributed.Client
        The campaign's client.
    """
    if not _has_bokeh():
        return None
    link = client.dashboard_link
    return f"dashboard: {link}" if link else None


def command(args) -> int:
    """``eigenquad campaign``: load, run (resuming), report; the exit status.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed command line (see :mod:`eigenquad.cli`).
    """
    from eigenquad.campaign import load_campaign

    controllers = None
    if args.controller:
        controllers = tuple(c for c in args.controller.split(",") if c)
        bad = [c for c in controllers if c not in ("eigenaxis", "euler")]
        if bad or not controllers or len(set(controllers)) != len(controllers):
            raise UsageError(f"--controller {args.controller!r}: give eigenaxis, euler or "
                             "eigenaxis,euler")
    if args.flights is not None and args.flights < 1:
        raise UsageError(f"--flights must be at least 1, not {args.flights}")
    if args.workers is not None and args.workers < 1:
        raise UsageError(f"--workers must be at least 1, not {args.workers}")
    spec = load_campaign(args.spec, flights=args.flights, airframe=args.airframe,
                         seed=args.seed, controllers=controllers)
    out = Path(args.out or f"campaign-{spec.name}")
    prepare(out, spec, args.fresh)  # refuse a changed spec before any cluster starts
    cluster, client = _connect(args)
    try:
        line = dashboard_line(client)
        if line:
            print(line, file=sys.stderr)
        result = run(spec, out, client, progress=sys.stderr.isatty() and not args.json)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    written = result.batches_done_before + result.batches_written
    if result.interrupted and -1 not in result.lost:
        print(f"eigenquad campaign: interrupted: {written} of {result.batches_total} batches "
              f"written in {out}; run again to resume",
              file=sys.stderr)
        return 130
    if result.lost:
        lost = sorted(b for b in result.lost if b >= 0)
        why = result.lost.get(-1) or f"batch {lost[0]}: {result.lost[lost[0]]}"
        print(f"eigenquad campaign: {len(lost) or 'some'} batches not flown ({why}); {written} of "
              f"{result.batches_total} batches written in {out}; run again to fly the rest",
              file=sys.stderr)
        return 1
    return _report(spec, out, result, args.json)


def _connect(args):
    if args.scheduler:
        from distributed import Client

        try:
            return None, Client(args.scheduler, timeout=30)
        except (OSError, TimeoutError, ValueError) as exc:
            raise UsageError(f"--scheduler {args.scheduler}: cannot connect ({exc})") from None
    return local_cluster(args.workers or 2)


def _report(spec, out: Path, result: RunResult, as_json: bool) -> int:
    from eigenquad import campaign_report as report

    table = read_flights(out)
    rows = table.to_pylist() if table is not None else []
    summary = report.summarize(spec, rows)
    summary["wall_s"] = result.wall_s
    summary["vehicle_steps_per_second"] = (result.steps_flown / result.wall_s
                                           if result.wall_s > 0 else 0.0)
    summary["flights_flown_now"] = result.flights_flown
    summary["resumed_batches"] = result.batches_done_before
    report.write_worst(spec, out, summary["worst"])
    summary["plots"] = [str(p) for p in report.plot(spec, out, rows)] if rows else []
    summary["dataset"] = str(out / FLIGHTS)
    if as_json:
        print(json.dumps(_finite(summary), allow_nan=False))
    else:
        print(report.format_report(summary))
    return 0


def _finite(value):
    """JSON has no nan or inf: they become null."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    return value
