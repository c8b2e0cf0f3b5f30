"""TRACE's own work per update (everything but the generator's latency), default budget.

Runs one episode of TRACE per task with the offline proposer and the shipped critic and prints, per
task, the mean and max over updates M1..M5 of ``own_seconds = wall − generator latency`` (tree
bookkeeping, world-model checks, critic inference, memory, pruning and selection). The target is
< 100 ms. Γ* is not needed for this (scoring is not timed), so it is not computed.

    python benchmarks/bench_trace_overhead.py [--tasks T1,T2] [--seed 0] [--no-critic] [--repeat 2]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")


class _Timed:
    """Wraps the critic or the world model and adds up the wall time spent inside it."""

    def __init__(self, inner, method: str) -> None:
        self.inner, self.method, self.s = inner, method, 0.0

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def call(self, *a, **kw):
        t = time.perf_counter()
        try:
            return getattr(self.inner, self.method)(*a, **kw)
        finally:
            self.s += time.perf_counter() - t


class _TimedCritic(_Timed):
    def counterfactuals(self, *a, **kw):
        return self.call(*a, **kw)


class _TimedWorld(_Timed):
    def check(self, *a, **kw):
        return self.call(*a, **kw)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--tasks", default="T1,T2,T3,T4,T5")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-critic", action="store_true")
    ap.add_argument(
        "--critic", default=None, help="critic checkpoint dir (default: the shipped one)"
    )
    ap.add_argument("--repeat", type=int, default=2, help="episodes per task (first warms caches)")
    a = ap.parse_args()

    from trace_forecast.bench.episode import episode_contexts, stable_seed
    from trace_forecast.bench.toolkit import default_toolkit
    from trace_forecast.reasoning import make_strategy

    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:
        pass
    tk = default_toolkit()
    if a.no_critic:
        critic = None
    elif a.critic:
        from trace_forecast.critic import load_critic

        critic = load_critic(a.critic)
    else:
        critic = tk.load_critic()
    critic = _TimedCritic(critic, "counterfactuals") if critic is not None else None
    name = "trace-nocritic" if a.no_critic else "trace"
    print(f"method {name}, proposer offline, seed {a.seed}; own = wall - generator latency [ms]")
    print("critic / world: time inside the critic / the world model; rest: tree, memory, selection")
    print(
        f"{'task':6s} {'mean':>8s} {'max':>8s} {'critic':>8s} {'world':>8s} {'rest':>8s} "
        f"{'gen latency':>12s} {'generated':>10s}"
    )
    worst = 0.0
    for task in a.tasks.split(","):
        sc = tk.make_scenario(task)
        ep = tk.make_episode(sc, a.seed)
        world = _TimedWorld(tk.world_model(sc), "check")
        own, lat, gen, crit_s, world_s = [], [], [], [], []
        for rep in range(a.repeat):
            strat = make_strategy(
                name, world=world, critic=critic, proposer=tk.make_proposer("offline", None, a.seed)
            )
            for ctx in episode_contexts(sc, ep, stable_seed(task, name, a.seed)):
                c0 = critic.s if critic is not None else 0.0
                w0 = world.s
                r = strat.update(ctx)
                if rep == a.repeat - 1 or a.repeat == 1:  # the first episode warms JIT caches
                    own.append(r.own_s)
                    lat.append(r.generator_latency_s)
                    gen.append(r.generated)
                    crit_s.append((critic.s if critic is not None else 0.0) - c0)
                    world_s.append(world.s - w0)
        worst = max(worst, max(own))
        mc, mw, mo = (1e3 * statistics.mean(v) for v in (crit_s, world_s, own))
        print(
            f"{task:6s} {mo:8.1f} {1e3 * max(own):8.1f} {mc:8.1f} {mw:8.1f} {mo - mc - mw:8.1f} "
            f"{1e3 * statistics.mean(lat):12.1f} {statistics.mean(gen):10.0f}"
        )
    print(f"worst update: {1e3 * worst:.1f} ms (target < 100 ms) at {time.strftime('%H:%M:%S')}")


if __name__ == "__main__":
    main()
