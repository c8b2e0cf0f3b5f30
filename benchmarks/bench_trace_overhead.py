"""TRACE's own work per update (everything but the generator's latency), default budget.

Runs one episode of TRACE per task with the offline proposer and the shipped critic and prints, per
task, the mean and max over updates M1..M5 of ``own_seconds = wall − generator latency`` (tree
bookkeeping, world-model checks, critic inference, memory, pruning and selection). The target is
< 100 ms. Γ* is not needed for this (scoring is not timed), so it is not computed.

    python benchmarks/bench_trace_overhead.py [--tasks T1,T2] [--seed 0] [--no-critic] [--repeat 2]

``--parts``: also the time per update inside the selection (``supported_cover``, ``thin``,
``select_n``) and inside the random perturbations (``randcf.perturb``: the exploration and the
companion slot), both part of ``rest`` (the critic column holds the companion's share as well).

``--ab-critic``: the critic's share with HEAD's network step (``latent_offsets``, the network on
every parent) against the current one (``CriticNet.infer``), in one process, update by update in
turn with two TRACE instances on the same inputs (their outputs are the same bit for bit, so
they do the same work): on a shared machine whose load changes by 2x between runs this is the
ratio to trust, not one separate run against another.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")


class _Timed:
    """Wraps the critic or the world model and adds up the wall time spent inside it."""

    def __init__(self, inner) -> None:
        self.inner, self.s = inner, 0.0

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def call(self, method: str, *a, **kw):
        t = time.perf_counter()
        try:
            return getattr(self.inner, method)(*a, **kw)
        finally:
            self.s += time.perf_counter() - t


class _TimedCritic(_Timed):
    def counterfactuals(self, *a, **kw):
        return self.call("counterfactuals", *a, **kw)


class _TimedWorld(_Timed):
    def check(self, *a, **kw):
        return self.call("check", *a, **kw)

    def feasible_mask(self, *a, **kw):  # the fast path the explorations use
        return self.call("feasible_mask", *a, **kw)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--tasks", default="T1,T2,T3,T4,T5")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-critic", action="store_true")
    ap.add_argument(
        "--critic", default=None, help="critic checkpoint dir (default: the shipped one)"
    )
    ap.add_argument("--repeat", type=int, default=2, help="episodes per task (first warms caches)")
    ap.add_argument("--ab-critic", action="store_true", help="old vs new critic path, interleaved")
    ap.add_argument("--parts", action="store_true", help="also selection and perturbation time")
    a = ap.parse_args()
    if a.ab_critic:
        ab_critic(a)
        return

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
    critic = _TimedCritic(critic) if critic is not None else None
    name = "trace-nocritic" if a.no_critic else "trace"
    parts = _time_parts() if a.parts else None
    print(f"method {name}, proposer offline, seed {a.seed}; own = wall - generator latency [ms]")
    print("critic / world: time inside the critic / the world model; rest: tree, memory, selection")
    print(
        f"{'task':6s} {'mean':>8s} {'max':>8s} {'critic':>8s} {'world':>8s} {'rest':>8s} "
        f"{'gen latency':>12s} {'generated':>10s}"
        + (f" {'select':>8s} {'perturb':>8s}" if parts else "")
    )
    worst = 0.0
    for task in a.tasks.split(","):
        sc = tk.make_scenario(task)
        ep = tk.make_episode(sc, a.seed)
        world = _TimedWorld(tk.world_model(sc))
        own, lat, gen, crit_s, world_s, part_s = [], [], [], [], [], []
        for rep in range(a.repeat):
            strat = make_strategy(
                name, world=world, critic=critic, proposer=tk.make_proposer("offline", None, a.seed)
            )
            for ctx in episode_contexts(sc, ep, stable_seed(task, name, a.seed)):
                c0 = critic.s if critic is not None else 0.0
                w0 = world.s
                p0 = dict(parts) if parts else {}
                r = strat.update(ctx)
                if rep == a.repeat - 1 or a.repeat == 1:  # the first episode warms JIT caches
                    own.append(r.own_s)
                    lat.append(r.generator_latency_s)
                    gen.append(r.generated)
                    crit_s.append((critic.s if critic is not None else 0.0) - c0)
                    world_s.append(world.s - w0)
                    if parts:
                        part_s.append({k: parts[k] - p0[k] for k in parts})
        worst = max(worst, max(own))
        mc, mw, mo = (1e3 * statistics.mean(v) for v in (crit_s, world_s, own))
        print(
            f"{task:6s} {mo:8.1f} {1e3 * max(own):8.1f} {mc:8.1f} {mw:8.1f} {mo - mc - mw:8.1f} "
            f"{1e3 * statistics.mean(lat):12.1f} {statistics.mean(gen):10.0f}"
            + (
                "".join(f" {1e3 * statistics.mean(p[k] for p in part_s):8.1f}" for k in parts)
                if parts
                else ""
            )
        )
    print(f"worst update: {1e3 * worst:.1f} ms (target < 100 ms) at {time.strftime('%H:%M:%S')}")


def _time_parts() -> dict[str, float]:
    """Wraps TRACE's selection calls and ``randcf.perturb`` where they are looked up; returns the
    running totals [s] (``select``, ``perturb``), updated in place."""
    import trace_forecast.critic.randcf as randcf
    import trace_forecast.reasoning.base as base
    import trace_forecast.reasoning.trace as trace

    tot = {"select": 0.0, "perturb": 0.0}

    def timed(f, key):
        def g(*args, **kw):
            t = time.perf_counter()
            try:
                return f(*args, **kw)
            finally:
                tot[key] += time.perf_counter() - t

        return g

    trace.supported_cover = timed(trace.supported_cover, "select")
    trace.thin = timed(trace.thin, "select")
    base.select_n = timed(base.select_n, "select")
    randcf.perturb = timed(randcf.perturb, "perturb")  # both callers look it up at call time
    return tot


def ab_critic(a) -> None:
    """Per update, TRACE with HEAD's critic network step and with the current one, in turn."""
    import numpy as np
    import torch

    from trace_forecast.bench.episode import episode_contexts, stable_seed
    from trace_forecast.bench.toolkit import default_toolkit
    from trace_forecast.critic import load_critic
    from trace_forecast.critic.inference import CounterfactualCritic
    from trace_forecast.reasoning import make_strategy

    class HeadPath(CounterfactualCritic):
        def _infer_offsets(self, sc, parents, t0_s, draws, temperature):
            return self.latent_offsets(sc, parents, t0_s, draws=draws, temperature=temperature)

    torch.set_num_threads(1)
    tk = default_toolkit()
    new = tk.load_critic() if a.critic is None else load_critic(a.critic)
    old = HeadPath(new.cfg, new.net, new.text_table, backtrack=new.backtrack)
    print("critic per update [ms], HEAD's network step (old) and the current one (new), in turn")
    print(f"{'task':6s} {'old':>8s} {'new':>8s} {'ratio':>6s} {'own old':>8s} {'own new':>8s}")
    tot = {"old": 0.0, "new": 0.0}
    for task in a.tasks.split(","):
        sc = tk.make_scenario(task)
        ep = tk.make_episode(sc, a.seed)
        crit = {k: _TimedCritic(c) for k, c in (("old", old), ("new", new))}
        own = {"old": [], "new": []}
        cs = {"old": [], "new": []}
        for rep in range(a.repeat):
            strat = {
                k: make_strategy(
                    "trace",
                    world=tk.world_model(sc),
                    critic=crit[k],
                    proposer=tk.make_proposer("offline", None, a.seed),
                )
                for k in ("old", "new")
            }
            for ctx in episode_contexts(sc, ep, stable_seed(task, "trace", a.seed)):
                res = {}
                for k in ("old", "new") if len(own["old"]) % 2 == 0 else ("new", "old"):
                    c0 = crit[k].s
                    res[k] = strat[k].update(ctx)
                    if rep == a.repeat - 1 or a.repeat == 1:
                        own[k].append(res[k].own_s)
                        cs[k].append(crit[k].s - c0)
                fo, fn = (np.asarray(res[k].hypotheses) for k in ("old", "new"))
                if not np.array_equal(fo, fn):
                    raise SystemExit(f"{task}: the two critic paths gave different forecasts")
        mo, mn = (1e3 * statistics.mean(cs[k]) for k in ("old", "new"))
        oo, on = (1e3 * statistics.mean(own[k]) for k in ("old", "new"))
        tot["old"] += mo
        tot["new"] += mn
        print(f"{task:6s} {mo:8.1f} {mn:8.1f} {mo / mn:6.2f} {oo:8.1f} {on:8.1f}")
    print(
        f"all    {tot['old']:8.1f} {tot['new']:8.1f} {tot['old'] / tot['new']:6.2f}  (sums of means)"
    )


if __name__ == "__main__":
    main()
