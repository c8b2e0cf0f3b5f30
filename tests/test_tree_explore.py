"""TRACE's segment-wise random tree exploration: what the tree draws, what it keeps, what it returns."""

from __future__ import annotations

import numpy as np
import pytest

from trace_forecast.kinematics import invert
from trace_forecast.reasoning._tree_explore import segment_bounds, tree_explore
from trace_forecast.reasoning.selection import farthest_point
from trace_forecast.scenario.scenario import Limits

DT = 0.5
CAR = Limits(
    max_speed_mps=20.0,
    min_speed_mps=0.0,
    max_accel_mps2=2.0,
    max_decel_mps2=4.0,
    min_turn_radius_m=5.0,
    max_yaw_rate_radps=0.6,
)
START = np.array([[0.0, 0.0, 0.0, 10.0]])


class Recorder:
    """A check that keeps what it was asked and accepts where ``accept(partial)`` says so."""

    def __init__(self, accept=None):
        self.accept = accept or (lambda p: np.ones(len(p), bool))
        self.calls: list[tuple[np.ndarray, np.ndarray]] = []

    def __call__(self, partial):
        f = np.asarray(self.accept(partial), bool)
        self.calls.append((partial.copy(), f))
        return f


def _tree(check, samples=300, levels=3, frontier=8, starts=START, n=30, seed=0, lim=CAR):
    return tree_explore(
        check, starts, n, DT, lim, np.random.default_rng(seed), samples, levels, frontier
    )


def test_segment_bounds():
    assert segment_bounds(30, 3).tolist() == [0, 10, 20, 30]
    assert segment_bounds(31, 3).tolist() == [0, 10, 21, 31]
    assert segment_bounds(5, 5).tolist() == [0, 1, 2, 3, 4, 5]
    assert segment_bounds(30, 1).tolist() == [0, 30] and segment_bounds(30, 1).dtype.kind == "i"
    for bad in (0, 31):
        with pytest.raises(ValueError, match="levels"):
            segment_bounds(30, bad)


def test_each_level_judges_its_partials_once_and_the_leaves_are_the_last_survivors():
    rec = Recorder()
    leaves = _tree(rec, samples=300)
    assert [c[0].shape for c in rec.calls] == [(100, 11, 4), (100, 21, 4), (100, 31, 4)]
    np.testing.assert_array_equal(leaves, rec.calls[-1][0])
    assert np.allclose(leaves[:, 0], START[0])


def test_controls_are_constant_per_segment_within_the_limits():
    leaves = _tree(Recorder(), samples=600, frontier=200)
    u = invert(leaves, DT)  # (B, 30, 2): acceleration, curvature per step
    for a, b in [(0, 10), (10, 20), (20, 30)]:
        seg = u[:, a:b]
        # Curvature is undefined at a standstill, and the rollout clips it to the yaw-rate limit
        # where a sample speeds up: constant where neither happens
        vmax = leaves[:, a : b + 1, 3].max(1)
        free = (leaves[:, a : b + 1, 3].min(1) > 0.5) & (
            np.abs(seg[:, 0, 1]) * vmax < 0.99 * CAR.max_yaw_rate_radps
        )
        assert free.sum() > 50
        np.testing.assert_allclose(seg[free, :, 1], seg[free, :1, 1].repeat(b - a, 1), atol=1e-6)
        assert (seg[..., 0] >= -CAR.max_decel_mps2 - 1e-9).all()
        assert (seg[..., 0] <= CAR.max_accel_mps2 + 1e-9).all()
    assert u[:, :, 0].min() < -3.0 and u[:, :, 0].max() > 1.5  # the whole range is drawn


SLOW = Limits(
    max_speed_mps=1.0,
    min_speed_mps=0.0,
    max_accel_mps2=0.1,
    max_decel_mps2=0.1,
    min_turn_radius_m=1.0,
    max_yaw_rate_radps=0.1,
)


