"""Does the offline proposer learn from its feedback? Accept rate per feedback round, per task.

Protocol (docs/offline.md): for each task, episode seed and measurement update, five rounds:
propose k trajectories from the episode's estimate (strategy ``trace``, one call), judge them with
the world model, put the feasible ones and the rejected ones (with their reason codes) into the
feedback memory (``core.FeedbackMemory``, bounded as in the TRACE loop), repeat. The proposer sees
only the memory; the world model is used here, by the benchmark, never by the proposer.

A start state the world model already rejects (the estimate's footprint off the road: noise can
put it there, and then every continuation fails at step 0) makes a round meaningless; such
(seed, update) pairs are counted and reported, and the table is printed both with and without them.

Usage::

    python benchmarks/bench_offline_adaptation.py                 # T1..T5, 8 seeds x 3 updates
    python benchmarks/bench_offline_adaptation.py --tasks T3 T5 --seeds 4 --updates 0 --k 8
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from trace_forecast.cli.propose_cmds import build_request
from trace_forecast.core import FeedbackExample, FeedbackMemory
from trace_forecast.propose.backends.offline import OfflineProposer
from trace_forecast.scenario.registry import make_scenario
from trace_forecast.sim.episode import make_episode
from trace_forecast.world.model import WorldModel


def adaptation_curve(
    task: str, seeds: list[int], updates: list[int], *, rounds: int = 5, k: int = 8
) -> dict:
    """Accept rates ``(n_runs, rounds)`` for one task and a mask of runs with a dead start."""
    sc = make_scenario(task)
    wm = WorldModel(sc)
    eps = sc.spec.evaluation.epsilon_m
    rates, dead, novel = [], [], []
    for seed in seeds:
        ep = make_episode(sc, seed)
        for upd in updates:
            if upd >= len(ep.update_times_s):
                continue
            memory = FeedbackMemory()
            proposer = OfflineProposer(seed=seed)
            row, dead_start, nov = [], False, []
            kept = np.zeros((0, sc.n_steps + 1, 2))  # accepted so far in this run
            for r in range(rounds):
                req = build_request(
                    sc, ep, upd, k=k, strategy="trace", memory=memory, round_index=r, seed=seed
                )
                prop = proposer.propose(req)
                v = wm.check(prop.trajectories, t0_s=req.t0_s)
                row.append(float(np.mean(v.feasible)))
                # Novel accepted: farther than epsilon (max over time) from every earlier one.
                n_new = 0
                for traj in prop.trajectories[v.feasible]:
                    d = np.max(np.linalg.norm(kept - traj[None, :, :2], axis=2), axis=1)
                    if len(kept) == 0 or d.min() > eps:
                        kept = np.concatenate([kept, traj[None, :, :2]])
                        n_new += 1
                nov.append(n_new)
                if r == 0:
                    dead_start = bool(np.all(v.first_violation_step == 0))
                for traj, ok, reasons in zip(prop.trajectories, v.feasible, v.reasons, strict=True):
                    kind = "feasible" if ok else "rejected"
                    memory.add(FeedbackExample(kind, traj, tuple(reasons)))
            rates.append(row)
            novel.append(nov)
            dead.append(dead_start)
    return {"rates": np.array(rates), "dead": np.array(dead, dtype=bool), "novel": np.array(novel)}


def _table(results: dict[str, dict], rounds: int, *, exclude_dead: bool, key: str = "rates") -> str:
    head = "| task | runs | " + " | ".join(f"round {r + 1}" for r in range(rounds)) + " |"
    lines = [head, "|" + "---|" * (rounds + 2)]
    for task, res in results.items():
        rates = res[key][~res["dead"]] if exclude_dead else res[key]
        cells = " | ".join(f"{m:.2f}" for m in rates.mean(axis=0)) if len(rates) else "-"
        lines.append(f"| {task} | {len(rates)} | {cells} |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--tasks", nargs="+", default=["T1", "T2", "T3", "T4", "T5"])
    ap.add_argument("--seeds", type=int, default=8, help="episode seeds 0..N-1")
    ap.add_argument("--updates", type=int, nargs="+", default=[0, 2, 4], help="0 = M1")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--k", type=int, default=8)
    a = ap.parse_args()
    t0 = time.perf_counter()
    results = {
        t: adaptation_curve(t, list(range(a.seeds)), a.updates, rounds=a.rounds, k=a.k)
        for t in a.tasks
    }
    print(
        f"offline proposer (a stand-in, not a VLM): accept rate per feedback round, k={a.k}, "
        f"seeds 0..{a.seeds - 1}, updates {[u + 1 for u in a.updates]} (M-numbers)\n"
    )
    print("All runs:\n")
    print(_table(results, a.rounds, exclude_dead=False))
    print(
        "\nWithout dead starts (the estimate itself infeasible, every proposal fails at step 0):\n"
    )
    print(_table(results, a.rounds, exclude_dead=True))
    print(
        "\nNovel accepted proposals per round (more than epsilon_m from every accepted one of "
        "earlier rounds and this one; out of k), without dead starts:\n"
    )
    print(_table(results, a.rounds, exclude_dead=True, key="novel"))
    print("\ndead starts: " + ", ".join(f"{t} {int(r['dead'].sum())}" for t, r in results.items()))
    print(f"\n{time.perf_counter() - t0:.1f} s")


if __name__ == "__main__":
    main()
