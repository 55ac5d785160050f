"""A campaign's report: pass rate with its Wilson interval, the worst flights, replay files, plots.

The pass rate ``p = k/n`` of ``n`` flights is given with the Wilson score interval (95 %,
``z = 1.959964``), which stays inside 0..1 and is honest at k = 0 or k = n:

    centre = (p + z²/(2n)) / (1 + z²/n)
    half   = z / (1 + z²/n) · sqrt(p(1-p)/n + z²/(4n²))

The worst flights are the failures ranked by the margin of their first failing criterion
(:func:`eigenquad.campaign.judge`: ground, then attitude, then position; the most negative first).
For each, ``DIR/worst_K_scenario.toml`` and ``DIR/worst_K_airframe.toml`` hold the realized flight;
``eigenquad sim --scenario DIR/worst_K_scenario.toml --airframe DIR/worst_K_airframe.toml
--seed N --control-rate 250 --controller C`` replays it exactly.  Plots (matplotlib, Agg):
``DIR/histograms.png`` (every sampled parameter, all flights and the failures) and
``DIR/failures.png`` (each parameter against the flight's margin, failures in red).
"""

from __future__ import annotations

import math
from pathlib import Path

from eigenquad.campaign import CampaignSpec, param_columns, sample_flight
from eigenquad.describe import airframe_table, scenario_table, write_toml

Z95 = 1.959963984540054  # the standard normal's 97.5 % quantile


