"""Hypothesis properties of evaluate.metrics against brute force written out here.

Positions are drawn on a 0.5 m lattice and ε among values whose square is no multiple of 0.25 m²,
so no distance ever ties with ε: the brute force and the grid-indexed kernels cannot disagree by
rounding, only by a real error.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from trace_forecast.core import Verdict
from trace_forecast.evaluate import metrics

FAST = settings(max_examples=60, deadline=None)
EPS = st.sampled_from([0.7, 1.3, 2.7, 4.1, 9.3])


@st.composite
def batches(draw, min_b=0, max_b=7, t=None):
    """``(B, T, 4)`` with positions on a 0.5 m lattice in [-10, 10] m (heading, speed 0)."""
    t = t if t is not None else draw(st.integers(2, 5))
    b = draw(st.integers(min_b, max_b))
    xy = draw(arrays(np.int64, (b, t, 2), elements=st.integers(-20, 20))) * 0.5
    return np.concatenate([xy, np.zeros((b, t, 2))], axis=2)


@st.composite
def problems(draw):
    t = draw(st.integers(2, 5))
    g = draw(batches(t=t))
    h = draw(batches(t=t))
    feas = np.array(draw(st.lists(st.booleans(), min_size=len(h), max_size=len(h))), bool)
    return g, h, feas, draw(EPS)


def brute_dist(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``(A, B)`` max over waypoints of the position distance [m], by loops."""
    out = np.zeros((len(a), len(b)))
    for i in range(len(a)):
        for j in range(len(b)):
            out[i, j] = max(np.hypot(*(a[i, k, :2] - b[j, k, :2])) for k in range(a.shape[1]))
    return out


@FAST
@given(problems())
def test_coverage_is_the_brute_force_count(p):
    g, h, feas, eps = p
    d = brute_dist(g, h)
    want = np.array([any(d[i, j] <= eps and feas[j] for j in range(len(h))) for i in range(len(g))])
    np.testing.assert_array_equal(metrics.covered_mask(g, h, eps, feas), want)
    assert metrics.coverage(g, h, eps, feas) == (want.mean() if len(g) else 0.0)
    every = np.array([(d[i] <= eps).any() for i in range(len(g))], bool)
    np.testing.assert_array_equal(metrics.covered_mask(g, h, eps), every)  # no mask: all count


@FAST
@given(problems())
def test_first_cover_index_is_the_smallest_index_within_eps(p):
    g, h, _, eps = p
    d = brute_dist(g, h)
    want = [int(np.flatnonzero(row <= eps)[0]) if (row <= eps).any() else -1 for row in d]
    assert metrics.first_cover_index(g, h, eps).tolist() == (want if len(h) else [-1] * len(g))


@FAST
@given(problems())
def test_neighbours_are_exactly_the_members_within_eps(p):
    g, h, _, eps = p
    indptr, idx = metrics.neighbours(g, h, eps)
    d = brute_dist(g, h)
    assert len(indptr) == len(g) + 1 and indptr[0] == 0
    for i in range(len(g)):
        got = sorted(idx[indptr[i] : indptr[i + 1]].tolist())
        assert got == np.flatnonzero(d[i] <= eps).tolist()


@FAST
@given(problems())
def test_hit_and_min_ade_fde_by_brute_force(p):
    g, h, feas, eps = p
    if len(g) == 0:
        return
    truth = g[0]
    d = brute_dist(truth[None], h)[0]
    assert metrics.hit(truth, h, eps, feas) == bool(((d <= eps) & feas).any())
    ade, fde = metrics.min_ade_fde(truth, h)
    if len(h) == 0:
        assert np.isnan(ade) and np.isnan(fde)
        return
    per = np.linalg.norm(h[..., :2] - truth[None, :, :2], axis=2)
    assert np.isclose(ade, per.mean(axis=1).min()) and np.isclose(fde, per[:, -1].min())


@FAST
@given(batches(min_b=1, max_b=12), EPS, st.integers(1, 6))
def test_greedy_cover_takes_the_largest_gain_each_time(g, eps, n):
    picks = metrics.greedy_cover(g, n, eps).tolist()
    within = brute_dist(g, g) <= eps
    assert len(set(picks)) == len(picks) <= n
    covered = np.zeros(len(g), bool)
    for j in picks:
        gains = (within & ~covered[None]).sum(axis=1)
        assert gains[j] == gains.max() > 0  # greedy: no member would have covered more
        covered |= within[j]
    if len(picks) < n:
        assert covered.all()  # it stops early only when everything is covered
    curve = metrics.oracle_curve(g, list(range(1, n + 1)), eps)
    assert np.all(np.diff(curve) >= 0)
    assert curve[-1] == covered.mean()
    assert metrics.oracle_coverage(g, n, eps) == curve[-1]


@FAST
@given(batches(min_b=1, max_b=12), EPS, st.integers(1, 6))
def test_greedy_cover_on_samples_is_still_a_cover_of_the_whole(g, eps, n):
    # With at most 3 members per sample the greedy runs on samples; its picks are still members,
    # and oracle coverage is the exact coverage of Γ* by them.
    picks = metrics.greedy_cover(g, n, eps, max_members=3, seed=1)
    assert len(set(picks.tolist())) == len(picks) <= n and np.all(picks < len(g))
    within = brute_dist(g, g) <= eps
    exact = within[:, picks].any(axis=1).mean() if len(picks) else 0.0
    curve = metrics.oracle_curve(g, [n], eps, max_members=3, seed=1)
    assert curve[0] == exact


@FAST
@given(st.lists(st.booleans(), max_size=20))
def test_invalid_fraction_is_the_share_rejected(flags):
    f = np.array(flags, bool)
    v = Verdict(f, np.where(f, -1, 0), [[] if x else ["kin.speed"] for x in f])
    assert metrics.invalid_fraction(v) == pytest.approx((~f).mean() if len(f) else 0.0, abs=1e-12)