@pytest.mark.parametrize(
    ("lim", "speed"),
    [(CAR, 10.0), (SLOW, 0.5)],  # the yaw rate binds: 0.06 < 0.2 1/m; 0.2 < 1 1/m
)
def test_curvature_is_uniform_over_the_legal_range_at_the_segment_speed(lim, speed):
    """κ ~ U(± κmax(v)), κmax = min(1 / r_min, ω_max / v). Drawn over ± 1 / r_min instead, most of
    the first segments would be clipped to the yaw-rate limit."""
    rec = Recorder()
    _tree(rec, samples=3000, levels=3, starts=np.array([[0.0, 0.0, 0.0, speed]]), lim=lim)
    first = rec.calls[0][0]
    kappa = invert(first, DT)[:, 0, 1]
    kmax = lim.max_yaw_rate_radps / speed
    assert np.abs(kappa).max() <= kmax + 1e-9
    assert np.abs(kappa).max() > 0.97 * kmax
    assert (np.abs(kappa) > 0.95 * kmax).mean() < 0.15
    assert abs(np.mean(kappa > 0) - 0.5) < 0.05


def test_a_rejected_partial_is_never_extended():
    south = Recorder(lambda p: (p[..., 1] <= 0.0).all(1))
    leaves = _tree(south, samples=900)
    assert len(leaves) > 0 and (leaves[..., 1] <= 0.0).all()
    for (prev, f), (nxt, _) in zip(south.calls, south.calls[1:], strict=False):
        kept = {r.tobytes() for r in prev[f]}
        assert all(r.tobytes() in kept for r in np.ascontiguousarray(nxt[:, : prev.shape[1]]))


def test_the_frontier_is_the_most_distinct_survivors():
    rec = Recorder()
    _tree(rec, samples=600, frontier=5)
    for (prev, f), (nxt, _) in zip(rec.calls, rec.calls[1:], strict=False):
        surv = prev[f]
        chosen = surv[farthest_point(surv, 5)]
        parents = np.unique(nxt[:, : prev.shape[1]], axis=0)
        assert len(parents) == 5  # 200 draws from 5 parents: every one is drawn
        for p in parents:
            assert any(np.array_equal(p, c) for c in chosen)


def test_frontier_of_one_is_a_single_line_of_progression():
    leaves = _tree(Recorder(), samples=300, frontier=1)
    np.testing.assert_array_equal(
        leaves[:, :21], np.broadcast_to(leaves[:1, :21], leaves[:, :21].shape)
    )


def test_starts_are_all_used_and_nothing_feasible_gives_empty():
    starts = np.array([[0.0, 0.0, 0.0, 10.0], [0.0, 0.0, 1.0, 5.0], [3.0, 1.0, -1.0, 8.0]])
    leaves = _tree(Recorder(), samples=600, frontier=100, starts=starts)
    seen = {tuple(s) for s in np.round(leaves[:, 0], 9)}
    assert seen == {tuple(s) for s in starts}
    none = _tree(Recorder(lambda p: np.zeros(len(p), bool)), samples=90)
    assert none.shape == (0, 31, 4)


def test_defaults_three_levels_a_frontier_of_64_and_one_sample_per_level_at_least():
    rec = Recorder()
    tree_explore(rec, START, 30, DT, CAR, np.random.default_rng(0), 3000)
    assert [c[0].shape[1] for c in rec.calls] == [11, 21, 31]
    assert len(np.unique(rec.calls[2][0][:, :21], axis=0)) == 64  # 1,000 draws from 64 parents
    tiny = Recorder()
    tree_explore(tiny, START, 30, DT, CAR, np.random.default_rng(0), 2, levels=3)
    assert [len(c[0]) for c in tiny.calls] == [1, 1, 1]


def test_integer_starts_are_states_like_any_other():
    a = _tree(Recorder(), starts=np.array([[0, 0, 0, 10]]))
    np.testing.assert_array_equal(a, _tree(Recorder()))


def test_deterministic_given_the_rng():
    a, b = _tree(Recorder(), seed=3), _tree(Recorder(), seed=3)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, _tree(Recorder(), seed=4))