def wilson_interval(passed: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of a proportion (see the module docstring).

    Parameters
    ----------
    passed : int
        Successes k.
    n : int
        Trials (> 0).
    z : float
        Standard normal quantile (1.96 for 95 %).

    Returns
    -------
    low, high : float
        The interval's bounds, within 0..1.
    """
    if n <= 0:
        raise ValueError("no trials")
    p = passed / n
    d = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / d
    half = z / d * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return max(0.0, centre - half), min(1.0, centre + half)


def summarize(spec: CampaignSpec, rows: list[dict], worst: int = 5) -> dict:
    """Pass rates (per controller), pair comparison and the worst failures.

    Parameters
    ----------
    spec : CampaignSpec
        The campaign.
    rows : list of dict
        Every flight row (one per flight and controller).
    worst : int
        How many worst failures to list.
    """
    out: dict = {"campaign": spec.name, "flights": len(rows),  # one per flight and controller
                 "sampled_flights": len({r["index"] for r in rows})}
    passed = sum(r["passed"] for r in rows)
    out.update(passed=passed, failed=len(rows) - passed,
               pass_rate=passed / len(rows) if rows else math.nan)
    out["pass_rate_95"] = list(wilson_interval(passed, len(rows))) if rows else None
    per = {}
    for c in spec.controllers:
        mine = [r for r in rows if r["controller"] == c]
        k = sum(r["passed"] for r in mine)
        per[c] = {"flights": len(mine), "passed": k,
                  "pass_rate": k / len(mine) if mine else math.nan,
                  "pass_rate_95": list(wilson_interval(k, len(mine))) if mine else None,
                  "failed_by": {name: sum(1 for r in mine if r["failed"] == name)
                                for name in ("ground", "attitude", "position")}}
    out["controllers"] = per
    if len(spec.controllers) == 2:
        out["pairs"] = _pairs(spec, rows)
    failures = sorted((r for r in rows if not r["passed"]),
                      key=lambda r: (["ground", "attitude", "position"].index(r["failed"]),
                                     r["margin"], r["index"]))
    out["worst"] = [{"rank": k + 1, "index": r["index"], "seed": r["seed"],
                     "controller": r["controller"], "failed": r["failed"],
                     "margin": r["margin"]} for k, r in enumerate(failures[:worst])]
    out["worst_seeds"] = [w["seed"] for w in out["worst"]]
    return out


def _pairs(spec: CampaignSpec, rows: list[dict]) -> dict:
    """Both controllers on the same flights: who passes where the other fails, and the time to
    recover upright on the flights both recover."""
    a, b = spec.controllers
    by = {(r["index"], r["controller"]): r for r in rows}
    indices = sorted({r["index"] for r in rows})
    counts = {"both": 0, f"only_{a}": 0, f"only_{b}": 0, "neither": 0}
    faster = 0
    recovered = 0
    diffs = []
    for i in indices:
        ra, rb = by.get((i, a)), by.get((i, b))
        if ra is None or rb is None:
            continue
        key = ("both" if ra["passed"] and rb["passed"] else f"only_{a}" if ra["passed"]
               else f"only_{b}" if rb["passed"] else "neither")
        counts[key] += 1
        ta, tb = ra["attitude_time"], rb["attitude_time"]
        in_air = ra["failed"] != "ground" and rb["failed"] != "ground"  # resting is level too
        if in_air and math.isfinite(ta) and math.isfinite(tb):
            recovered += 1
            faster += ta < tb
            diffs.append(tb - ta)
    diffs.sort()
    return {**counts, "pairs": sum(counts.values()), "both_recovered": recovered,
            f"{a}_faster": faster,
            f"median_{b}_minus_{a}_attitude_time_s": diffs[len(diffs) // 2] if diffs else None}


def write_worst(spec: CampaignSpec, out: Path, worst: list[dict]) -> list[dict]:
    """Write each worst flight's realized scenario and airframe; their replay commands.

    Parameters
    ----------
    spec : CampaignSpec
        The campaign (its flights are re-sampled from the base seed and index).
    out : Path
        The campaign's directory.
    worst : list of dict
        From :func:`summarize`.
    """
    for old in out.glob("worst_*"):
        old.unlink()
    rate = spec.settings.rate
    control_rate = rate / spec.settings.control_every
    for w in worst:
        sample = sample_flight(spec, w["index"])
        k = w["rank"]
        sc, af = out / f"worst_{k}_scenario.toml", out / f"worst_{k}_airframe.toml"
        command = (f"eigenquad sim --scenario {sc} --airframe {af} --seed {sample.seed} "
                   f"--controller {w['controller']} --rate {rate:g} "
                   f"--control-rate {control_rate:g}"
                   + ("" if spec.settings.noise else " --no-noise"))
        note = (f"Campaign {spec.name}, flight {w['index']} (seed {sample.seed}), worst {k}: "
                f"failed {w['failed']}, margin {w['margin']:.3g}.\nReplay: {command}")
        write_toml(sc, scenario_table(sample.scenario), note)
        write_toml(af, airframe_table(sample.airframe), note)
        w["replay"] = command
    return worst


def plot(spec: CampaignSpec, out: Path, rows: list[dict]) -> list[Path]:
    """Histograms of the sampled parameters and a scatter of the failures (PNG files).

    Parameters
    ----------
    spec : CampaignSpec
        The campaign.
    out : Path
        The campaign's directory.
    rows : list of dict
        Every flight row.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    cols = [c for c in param_columns(spec) if c not in ("qw0", "qx0", "qy0", "qz0")
            and len({r[c] for r in rows}) > 1]  # fixed ones say nothing
    n = len(cols)
    ncol = min(4, n)
    nrow = -(-n // ncol)
    failed = np.array([not r["passed"] for r in rows])
    margin = np.array([r["margin"] for r in rows], dtype=float)
    paths = []
    fig, axes = plt.subplots(nrow, ncol, figsize=(3.2 * ncol, 2.6 * nrow), squeeze=False)
    for ax, c in zip(axes.flat, cols):
        v = np.array([r[c] for r in rows], dtype=float)
        bins = np.histogram_bin_edges(v, bins=20)
        ax.hist(v, bins=bins, color="0.7", label="all")
        ax.hist(v[failed], bins=bins, color="tab:red", label="failed")
        ax.set_title(c, fontsize=9)
    for ax in list(axes.flat)[n:]:
        ax.axis("off")
    axes.flat[0].legend(fontsize=8)
    fig.suptitle(f"{spec.name}: {len(rows)} flights, {int(failed.sum())} failed")
    fig.tight_layout()
    paths.append(out / "histograms.png")
    fig.savefig(paths[-1], dpi=80)
    plt.close(fig)
    fig, axes = plt.subplots(nrow, ncol, figsize=(3.2 * ncol, 2.6 * nrow), squeeze=False)
    shown = np.clip(margin, -2.0, 2.0)
    for ax, c in zip(axes.flat, cols):
        v = np.array([r[c] for r in rows], dtype=float)
        ax.scatter(v[~failed], shown[~failed], s=6, color="0.6", label="passed")
        ax.scatter(v[failed], shown[failed], s=10, color="tab:red", label="failed")
        ax.axhline(0.0, color="k", lw=0.5)
        ax.set_title(c, fontsize=9)
        ax.set_ylabel("margin", fontsize=8)
    for ax in list(axes.flat)[n:]:
        ax.axis("off")
    axes.flat[0].legend(fontsize=8)
    fig.suptitle(f"{spec.name}: margin of each flight (failures red, below 0)")
    fig.tight_layout()
    paths.append(out / "failures.png")
    fig.savefig(paths[-1], dpi=80)
    plt.close(fig)
    return paths


def format_report(summary: dict) -> str:
    """The report as text lines.

    Parameters
    ----------
    summary : dict
        From :func:`summarize`, with ``wall_s`` and ``vehicle_steps_per_second``.
    """
    lo, hi = summary["pass_rate_95"] or (math.nan, math.nan)
    lines = [f"campaign {summary['campaign']}: {summary['flights']} flights, "
             f"{summary['passed']} passed, {summary['failed']} failed: pass rate "
             f"{summary['pass_rate']:.1%} (Wilson 95 %: {lo:.1%}..{hi:.1%})"]
    for c, s in summary["controllers"].items():
        l2, h2 = s["pass_rate_95"] or (math.nan, math.nan)
        by = ", ".join(f"{k} {v}" for k, v in s["failed_by"].items())
        lines.append(f"  {c}: {s['passed']}/{s['flights']} = {s['pass_rate']:.1%} "
                     f"({l2:.1%}..{h2:.1%}); failed by {by}")
    if "pairs" in summary:
        p = summary["pairs"]
        lines.append("  pairs (same flight, same seed): " + ", ".join(
            f"{k} {v}" for k, v in p.items()))
    if summary.get("wall_s") is not None:
        lines.append(f"  wall {summary['wall_s']:.1f} s, "
                     f"{summary['vehicle_steps_per_second']:.0f} vehicle-steps/s "
                     f"(this invocation's flights)")
    for w in summary["worst"]:
        lines.append(f"  worst {w['rank']}: flight {w['index']} seed {w['seed']} "
                     f"{w['controller']}: {w['failed']} margin {w['margin']:.3g}")
        if "replay" in w:
            lines.append(f"    {w['replay']}")
    return "\n".join(lines)
