"""evaluate.metrics by value where the properties leave room: error messages, the empty cases,
and the oracle's sub-sampling (which members it may pick, and that its seed is honoured)."""

from __future__ import annotations

import numpy as np
import pytest

from trace_forecast.core import Verdict
from trace_forecast.errors import TrajectoryError
from trace_forecast.evaluate import metrics


def isolated(m: int, t: int = 3) -> np.ndarray:
    """``m`` members 100 m apart: each covers only itself at any ε below 100 m."""
    x = np.arange(m, dtype=float)[:, None] * 100.0 + np.zeros((1, t))
    return np.stack([x, np.zeros((m, t)), np.zeros((m, t)), np.ones((m, t))], axis=2)


def clusters(sizes: list[int], t: int = 3) -> np.ndarray:
    """Clusters 100 m apart of ``sizes`` members each, 0.1 m apart inside a cluster."""
    parts = []
    for c, k in enumerate(sizes):
        y = np.arange(k, dtype=float)[:, None] * 0.1 + np.zeros((1, t))
        x = np.full((k, t), 100.0 * c)
        parts.append(np.stack([x, y, np.zeros((k, t)), np.ones((k, t))], axis=2))
    return np.concatenate(parts)


def test_errors_name_the_argument():
    bad = np.zeros((2, 3, 1))
    with pytest.raises(TrajectoryError, match=r"^gt_traj must be \(B, T, 4\)"):
        metrics.greedy_cover(bad, 1, 1.0)
    with pytest.raises(TrajectoryError, match=r"^gt_traj must be"):
        metrics.oracle_curve(bad, [1], 1.0)
    with pytest.raises(TrajectoryError, match=r"^true_future must be \(B, T, 4\)"):
        metrics.hit(bad, isolated(1), 1.0)
    with pytest.raises(TrajectoryError, match=r"^hyps must be \(B, T, 4\)"):
        metrics.min_ade_fde(isolated(1)[0], bad)
    with pytest.raises(TrajectoryError, match=r"true_future must be one trajectory \(T, 4\)"):
        metrics.hit(isolated(2), isolated(1), 1.0)
    with pytest.raises(ValueError, match="n must be >= 0, got -1"):
        metrics.greedy_cover(isolated(2), -1, 1.0)


def test_zero_picks_and_empty_references():
    assert metrics.greedy_cover(isolated(3), 0, 1.0).tolist() == []
    indptr, idx = metrics.neighbours(isolated(3), np.empty((0, 3, 4)), 1.0)
    assert indptr.tolist() == [0, 0, 0, 0]
    assert idx.dtype.kind == "i" and len(idx) == indptr[-1] == 0
    assert isolated(3)[idx].shape == (0, 3, 4)  # usable as an index array


def test_greedy_ties_go_to_the_smallest_index():
    assert metrics.greedy_cover(isolated(5), 5, 1.0).tolist() == [0, 1, 2, 3, 4]
    # Two equal clusters: the first one's first member (smallest index) is picked first.
    assert metrics.greedy_cover(clusters([3, 3]), 1, 1.0).tolist() == [0]
    assert metrics.greedy_cover(clusters([2, 3, 3]), 3, 1.0).tolist() == [2, 5, 0]


def test_sub_sampled_greedy_still_picks_up_to_n():
    # One member per sample: every round picks the sample's member, then goes on with the rest.
    g = isolated(6)
    picks = metrics.greedy_cover(g, 6, 1.0, max_members=1, seed=0)
    assert sorted(picks.tolist()) == list(range(6))
    assert metrics.oracle_curve(g, [6], 1.0, max_members=1)[0] == 1.0


def test_the_sample_is_random_and_the_seed_is_honoured():
    # Clusters of 1..5 members: the full greedy always takes the biggest; a one-member sample
    # takes whichever cluster its member is in, which depends on the seed.
    g = clusters([1, 2, 3, 4, 5])
    full = metrics.oracle_coverage(g, 1, 1.0)
    assert full == pytest.approx(5 / 15)
    got = []
    for seed in range(12):
        picks = metrics.greedy_cover(g, 1, 1.0, max_members=1, seed=seed)
        exact = metrics.coverage(g, g[picks], 1.0)
        assert metrics.oracle_curve(g, [1], 1.0, max_members=1, seed=seed)[0] == exact
        assert metrics.oracle_coverage(g, 1, 1.0, max_members=1, seed=seed) == exact
        got.append(exact)
    assert len(set(got)) > 1 and min(got) < full


