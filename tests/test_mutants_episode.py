"""bench.episode by value: seeds, the curve sizes, the shared Γ*, and the rows of a short run.

The stages are the fakes of test_reasoning_fakes (a real world-model contract, a lattice Γ*),
the metrics are the real ones; the numbers each row must hold are recomputed here from them.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from test_reasoning_fakes import fake_toolkit
from trace_forecast.bench.episode import (
    COLUMNS,
    CURVE_NS,
    ground_truths,
    run_method_episode,
    stable_seed,
)
from trace_forecast.bench.episode import curve_sizes as sizes
from trace_forecast.evaluate import metrics


def test_stable_seed_is_fixed_across_processes_and_versions():
    # The bench's reproducibility (results.csv to the digit) rests on these exact values.
    assert stable_seed("T1", 0) == 1708248600
    assert stable_seed("T1-head-on-v1", "trace", 3) == 225347164
    assert stable_seed() == 0
    assert stable_seed("a", 1) != stable_seed("a", 2) != stable_seed("a|1")
    assert all(0 <= stable_seed("x", i) < 2**31 for i in range(50))


def test_curve_sizes_are_capped_at_the_budget():
    assert CURVE_NS == (1, 2, 4, 8, 16, 32, 64, 128)
    assert sizes(64) == [1, 2, 4, 8, 16, 32, 64, 64]
    assert sizes(5) == [1, 2, 4, 5, 5, 5, 5, 5]
    assert sizes(500) == list(CURVE_NS)


@pytest.fixture(scope="module")
def tk():
    return fake_toolkit()


@pytest.fixture(scope="module")
def episode_of(tk):
    sc = tk.make_scenario("T1")
    return sc, tk.make_episode(sc, 0)


def test_ground_truths_share_the_oracle_of_each_update(tk, episode_of):
    sc, ep = episode_of
    n = int(sc.spec.evaluation.n_hypotheses)
    gts = ground_truths(sc, ep, tk, n_updates=2)
    assert len(gts) == 2
    assert len(ground_truths(sc, ep, tk)) == len(ep.update_times_s)  # default: every update
    for j, gt in enumerate(gts):
        want = tk.ground_truth(sc, ep.estimate(j)).trajectories
        np.testing.assert_array_equal(gt.trajectories, want)
        assert gt.epsilon_m == float(sc.spec.evaluation.epsilon_m)
        assert gt.seconds >= 0.0 and not math.isnan(gt.seconds)
        assert gt.oracle_coverage == metrics.oracle_coverage(want, n, gt.epsilon_m)
        assert len(gt.oracle_curve) == len(CURVE_NS)
        for k, v in zip(sizes(n), gt.oracle_curve, strict=True):
            assert v == metrics.oracle_coverage(want, k, gt.epsilon_m)


def test_an_empty_ground_truth_has_an_oracle_of_zero(tk, episode_of):
    sc, ep = episode_of

    def empty(sc, est, cache_dir=None):
        return type(
            "GT", (), {"trajectories": np.empty((0, sc.n_steps + 1, 4)), "epsilon_m": 2.0}
        )()

    gts = ground_truths(sc, ep, dataclasses.replace(tk, ground_truth=empty), n_updates=1)
    assert gts[0].oracle_coverage == 0.0 and gts[0].oracle_curve == (0.0,) * len(CURVE_NS)
    assert math.isnan(gts[0].seconds)  # the GT object has no timing


@pytest.mark.parametrize("method", ["cv", "tot"])
def test_rows_of_a_short_run(tk, episode_of, method):
    sc, ep = episode_of
    run = run_method_episode("T1", method, 0, toolkit=tk, n_updates=2, keep=True)
    assert [r["update"] for r in run.rows] == [1, 2]
    n = int(sc.spec.evaluation.n_hypotheses)
    for row, rec in zip(run.rows, run.records, strict=True):
        assert list(row) == list(COLUMNS)
        assert (row["task"], row["method"], row["run"]) == ("T1", method, 0)
        assert row["proposer"] == ("offline" if method == "tot" else "none")
        assert row["target_id"] is None
        r = rec.result
        assert row["n_out"] == len(r.hypotheses) and row["n_feasible_out"] == int(r.feasible.sum())
        assert (row["calls"], row["generated"], row["rejected"]) == (
            r.calls,
            r.generated,
            r.rejected,
        )
        g = ground_truths(sc, ep, tk, n_updates=2)[row["update"] - 1]
        cov = metrics.coverage(g.trajectories, r.hypotheses, g.epsilon_m, r.feasible)
        assert row["coverage"] == pytest.approx(cov)
        assert row["oracle_coverage"] == g.oracle_coverage
        assert row["gt_size"] == len(g.trajectories) and row["epsilon_m"] == g.epsilon_m
        if g.oracle_coverage > 0:
            assert row["coverage_over_oracle"] == pytest.approx(cov / g.oracle_coverage)
        truth = ep.true_future(row["update"] - 1)
        good = r.hypotheses[r.feasible]
        assert row["hit"] == int(bool(len(good)) and metrics.hit(truth, good, g.epsilon_m))
        if len(good):
            assert (row["min_ade_m"], row["min_fde_m"]) == pytest.approx(
                metrics.min_ade_fde(truth, good)
            )
        assert row["t0_s"] == rec.context.t0_s
        assert row[f"coverage_at_{n}"] == pytest.approx(cov)  # the curve ends at coverage
        assert row["coverage_at_1"] <= row["coverage_at_2"] <= row["coverage"] + 1e-12
        for k, v in zip(CURVE_NS, g.oracle_curve, strict=True):
            assert row[f"oracle_at_{k}"] == v


def test_contexts_see_only_the_observations_so_far(tk, episode_of):
    run = run_method_episode("T1", "cv", 0, toolkit=tk, n_updates=2, keep=True)
    for rec in run.records:
        ctx = rec.context
        assert ctx.observations and all(o.t_s <= ctx.t0_s + 1e-9 for o in ctx.observations)
        later = [o for o in episode_of[1].observations if o.t_s > ctx.t0_s + 1e-9]
        assert len(ctx.observations) + len(later) == len(episode_of[1].observations)
    seeds = {rec.context.seed for rec in run.records}
    assert seeds == {stable_seed("T1", "cv", 0)}
