"""The offline proposer adapts to its feedback: judged by the real world model, its accept rate
rises over feedback rounds on every built-in task (benchmarks/bench_offline_adaptation.py is the
larger version of this loop)."""

from __future__ import annotations

import numpy as np
import pytest

from trace_forecast.cli.propose_cmds import build_request
from trace_forecast.core import FeedbackExample, FeedbackMemory
from trace_forecast.propose.backends.offline import OfflineProposer
from trace_forecast.scenario.registry import make_scenario
from trace_forecast.sim.episode import make_episode
from trace_forecast.world import model as world


def _curve(task: str, seeds=(0, 1, 2, 3), updates=(0, 2), rounds: int = 5, k: int = 8):
    sc = make_scenario(task)
    wm = world.WorldModel(sc)
    out = []
    for seed in seeds:
        ep = make_episode(sc, seed)
        for upd in updates:
            mem, prop, row = FeedbackMemory(), OfflineProposer(seed=seed), []
            for r in range(rounds):
                req = build_request(
                    sc, ep, upd, k=k, strategy="trace", memory=mem, round_index=r, seed=seed
                )
                p = prop.propose(req)
                v = wm.check(p.trajectories, t0_s=req.t0_s)
                if r == 0 and np.all(v.first_violation_step == 0):
                    break  # the estimate itself is infeasible: no continuation can be accepted
                row.append(v.feasible.mean())
                for t, ok, why in zip(p.trajectories, v.feasible, v.reasons, strict=True):
                    mem.add(FeedbackExample("feasible" if ok else "rejected", t, tuple(why)))
            if len(row) == rounds:
                out.append(row)
    return np.array(out)


@pytest.mark.parametrize("task", ["T1", "T2", "T3", "T4", "T5"])
def test_accept_rate_rises_over_feedback_rounds(task):
    rates = _curve(task)
    assert len(rates) >= 6
    mean = rates.mean(axis=0)
    assert mean[0] < 0.9  # it starts imperfect: some proposals break limits, map or rules
    assert mean[3:].mean() >= mean[0] + 0.05, mean
    assert mean[-1] > mean[0], mean
