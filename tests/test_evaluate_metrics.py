"""Coverage, the oracle, hit and minADE/FDE against hand-made cases with known answers."""

from __future__ import annotations

import numpy as np
import pytest

from trace_forecast.core import Verdict
from trace_forecast.errors import TrajectoryError
from trace_forecast.evaluate.metrics import (
    coverage,
    covered_mask,
    first_cover_index,
    greedy_cover,
    hit,
    invalid_fraction,
    min_ade_fde,
    oracle_coverage,
    oracle_curve,
)

T = 11


def line(y: float, T: int = T, dy_at: dict[int, float] | None = None) -> np.ndarray:
    """A straight trajectory along +x at height y [m]; ``dy_at`` shifts single waypoints in y."""
    x = np.arange(T, dtype=float)
    yy = np.full(T, float(y))
    for k, d in (dy_at or {}).items():
        yy[k] += d
    return np.stack([x, yy, np.zeros(T), np.ones(T)], axis=1)


def lines(ys) -> np.ndarray:
    return np.stack([line(y) for y in ys])


def brute_covered(g: np.ndarray, h: np.ndarray, eps: float) -> np.ndarray:
    d = np.linalg.norm(g[:, None, :, :2] - h[None, :, :, :2], axis=3).max(axis=2)
    return (d <= eps).any(axis=1)


def test_epsilon_boundary_counts_as_covered_and_a_hair_more_does_not():
    gt = line(0.0)[None]
    on = line(0.0, dy_at={5: 0.5})[None]  # exactly ε away at one interior waypoint
    off = line(0.0, dy_at={5: 0.5 + 1e-9})[None]
    assert coverage(gt, on, 0.5) == 1.0
    assert coverage(gt, off, 0.5) == 0.0


def test_max_over_time_not_just_the_last_waypoint():
    # Same end point, but 3 m apart at the start: not within ε = 1 (the grid hash on the last
    # waypoint only finds candidates; the exact test must still reject this one).
    gt = line(0.0, dy_at={0: 3.0})[None]
    assert coverage(gt, line(0.0)[None], 1.0) == 0.0
    assert coverage(gt, line(0.0)[None], 3.0) == 1.0


def test_known_fraction_of_parallel_lines():
    gt = lines(range(10))  # y = 0..9
    assert coverage(gt, line(2.0)[None], 1.0) == pytest.approx(0.3)  # y = 1, 2, 3
    assert coverage(gt, lines([2.0, 7.5]), 1.0) == pytest.approx(0.5)  # + y = 7, 8
    np.testing.assert_array_equal(
        covered_mask(gt, line(2.0)[None], 1.0), [False, True, True, True] + [False] * 6
    )


def test_infeasible_hypotheses_are_ignored():
    gt = lines(range(10))
    hyps = lines([2.0, 7.0])
    assert coverage(gt, hyps, 1.0, feasible_mask=np.array([False, True])) == pytest.approx(0.3)
    assert coverage(gt, hyps, 1.0, feasible_mask=np.array([False, False])) == 0.0
    with pytest.raises(TrajectoryError):
        coverage(gt, hyps, 1.0, feasible_mask=np.array([True]))


def test_matches_brute_force_on_random_bundles():
    rng = np.random.default_rng(0)
    t = np.arange(T)[None, :]

    def bundle(n):
        ang = rng.uniform(-0.6, 0.6, (n, 1))
        bend = rng.normal(0, 0.02, (n, 1))
        x = np.cos(ang + bend * t) * t
        y = np.sin(ang + bend * t) * t
        return np.stack([x, y, np.zeros_like(x), np.zeros_like(x)], axis=-1)

    g, h = bundle(1500), bundle(150)
    for eps in (0.1, 0.4, 1.5):
        np.testing.assert_array_equal(covered_mask(g, h, eps), brute_covered(g, h, eps))
    # First-cover index is the smallest index of a hypothesis within ε.
    idx = first_cover_index(g[:300], h, 0.4)
    d = np.linalg.norm(g[:300, None, :, :2] - h[None, :, :, :2], axis=3).max(axis=2) <= 0.4
    want = np.where(d.any(axis=1), d.argmax(axis=1), -1)
    np.testing.assert_array_equal(idx, want)


