"""Γ* enumeration seconds per update: this tree against another source tree, side by side.

    python benchmarks/compare_groundtruth_time.py OTHER_SRC [--new-src SRC] [--seed 0] [--repeat 3]

OTHER_SRC is a ``src`` folder of another version (e.g. ``git archive HEAD src | tar -x -C /tmp/old``
then ``/tmp/old/src``). Each repetition runs both versions in fresh processes, alternating (one
thread; the world model and numba kernels warmed up on another update first); per task the best
of the repetitions is kept per update, and the ratio new / other of the per-task medians printed.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

_CHILD = r"""
import json, sys, time
from trace_forecast.evaluate.groundtruth import default_world, ground_truth
from trace_forecast.scenario.registry import make_scenario
from trace_forecast.sim.episode import make_episode
seed = int(sys.argv[1]); out = {}
for task in ("T1", "T2", "T3", "T4", "T5"):
    sc = make_scenario(task)
    default_world(sc)
    ground_truth(sc, make_episode(sc, seed + 1000).estimate(0), use_cache=False)  # warm-up
    ep = make_episode(sc, seed)
    rows = []
    for u in range(ep.n_updates):
        g = ground_truth(sc, ep.estimate(u), use_cache=False)
        rows.append([g.build_seconds, len(g)])
    out[task] = rows
print(json.dumps(out))
"""


def _run(src: str, seed: int) -> dict:
    env = dict(os.environ, PYTHONPATH=src, OMP_NUM_THREADS="1", NUMBA_NUM_THREADS="1")
    res = subprocess.run(
        [sys.executable, "-c", _CHILD, str(seed)],
        env=env,
        capture_output=True,
        text=True,
        check=True,
        cwd="/",
    )
    return json.loads(res.stdout.strip().splitlines()[-1])


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("other_src")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--new-src", default=None, help="the new version's src (default: this tree's)")
    a = p.parse_args()
    here = a.new_src or str(Path(__file__).resolve().parents[1] / "src")
    runs: dict[str, list[dict]] = {"new": [], "other": []}
    for _ in range(a.repeat):
        runs["other"].append(_run(a.other_src, a.seed))
        runs["new"].append(_run(here, a.seed))
    print(f"seed {a.seed}, best of {a.repeat} per update, one thread")
    print(
        f"{'task':<6}{'new s median':>13}{'new s max':>10}{'other s median':>15}{'other s max':>12}"
        f"{'new/other':>10}   |Γ*| new (M1..M5) / other"
    )
    for task in runs["new"][0]:
        best = {
            k: np.min([[r[0] for r in run[task]] for run in v], axis=0) for k, v in runs.items()
        }
        size = {k: [r[1] for r in v[0][task]] for k, v in runs.items()}
        mn, mo = float(np.median(best["new"])), float(np.median(best["other"]))
        print(
            f"{task:<6}{mn:>13.3f}{best['new'].max():>10.3f}{mo:>15.3f}{best['other'].max():>12.3f}"
            f"{mn / mo:>10.2f}   {size['new']} / {size['other']}"
        )


if __name__ == "__main__":
    main()
