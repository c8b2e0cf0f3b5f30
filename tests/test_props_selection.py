"""Hypothesis properties of reasoning.selection: what the output-set rule promises.

farthest_point: a subset of the input of the asked size, deterministic, starting at ``first``,
each pick at the largest max-waypoint distance from the ones before (the greedy rule).
select_n: a subset of size ``min(n, M)``, feasible members first and as many of them as fit.
"""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from trace_forecast.reasoning.selection import farthest_point, max_waypoint_distance, select_n

FAST = settings(max_examples=80, deadline=None)


@st.composite
def sets(draw, max_m=12):
    """``(M, T, 4)`` trajectories, positions on a 0.25 m lattice (heading, speed arbitrary)."""
    m = draw(st.integers(0, max_m))
    t = draw(st.integers(1, 4))
    xy = draw(arrays(np.int64, (m, t, 2), elements=st.integers(-40, 40))) * 0.25
    rest = draw(arrays(np.float64, (m, t, 2), elements=st.floats(-3, 3)))
    return np.concatenate([xy, rest], axis=2)


def brute_gap(a: np.ndarray, b: np.ndarray) -> float:
    return float(max(np.hypot(*(a[k, :2] - b[k, :2])) for k in range(len(a))))


@FAST
@given(sets(), sets())
def test_max_waypoint_distance_is_the_largest_gap(a, b):
    if a.shape[1] != b.shape[1]:
        b = np.zeros((len(b), a.shape[1], 4))
    d = max_waypoint_distance(a, b)
    assert d.shape == (len(a), len(b))
    for i in range(len(a)):
        for j in range(len(b)):
            assert np.isclose(d[i, j], brute_gap(a[i], b[j]))


@FAST
@given(sets(), st.integers(-2, 15), st.data())
def test_farthest_point_is_a_greedy_subset(tr, n, data):
    m = len(tr)
    first = data.draw(st.integers(0, max(m - 1, 0)))
    idx = farthest_point(tr, n, first=first)
    assert idx.dtype.kind == "i"
    assert len(idx) == max(0, min(n, m))
    assert len(set(idx.tolist())) == len(idx) and all(0 <= i < m for i in idx)
    np.testing.assert_array_equal(idx, farthest_point(tr.copy(), n, first=first))  # determinism
    if n >= m:
        assert sorted(idx.tolist()) == list(range(m))
        return
    if len(idx) == 0:
        return
    assert idx[0] == first
    for k in range(1, len(idx)):
        picked = idx[:k]
        rest = [j for j in range(m) if j not in picked]
        mind = {j: min(brute_gap(tr[j], tr[p]) for p in picked) for j in rest}
        assert np.isclose(mind[int(idx[k])], max(mind.values()))  # the farthest remaining


@FAST
@given(sets(), st.integers(0, 15), st.data())
def test_select_n_feasible_first_and_as_many_as_fit(tr, n, data):
    m = len(tr)
    feas = np.array(data.draw(st.lists(st.booleans(), min_size=m, max_size=m)), bool)
    idx = select_n(tr, feas, n)
    assert len(idx) == min(n, m)
    assert len(set(idx.tolist())) == len(idx) and all(0 <= i < m for i in idx)
    np.testing.assert_array_equal(idx, select_n(tr.copy(), feas.copy(), n))
    f = feas[idx]
    assert int(f.sum()) == min(n, int(feas.sum()))
    assert np.all(np.diff(f.astype(int)) <= 0)  # feasible members come first
    # The feasible part is farthest-point sampling among the feasible, seeded with the first.
    fi = np.flatnonzero(feas)
    if len(fi) and n:
        np.testing.assert_array_equal(idx[: f.sum()], fi[farthest_point(tr[fi], min(n, len(fi)))])
    ii = np.flatnonzero(~feas)
    rest = n - min(n, len(fi))
    if rest > 0 and len(ii):
        np.testing.assert_array_equal(
            idx[f.sum() :], ii[farthest_point(tr[ii], min(rest, len(ii)))]
        )


@FAST
@given(sets(max_m=20), st.data())
def test_cover_kernels_are_numpys_definition(tr, data):
    # The early-exit kernels of supported_cover / thin against the numpy matrix and walk, with
    # radii exactly at the members' distances (lattice positions: many exact ties) or an ulp off.
    from trace_forecast.reasoning.selection import _near, _near_reference, supported_cover, thin

    d = max_waypoint_distance(tr, tr)
    pool = sorted(set(d.ravel().tolist())) or [1.0]
    r = data.draw(st.sampled_from(pool))
    r = float(np.nextafter(r, data.draw(st.sampled_from([-np.inf, 0.0, np.inf]))) if r else r)
    np.testing.assert_array_equal(_near(tr, r), _near_reference(tr, r))
    n_max = data.draw(st.integers(0, 25))
    near = d <= r
    for order, got in (
        (np.lexsort((np.arange(len(tr)), -near.sum(axis=1))), supported_cover(tr, r, n_max)),
        (np.arange(len(tr)), thin(tr, r, n_max)),
    ):
        covered, want = np.zeros(len(tr), bool), []
        for i in order:
            if len(want) >= n_max:
                break
            if not covered[i]:
                want.append(int(i))
                covered |= near[i]
        assert got.tolist() == want
