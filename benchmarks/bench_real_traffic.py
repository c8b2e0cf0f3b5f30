"""Forecasting recorded vehicles (CommonRoad / NGSIM files): hit rate, minADE, minFDE per method.

    python benchmarks/bench_real_traffic.py [--runs 2] [--methods cot,giot,...] [--truth-runs 0]
        [--files A.xml,B.xml] [--out docs/results/real_traffic_methods.json]
        [--src /path/to/other/tree/src] [--max-seconds 600] [--cache-dir DIR]

For every file, run *i* (``0 .. runs-1``) forecasts the file's *i*-th eligible vehicle (the bench's
rule, :func:`trace_forecast.sim.recorded.target_for_run`) with episode seed *i*; every method
answers the same five updates and is scored by the bench's own code
(:func:`trace_forecast.bench.episode.run_method_episode` against the shared Γ*), the truth being
the recording. The generator methods use the **offline proposer** (not a VLM).

It also measures the lattice's completeness on recorded traffic: for every (vehicle, update) pair
whether the target's recorded future lies within ε of some Γ* member ("truth in Γ*"). With
``--truth-runs N`` (default: every eligible vehicle) this runs over the first N eligible vehicles
of each file, Γ* only. One thread; prints a table per file and the pooled one, and the wall time.

``--src DIR`` imports ``trace_forecast`` from another source tree (e.g. another worktree's
``src``), so two versions are measured by the same script; the path used is printed.
``--max-seconds S`` bounds the run: once S seconds have passed, no further vehicle is started
(the one in progress finishes) and the tables say how many vehicles were measured.
``--cache-dir DIR`` caches every Γ* there (default: none, every Γ* is enumerated afresh, as the
bench does without a cache folder): a second run with the same folder skips the enumeration.
Timing depends on the machine's load: the load average is printed at the start and the end.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import time
from pathlib import Path

os.environ.setdefault("NUMBA_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np

from _src_option import use_src

_SRC = use_src()

# The package is imported after --src has put another tree first on the path.
import trace_forecast  # noqa: E402
from trace_forecast.bench.episode import ground_truths, run_method_episode  # noqa: E402
from trace_forecast.evaluate.metrics import hit  # noqa: E402
from trace_forecast.scenario.registry import make_scenario  # noqa: E402
from trace_forecast.sim.episode import make_episode  # noqa: E402
from trace_forecast.sim.recorded import eligible_ids, scenario_for_run  # noqa: E402

DATA = Path(__file__).resolve().parents[1] / "tests" / "data" / "commonroad"
FILES = ("USA_US101-4_1_T-1.xml", "USA_Peach-4_8_T-1.xml", "USA_Lanker-1_1_T-1.xml")
METHODS = ("cot", "giot", "tot", "trace", "trace-nocritic", "cv", "ctrv", "uniform")


def _mean(v: list[float]) -> float:
    v = [x for x in v if x is not None and not (isinstance(x, float) and math.isnan(x))]
    return float(np.mean(v)) if v else math.nan


def _over(deadline: float | None) -> bool:
    return deadline is not None and time.perf_counter() > deadline


def truth_in_gt(
    path: str, n_vehicles: int | None, deadline: float | None = None, cache_dir: str | None = None
) -> list[dict]:
    """For the first ``n_vehicles`` eligible vehicles (all if None): per update, is the recorded
    future within ε of Γ*, and the worst-waypoint distance to the closest member [m]. No vehicle
    is started after ``deadline`` (a ``time.perf_counter()`` value)."""
    base = make_scenario(path)
    ids = eligible_ids(base)
    out = []
    for r, tid in enumerate(ids[:n_vehicles] if n_vehicles is not None else ids):
        if _over(deadline):
            break
        sc = scenario_for_run(base, r)
        ep = make_episode(sc, r)
        for u, gt in enumerate(ground_truths(sc, ep, cache_dir=cache_dir)):
            true = ep.true_future(u)
            g = gt.trajectories
            d = (
                float(np.min(np.max(np.hypot(*(g[..., :2] - true[None, :, :2]).T), axis=0)))
                if len(g)
                else math.inf
            )
            inside = bool(hit(true, g, gt.epsilon_m)) if len(g) else False
            out.append(
                {"target_id": tid, "update": u + 1, "in": inside, "dist_m": d, "size": len(g)}
            )
    return out


def forecast(
    path: str,
    runs: int,
    methods: tuple[str, ...],
    deadline: float | None = None,
    cache_dir: str | None = None,
) -> list[dict]:
    """Every method on runs ``0..runs-1`` of one file; the bench's rows (no run is started after
    ``deadline``)."""
    base = make_scenario(path)
    rows = []
    for r in range(min(runs, len(eligible_ids(base)))):
        if _over(deadline):
            break
        sc = scenario_for_run(base, r)
        gts = ground_truths(sc, make_episode(sc, r), cache_dir=cache_dir)
        for m in methods:
            t = time.perf_counter()
            got = run_method_episode(path, m, r, gts=gts, target_id=sc.target_id).rows
            for row in got:
                row["method_seconds"] = time.perf_counter() - t
            rows += got
    return rows


def table(rows: list[dict], methods: tuple[str, ...]) -> str:
    lines = [
        "| method | hit rate | minADE [m] | minFDE [m] | coverage | invalid | updates |",
        "|---|---|---|---|---|---|---|",
    ]
    for m in methods:
        mr = [r for r in rows if r["method"] == m]
        if not mr:
            continue
        lines.append(
            f"| {m} | {_mean([r['hit'] for r in mr]):.2f} | "
            f"{_mean([r['min_ade_m'] for r in mr]):.2f} | {_mean([r['min_fde_m'] for r in mr]):.2f}"
            f" | {_mean([r['coverage'] for r in mr]):.1%} | "
            f"{_mean([r['invalid_fraction'] for r in mr]):.0%} | {len(mr)} |"
        )
    return "\n".join(lines)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--runs", type=int, default=2, help="vehicles per file for the methods")
    p.add_argument("--methods", default=",".join(METHODS))
    p.add_argument(
        "--truth-runs",
        type=int,
        default=None,
        help="vehicles per file for truth-in-Γ* (default all eligible; 0 skips)",
    )
    p.add_argument("--files", default=",".join(str(DATA / f) for f in FILES))
    p.add_argument("--out", type=Path, default=None, help="write the rows as JSON here")
    p.add_argument("--src", default=None, help="import trace_forecast from this source tree")
    p.add_argument(
        "--cache-dir", default=None, help="cache every Γ* in this folder (default: none)"
    )
    p.add_argument(
        "--max-seconds", type=float, default=None, help="start no vehicle after this many seconds"
    )
    a = p.parse_args()
    load = os.getloadavg() if hasattr(os, "getloadavg") else (math.nan,) * 3
    print(
        f"trace_forecast from {Path(trace_forecast.__file__).parent}; Γ* cache "
        f"{a.cache_dir or 'none'}; load average "
        f"{load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f} on {os.cpu_count()} CPUs"
    )
    logging.disable(logging.WARNING)  # the importer names its default target once per load
    methods = tuple(m for m in a.methods.split(",") if m)
    t_start = time.perf_counter()
    deadline = None if a.max_seconds is None else t_start + a.max_seconds
    files = [f for f in a.files.split(",") if f]
    all_rows, all_truth = [], []
    for f in files:
        name = Path(f).name
        t = time.perf_counter()
        rows = forecast(f, a.runs, methods, deadline, a.cache_dir) if a.runs > 0 else []
        t_methods = time.perf_counter() - t
        t = time.perf_counter()
        truth = truth_in_gt(f, a.truth_runs, deadline, a.cache_dir) if a.truth_runs != 0 else []
        t_truth = time.perf_counter() - t
        for r in rows:
            r["file"] = name
        for r in truth:
            r["file"] = name
        all_rows += rows
        all_truth += truth
        ids = sorted({r["target_id"] for r in rows})
        print(f"\n## {name}: targets {ids} ({t_methods:.0f} s)\n")
        print(table(rows, methods))
        if truth:
            share = np.mean([r["in"] for r in truth])
            worst = max(r["dist_m"] for r in truth)
            print(
                f"\ntruth in Γ*: {share:.1%} of {len(truth)} (vehicle, update) pairs over "
                f"{len({r['target_id'] for r in truth})} vehicles; worst closest member "
                f"{worst:.2f} m; |Γ*| median {np.median([r['size'] for r in truth]):.0f} "
                f"({t_truth:.0f} s)"
            )
    print(f"\n## all files ({len(files)})\n")
    print(table(all_rows, methods))
    if all_truth:
        share = np.mean([r["in"] for r in all_truth])
        print(f"\ntruth in Γ*: {share:.1%} of {len(all_truth)} (vehicle, update) pairs")
    for lead in ("trace", "trace-nocritic"):
        tr = [r for r in all_rows if r["method"] == lead]
        cv = [r for r in all_rows if r["method"] == "cv"]
        if tr and cv:
            h_t, h_c = _mean([r["hit"] for r in tr]), _mean([r["hit"] for r in cv])
            a_t, a_c = _mean([r["min_ade_m"] for r in tr]), _mean([r["min_ade_m"] for r in cv])
            print(
                f"{lead} vs cv: hit {h_t:.2f} vs {h_c:.2f} ({'≥' if h_t >= h_c else '<'}), "
                f"minADE {a_t:.2f} vs {a_c:.2f} m ({'≤' if a_t <= a_c else '>'})"
            )
    load = os.getloadavg() if hasattr(os, "getloadavg") else (math.nan,) * 3
    cut = " (stopped by --max-seconds)" if _over(deadline) else ""
    print(
        f"\nwall time {time.perf_counter() - t_start:.0f} s{cut} (one thread; offline proposer); "
        f"load average now {load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f}"
    )
    if a.out:
        a.out.parent.mkdir(parents=True, exist_ok=True)
        a.out.write_text(json.dumps({"rows": all_rows, "truth": all_truth}, default=float))


if __name__ == "__main__":
    main()