def test_grid_mismatch_and_bad_epsilon_raise():
    with pytest.raises(TrajectoryError, match="same time grid"):
        coverage(lines([0.0]), np.stack([line(0.0, T=T + 1)]), 1.0)
    with pytest.raises(ValueError, match="epsilon_m"):
        coverage(lines([0.0]), lines([0.0]), 0.0)


def test_empty_sets():
    assert coverage(np.zeros((0, T, 4)), lines([0.0]), 1.0) == 0.0
    assert coverage(lines([0.0]), np.zeros((0, T, 4)), 1.0) == 0.0
    assert oracle_coverage(np.zeros((0, T, 4)), 4, 1.0) == 0.0


def test_greedy_is_optimal_on_a_chain():
    # Nine parallel lines 1 m apart, ε = 1: each covers itself and its neighbours; the optimum
    # covers all with 3 (y = 1, 4, 7), which greedy finds; with 1 pick it covers 3 of 9.
    gt = lines(range(9))
    assert oracle_coverage(gt, 1, 1.0) == pytest.approx(3 / 9)
    assert oracle_coverage(gt, 2, 1.0) == pytest.approx(6 / 9)
    assert oracle_coverage(gt, 3, 1.0) == pytest.approx(1.0)
    np.testing.assert_array_equal(np.sort(greedy_cover(gt, 3, 1.0)), [1, 4, 7])
    # Once all is covered greedy stops: asking for more returns only the 3.
    assert len(greedy_cover(gt, 10, 1.0)) == 3


def test_oracle_bounded_and_monotone_in_n_also_when_subsampled():
    rng = np.random.default_rng(1)
    g = np.cumsum(rng.normal(0, 0.3, (2000, T, 4)), axis=1)
    ns = [1, 2, 4, 8, 16, 32, 64, 128]
    for cap in (10000, 500):  # exact greedy, and greedy on samples of 500
        cur = oracle_curve(g, ns, 1.0, max_members=cap)
        assert np.all(cur <= 1.0) and np.all(cur >= 0.0)
        assert np.all(np.diff(cur) >= 0)
        # The reported value is the true coverage of the chosen members on all of Γ*.
        picks = greedy_cover(g, 16, 1.0, max_members=cap)
        assert cur[4] == pytest.approx(coverage(g, g[picks], 1.0))
    # The oracle beats (or ties) a random choice of the same size.
    rand = coverage(g, g[rng.choice(len(g), 16, replace=False)], 1.0)
    assert oracle_coverage(g, 16, 1.0) >= rand


def test_hit_and_min_ade_fde_closed_form():
    truth = line(0.0)
    hyps = np.stack([line(1.0), line(2.0), line(0.0, dy_at={T - 1: 0.5})])
    ade, fde = min_ade_fde(truth, hyps)
    assert ade == pytest.approx(0.5 / T)  # the third: 0 everywhere but 0.5 at the end
    assert fde == pytest.approx(0.5)
    assert hit(truth, hyps, 0.5) and not hit(truth, hyps[:2], 0.99)
    assert not hit(truth, hyps, 0.5, feasible_mask=np.array([True, True, False]))
    # A true future cut short by the episode end is compared on the common prefix.
    assert hit(truth[:5], hyps[:1], 1.0)
    assert np.isnan(min_ade_fde(truth, np.zeros((0, T, 4)))[0])


def test_invalid_fraction():
    v = Verdict(
        np.array([True, False, False, True]), np.array([-1, 3, 0, -1]), [[], ["a"], ["b"], []]
    )
    assert invalid_fraction(v) == 0.5
    assert invalid_fraction(Verdict(np.zeros(0, bool), np.zeros(0, int), [])) == 0.0