def test_a_sample_is_drawn_without_replacement():
    # All but one of 8 isolated members per sample: the first round picks 7 distinct members in
    # index order (ties to the smallest), the second the one left out.
    picks = metrics.greedy_cover(isolated(8), 8, 1.0, max_members=7, seed=3).tolist()
    assert sorted(picks) == list(range(8))
    assert picks[:7] == sorted(picks[:7])


def test_invalid_fraction_reads_feasibility_as_bool():
    v = Verdict(np.array([1, 0, 0, 1]), np.array([-1, 0, 0, -1]), [[], ["x"], ["x"], []])
    assert metrics.invalid_fraction(v) == 0.5
    assert metrics.invalid_fraction(Verdict(np.zeros(0, bool), np.zeros(0, int), [])) == 0.0


def test_lazy_greedy_refreshes_a_stale_gain_in_order():
    # On a line (ε = 1.3 m, so each point covers its lattice neighbours within 1 m): after the
    # first pick, stale gains overestimate; a refreshed gain must go back in its place, or a
    # smaller gain is taken before it. Each pick must cover the most not yet covered.
    x = np.array([3.0, 1.0, 4.5, 0.0, 2.0, 1.5, 4.0, 4.0])
    g = np.zeros((len(x), 2, 4))
    g[:, :, 0] = x[:, None]
    within = np.abs(x[:, None] - x[None]) <= 1.3
    covered = np.zeros(len(x), bool)
    for j in metrics.greedy_cover(g, 3, 1.3):
        gains = (within & ~covered[None]).sum(axis=1)
        assert gains[j] == gains.max()
        covered |= within[j]


def test_grid_mismatch_is_named_and_empty_sets_need_no_grid():
    with pytest.raises(TrajectoryError, match=r"hypotheses have 5 waypoints but Γ\* has 3: both"):
        metrics.coverage(isolated(2, t=3), isolated(1, t=5), 1.0)
    with pytest.raises(
        TrajectoryError,
        match=r"same time grid from the same t0_s \(resample or cut the hypotheses to the horizon\)$",
    ):
        metrics.coverage(isolated(2, t=3), isolated(1, t=5), 1.0)
    with pytest.raises(TrajectoryError, match=r"^gt_traj must be"):
        metrics.coverage(np.zeros((1, 3, 1)), isolated(1), 1.0)
    with pytest.raises(TrajectoryError, match=r"^hyps must be"):
        metrics.coverage(isolated(1), np.zeros((1, 3, 1)), 1.0)
    with pytest.raises(TrajectoryError, match=r"got shape \(4,\)"):
        metrics.coverage(np.zeros(4), isolated(1), 1.0)
    # An empty side on another grid is no error: nothing is compared.
    m = metrics.covered_mask(isolated(2, t=3), np.empty((0, 5, 4)), 1.0)
    assert m.dtype == bool and m.tolist() == [False, False]
    assert metrics.covered_mask(np.empty((0, 5, 4)), isolated(2, t=3), 1.0).tolist() == []
    assert metrics.first_cover_index(isolated(2, t=3), np.empty((0, 5, 4)), 1.0).tolist() == [
        -1,
        -1,
    ]


def test_only_positions_count():
    a = isolated(1)
    b = a.copy()
    b[..., 2] = 3.0  # another heading, same positions
    b[..., 3] = 9.0
    assert metrics.coverage(a, b, 0.01) == 1.0
    assert metrics.hit(a[0], b, 0.01) and metrics.min_ade_fde(a[0], b) == (0.0, 0.0)
    ints = np.zeros((2, 3, 4), dtype=int)
    ints[1, :, 0] = 5
    assert metrics.covered_mask(ints, ints[:1], 1.0).tolist() == [True, False]


def test_feasible_mask_is_read_as_bool_and_checked():
    g, h = isolated(3), isolated(3)
    assert metrics.covered_mask(g, h, 1.0, np.array([0, 1, 1])).tolist() == [False, True, True]
    assert metrics.covered_mask(g, h, 1.0, [[True], [False], [True]]).tolist() == [
        True,
        False,
        True,
    ]
    with pytest.raises(TrajectoryError, match="feasible_mask has 2 entries for 3 hypotheses"):
        metrics.covered_mask(isolated(3, t=5), isolated(3, t=5), 1.0, [True, False])
