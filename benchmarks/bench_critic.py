"""Critic latency on one CPU thread: a batch of parents → K counterfactuals each (not a timed test).

    python benchmarks/bench_critic.py [--batch 256] [--repeats 20] [--checkpoint DIR] [--tasks T1,T4]
    python benchmarks/bench_critic.py --figures docs/img   # also draw parents and counterfactuals

Target (issue 4): 256 parents in < 50 ms on one core. Reports the median over repeats after a
warm-up call (the first call per scenario builds and caches the raster).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np


def bench(
    batch: int, repeats: int, checkpoint: str | None, tasks: list[str], backtrack: int = 2
) -> list[dict]:
    """Median and p90 latency per task; the tasks' calls are interleaved, so a burst of load on
    the shared machine hits every task alike."""
    import torch

    torch.set_num_threads(1)
    from trace_forecast import make_scenario
    from trace_forecast.critic import load_critic
    from trace_forecast.critic.data import variant_data

    critic = load_critic(checkpoint, backtrack=backtrack)
    cases = []
    for task in tasks:
        sc = make_scenario(task)
        vd = variant_data(sc, task, np.random.default_rng(0), n_eps=1, per_start=8)
        parents = vd.parents[np.arange(batch) % len(vd.parents)]
        t0 = float(vd.t0_s[0])
        t = time.perf_counter()
        critic.counterfactuals(sc, parents, t0)  # builds and caches the scene tensors
        cases.append((sc, parents, t0, time.perf_counter() - t, []))
    for _ in range(repeats):
        for sc, parents, t0, _first, times in cases:
            t = time.perf_counter()
            cf = critic.counterfactuals(sc, parents, t0)
            times.append(time.perf_counter() - t)
    return [
        {
            "task": sc.id,
            "backtrack": backtrack,
            "batch": batch,
            "k": int(cf.shape[1]),
            "threads": torch.get_num_threads(),
            "first_call_ms": round(1e3 * first, 1),
            "median_ms": round(1e3 * float(np.median(times)), 1),
            "p90_ms": round(1e3 * float(np.percentile(times, 90)), 1),
        }
        for sc, parents, t0, first, times in cases
    ]


def figures(
    out_dir: Path,
    tasks: tuple[str, ...] = ("T2", "T5"),
    n_parents: int = 4,
    checkpoint: str | None = None,
) -> list[str]:
    """Parents (green) and the critic's counterfactuals (accepted: edge cases, rejected: red)."""
    from trace_forecast import make_scenario
    from trace_forecast.critic import load_critic
    from trace_forecast.critic.data import offline_parents
    from trace_forecast.propose.backends.offline import OfflineProposer
    from trace_forecast.sim.episode import make_episode
    from trace_forecast.viz.render import render_scene
    from trace_forecast.world.model import WorldModel

    critic = load_critic(checkpoint)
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


def loss_figure(out: Path, checkpoint: str | None = None) -> str:
    """The training loss history recorded in the checkpoint's critic.json, every 10 steps."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from trace_forecast.critic.config import read_checkpoint_config
    from trace_forecast.critic.inference import default_checkpoint_dir

    _cfg, _w, doc = read_checkpoint_config(
        Path(checkpoint) if checkpoint else default_checkpoint_dir()
    )
    h = np.array(doc["training"]["history_every_10"])
    fig, ax = plt.subplots(figsize=(7, 3.5))
    for j, name in enumerate(("L", "L_feas", "L_div", "L_fit"), start=1):
        ax.plot(h[:, 0], h[:, j], label=name, lw=1)
    ax.set_xlabel("step")
    ax.set_ylabel("loss (batch mean)")
    ax.legend(ncol=4, fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return str(out)


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--checkpoint", default=None)
    ap.add_argument("--tasks", default="T1,T2,T3,T4,T5", help="comma-separated task ids")
    ap.add_argument(
        "--backtrack", default="2", help="comma-separated settings to compare (2: the default)"
    )
    ap.add_argument("--figures", type=Path, default=None, help="also write critic_*.png here")
    a = ap.parse_args()
    load0 = os.getloadavg()[0]
    for r in (int(x) for x in a.backtrack.split(",")):
        for row in bench(a.batch, a.repeats, a.checkpoint, a.tasks.split(","), r):
            print(json.dumps(row))
    # The machine is shared: say how busy it was, since contention doubles these numbers.
    print(json.dumps({"load_average_1min": [round(load0, 2), round(os.getloadavg()[0], 2)]}))
    if a.figures is not None:
        paths = figures(a.figures, checkpoint=a.checkpoint)
        paths.append(loss_figure(a.figures / "critic_loss.png", a.checkpoint))
        print(json.dumps({"figures": paths}))


if __name__ == "__main__":
    main()