# --- the bucketed kernel against the brute-force definition -----------------------------------


def brute_first(g: np.ndarray, h: np.ndarray, eps: float) -> np.ndarray:
    """Smallest index of a hypothesis within ε at every waypoint (-1 where none), computed as the
    kernel's definition: ``dx*dx + dy*dy <= ε*ε`` waypoint by waypoint, all pairs."""
    dx = g[:, None, :, 0] - h[None, :, :, 0]
    dy = g[:, None, :, 1] - h[None, :, :, 1]
    ok = (dx * dx + dy * dy <= eps * eps).all(axis=2)
    return np.where(ok.any(axis=1), ok.argmax(axis=1), -1)


def _check_against_brute(g: np.ndarray, h: np.ndarray, eps: float) -> None:
    want = brute_first(g, h, eps)
    np.testing.assert_array_equal(first_cover_index(g, h, eps), want)
    np.testing.assert_array_equal(covered_mask(g, h, eps), want >= 0)


def test_integer_grids_with_many_exact_epsilon_ties_match_brute_force():
    # Integer coordinates and ε = 5: squared distances are exact integers, so many pairs sit
    # exactly on ε (3-4-5, 0-5) at some waypoint; the bucket's box filter must never drop them.
    rng = np.random.default_rng(7)
    for T_, n_q, n_h, span in ((5, 3000, 200, 12), (2, 2000, 300, 8), (1, 500, 50, 10)):
        base = rng.integers(0, span, (n_q, 1, 2))
        g = (base + rng.integers(-3, 4, (n_q, T_, 2))).astype(float)
        h = g[rng.choice(n_q, n_h)] + rng.choice(
            [-5.0, -4.0, -3.0, 0.0, 3.0, 4.0, 5.0], (n_h, T_, 2)
        )
        for eps in (5.0, 5.0 - 1e-9, 5.0 + 1e-9, 2.0):
            _check_against_brute(g, h, eps)


def test_dense_buckets_far_queries_and_random_bundles_match_brute_force():
    rng = np.random.default_rng(11)
    # 2000 queries in one cell (buckets overflow MAX_BUCKET and are cut), plus queries far off
    # the hypotheses' grid (no candidate cells at all).
    tight = rng.normal(0, 0.3, (2000, 9, 2))
    far = rng.normal(0, 0.3, (50, 9, 2)) + np.array([1e4, -1e4])
    g = np.concatenate([tight, far])
    h = rng.normal(0, 0.3, (400, 9, 2))
    for eps in (0.2, 0.5, 1.0):
        _check_against_brute(g, h, eps)
    # Random walks, wide spread: few covered, so nearly every member is rejected.
    g = np.cumsum(rng.normal(0, 1.0, (3000, 21, 2)), axis=1)
    h = np.cumsum(rng.normal(0, 1.0, (300, 21, 2)), axis=1)
    for eps in (1.0, 3.0, 6.0):
        _check_against_brute(g, h, eps)
        # Γ* against jittered copies of itself: mostly covered.
        hj = g[rng.choice(len(g), 300)] + rng.normal(0, 0.3 * eps, (300, 21, 2))
        _check_against_brute(g, hj, eps)


def test_key_overflow_still_splits_buckets_by_last_waypoint_cell():
    # Queries spread over ~1e15 m around hypotheses near the origin: the int64 bucket key
    # overflows after the x cell, so members with different last-waypoint y cells share a key;
    # the kernel must still split them (its 3 x 3 candidate cells come from the bucket's first).
    rng = np.random.default_rng(5)
    far = rng.choice([0.0, 1e15], (600, 1, 2))
    g = far * (rng.random((600, 1, 1)) < 0.5) + rng.normal(0, 0.5, (600, 3, 2))
    h = rng.normal(0, 0.5, (60, 3, 2))
    _check_against_brute(g, h, 1.0)
    assert 0 < covered_mask(g, h, 1.0).mean() < 1
