"""Scoring one update (bench.episode.score): only feasible hypotheses count, for every metric.

Γ*, the true future and the hypotheses are straight lines on a 1 s grid, so every number is known
in closed form: a hypothesis ``d`` metres to the side of the truth is ``d`` m from it at every
waypoint (ADE = FDE = d).
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from trace_forecast.bench.episode import SharedGT, score
from trace_forecast.core import Observation, StateEstimate
from trace_forecast.evaluate import metrics
from trace_forecast.reasoning import UpdateContext, UpdateResult
from trace_forecast.world.synthetic import base_spec, make

T = 8  # waypoints
EPS_M = 2.0


def line(offset_m: float) -> np.ndarray:
    """``(T, 4)``: eastwards at 1 m/s, ``offset_m`` north of y = 100."""
    x = 100.0 + np.arange(T, dtype=float)
    return np.stack([x, np.full(T, 100.0 + offset_m), np.zeros(T), np.ones(T)], axis=1)


@pytest.fixture(scope="module")
def setting():
    sc = make(base_spec("road"))
    truth = line(0.0)
    est = StateEstimate(0.0, truth[0].copy(), 0.5, 0.05, 0.2)
    ctx = UpdateContext(
        scenario=sc,
        estimate=est,
        observer_state=np.asarray(sc.observer.states(0.0), float),
        observations=(Observation(0.0, (100.0, 100.0), 0.5),),
        update_index=1,
        seed=0,
    )
    # The episode only has to know the truth (the same for any update index it is asked about).
    episode = SimpleNamespace(true_future=lambda *_a, **_k: truth.copy())
    g = np.stack([line(0.0), line(10.0)])  # Γ*: the truth and a line 10 m north
    gt = SharedGT(
        gt=None,
        trajectories=g,
        epsilon_m=EPS_M,
        seconds=0.0,
        oracle_coverage=1.0,
        oracle_curve=(1.0,) * 8,
    )
    tk = SimpleNamespace(metrics=metrics)
    return tk, sc, episode, ctx, gt


def scored(setting, hyps, feasible):
    tk, sc, episode, ctx, gt = setting
    res = UpdateResult(np.stack(hyps), np.asarray(feasible, bool))
    return score(tk, sc, episode, ctx, res, gt, 8)


def test_an_infeasible_hypothesis_on_the_truth_is_no_hit(setting):
    # The only hypothesis on the truth is infeasible; the feasible one is 10 m off.
    row = scored(setting, [line(0.0), line(10.0)], [False, True])
    assert row["hit"] == 0
    assert row["min_ade_m"] == pytest.approx(10.0) and row["min_fde_m"] == pytest.approx(10.0)
    assert row["coverage"] == pytest.approx(0.5)  # covers Γ*'s north line only
    assert row["n_out"] == 2 and row["n_feasible_out"] == 1


def test_a_feasible_hypothesis_on_the_truth_is_a_hit(setting):
    row = scored(setting, [line(1.5), line(10.0)], [True, True])
    assert row["hit"] == 1
    assert row["min_ade_m"] == pytest.approx(1.5) and row["min_fde_m"] == pytest.approx(1.5)
    assert row["coverage"] == pytest.approx(1.0)
    assert row["coverage_over_oracle"] == pytest.approx(1.0)


def test_nothing_feasible_scores_nothing(setting):
    row = scored(setting, [line(0.0)], [False])
    assert row["hit"] == 0 and row["coverage"] == 0.0
    assert math.isnan(row["min_ade_m"]) and math.isnan(row["min_fde_m"])
    assert row["coverage_at_1"] == 0.0


def test_just_outside_the_tube_is_no_hit(setting):
    row = scored(setting, [line(EPS_M + 0.01)], [True])
    assert row["hit"] == 0 and row["min_ade_m"] == pytest.approx(EPS_M + 0.01)
