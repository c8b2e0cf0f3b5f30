"""Critic latency on one CPU thread: a batch of parents → K counterfactuals each (not a timed test).

    python benchmarks/bench_critic.py [--batch 256] [--repeats 20] [--checkpoint DIR]
    python benchmarks/bench_critic.py --figures docs/img   # also draw parents and counterfactuals

Target (issue 4): 256 parents in < 50 ms on one core. Reports the median over repeats after a
warm-up call (the first call per scenario builds and caches the raster).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np


def bench(batch: int, repeats: int, checkpoint: str | None, task: str) -> dict:
    import torch

    torch.set_num_threads(1)
    from trace_forecast import make_scenario
    from trace_forecast.critic import load_critic
    from trace_forecast.critic.data import variant_data

    sc = make_scenario(task)
    critic = load_critic(checkpoint)
    vd = variant_data(sc, task, np.random.default_rng(0), n_eps=1, per_start=8)
    parents = vd.parents[np.arange(batch) % len(vd.parents)]
    t0 = float(vd.t0_s[0])
    t = time.perf_counter()
    critic.counterfactuals(sc, parents, t0)
    first = time.perf_counter() - t
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        cf = critic.counterfactuals(sc, parents, t0)
        times.append(time.perf_counter() - t)
    return {
        "task": sc.id,
        "batch": batch,
        "k": int(cf.shape[1]),
        "threads": torch.get_num_threads(),
        "first_call_ms": round(1e3 * first, 1),
        "median_ms": round(1e3 * float(np.median(times)), 1),
        "p90_ms": round(1e3 * float(np.percentile(times, 90)), 1),
    }


def figures(out_dir: Path, tasks: tuple[str, ...] = ("T2", "T5"), n_parents: int = 4) -> list[str]:
    """Parents (green) and the critic's counterfactuals (accepted: edge cases, rejected: red)."""
    from trace_forecast import make_scenario
    from trace_forecast.critic import load_critic
    from trace_forecast.critic.data import offline_parents
    from trace_forecast.propose.backends.offline import OfflineProposer
    from trace_forecast.sim.episode import make_episode
    from trace_forecast.viz.render import render_scene
    from trace_forecast.world.model import WorldModel

    critic = load_critic()
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for task in tasks:
        sc = make_scenario(task)
        wm = WorldModel(sc)
        ep = make_episode(sc, 500)
        i = 1
        t0 = float(ep.update_times_s[i])
        obs = tuple(ep.observations_until(i))
        par = offline_parents(OfflineProposer(seed=500), sc, ep, i, 16, 0)
        pf = wm.check(par, t0_s=t0, observations=obs).feasible
        par = par[pf][:n_parents]
        cf = critic.counterfactuals(sc, par, t0, obs).reshape(-1, par.shape[1], 4)
        ok = wm.check(cf, t0_s=t0, observations=obs).feasible
        hyps = np.concatenate([par, cf])
        labels = ["feasible"] * len(par) + ["edge_case" if a else "rejected" for a in ok]
        path = out_dir / f"critic_{task}.png"
        render_scene(
            sc,
            episode=ep,
            update_index=i,
            hypotheses=hyps,
            verdicts=labels,
            out=path,
            title=f"{sc.id}: critic on {len(par)} parents, {int(ok.sum())}/{len(cf)} accepted",
        )
        written.append(str(path))
    return written


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--checkpoint", default=None)
    ap.add_argument("--task", default="T4")
    ap.add_argument("--figures", type=Path, default=None, help="also write critic_*.png here")
    a = ap.parse_args()
    print(json.dumps(bench(a.batch, a.repeats, a.checkpoint, a.task)))
    if a.figures is not None:
        print(json.dumps({"figures": figures(a.figures)}))


if __name__ == "__main__":
    main()
