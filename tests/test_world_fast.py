"""The world model's speed devices are exact: the polynomial sin / cos, the per-cell lane
membership decided at compile time, the per-cell first separating axis, and the reason lists."""

from __future__ import annotations

import gc
import math

import numpy as np
import pytest
from numba import njit

from trace_forecast.scenario.registry import make_scenario
from trace_forecast.world.kernels import CODES
from trace_forecast.world.model import WorldModel
from trace_forecast.world.trig import sincos, sincos_bounded


@njit(cache=True)
def _eval_trig(x):
    out = np.empty((x.size, 6))
    for i in range(x.size):
        out[i, 0], out[i, 1] = sincos(x[i])
        out[i, 2], out[i, 3] = sincos_bounded(x[i])
        out[i, 4], out[i, 5] = math.sin(x[i]), math.cos(x[i])
    return out


def test_sincos_within_one_ulp_of_libm_and_bounded_variant_identical():
    rng = np.random.default_rng(0)
    x = np.r_[
        rng.uniform(-4, 4, 200_000),
        rng.uniform(-1e5, 1e5, 50_000),
        rng.uniform(-1e-6, 1e-6, 1000),
        np.arange(-64, 65) * (np.pi / 4),  # octant borders, where the quadrant flips
        np.nextafter(np.pi / 4, 0),
        np.nextafter(np.pi / 4, 4),
        0.0,
        -0.0,
    ]
    o = _eval_trig(x)
    for mine, ref in ((o[:, 0], o[:, 4]), (o[:, 1], o[:, 5])):
        ulp = np.abs(mine - ref) / np.spacing(np.abs(ref))
        assert ulp.max() <= 1.0
    assert np.array_equal(o[:, :2], o[:, 2:4])
    assert np.signbit(o[-1, 0]) and o[-1, 1] == 1.0  # sin(-0) = -0
    assert o[x == np.pi / 2, 0] == 1.0  # a quadrant border lands on the right value
    big = _eval_trig(np.array([3e7, -1e9, np.inf, np.nan]))  # libm's range
    assert np.array_equal(big[:2, :2], big[:2, 4:], equal_nan=True)
    assert np.isnan(big[2:, :2]).all()


def _membership(lanes, pts):
    """Per point, the set of segments that give its lanes (the nearest containing segment of each
    lane), computed from scratch in numpy the way the per-point kernel test does."""
    a, e = lanes.seg_a, lanes.seg_b - lanes.seg_a
    ee = (e * e).sum(axis=1)
    t = ((pts[:, None, 0] - a[:, 0]) * e[:, 0] + (pts[:, None, 1] - a[:, 1]) * e[:, 1]) / ee
    beyond = ((lanes.seg_flags & 1) != 0) & (t < 0) | ((lanes.seg_flags & 2) != 0) & (t > 1)
    tc = np.clip(t, 0, 1)
    d2 = (a[:, 0] + tc * e[:, 0] - pts[:, None, 0]) ** 2 + (
        a[:, 1] + tc * e[:, 1] - pts[:, None, 1]
    ) ** 2
    inside = ~beyond & (d2 <= lanes.lane_halfw[lanes.seg_lane] ** 2)
    out = []
    for i in range(len(pts)):
        best: dict[int, tuple[float, int]] = {}
        for s in np.flatnonzero(inside[i]):
            lane = int(lanes.seg_lane[s])
            if lane not in best or d2[i, s] < best[lane][0]:
                best[lane] = (d2[i, s], int(s))
        out.append({s for _, s in best.values()})
    return out


@pytest.mark.parametrize("sid", ["T2", "T4", "T5"])
def test_simple_lane_cells_agree_with_the_per_point_test(sid):
    lanes = WorldModel(make_scenario(sid))._lanes
    assert lanes.cell_simple.sum() > 0  # the shortcut is in use on this map
    rng = np.random.default_rng(1)
    box = lanes.box
    pts = rng.uniform(box[:2], box[2:], (20_000, 2))
    ix = np.minimum(((pts[:, 0] - box[0]) / lanes.cell_m).astype(int), lanes.nx - 1)
    iy = np.minimum(((pts[:, 1] - box[1]) / lanes.cell_m).astype(int), lanes.ny - 1)
    q = iy * lanes.nx + ix
    listed = np.diff(lanes.cell_start)[q] > 0
    simple = (lanes.cell_simple[q] == 1) & listed
    assert simple.sum() > 500
    ref = _membership(lanes, pts[simple])
    for qq, want in zip(q[simple], ref, strict=True):
        got = set(lanes.in_items[lanes.in_start[qq] : lanes.in_start[qq + 1]].tolist())
        assert got == want
    # Every point that is in some lane lies in a cell that lists its segments.
    for qq, want in zip(q[~listed], _membership(lanes, pts[~listed]), strict=True):
        assert not want, qq


@pytest.mark.parametrize("sid", ["T4", "T5"])
def test_first_axis_is_one_of_the_parts_edges(sid):
    m = WorldModel(make_scenario(sid))._map
    part = m.cell_items
    for j in np.random.default_rng(2).choice(len(part), 300, replace=False):
        p = part[j]
        sl = slice(m.part_vstart[p], m.part_vstart[p + 1])
        match = np.flatnonzero((m.normals[sl] == m.cell_axis[j, :2]).all(axis=1))
        assert len(match) >= 1
        e = m.part_vstart[p] + match[0]
        assert m.cell_axis[j, 2] == m.emax[e] + 1e-6 and m.cell_axis[j, 3] == m.emin[e] - 1e-6
        assert m.cell_bit[j] == 1 << (CODES.index("map.offroad") + m.part_layer[p])


def test_reason_lists_are_fresh_and_gc_state_is_kept():
    wm = WorldModel(make_scenario("T4"))
    bad = np.zeros((3, 5, 4))
    bad[:, :, 0] = np.arange(5) * 100.0  # teleporting: kinematics and map both fail
    v = wm.check(bad)
    assert v.reasons[0] == v.reasons[1] and v.reasons[0] is not v.reasons[1]
    v.reasons[0].append("x")
    assert "x" not in wm.check(bad).reasons[1]
    assert gc.isenabled()
    gc.disable()
    try:
        wm.check(bad)
        assert not gc.isenabled()  # a caller's choice is left alone
    finally:
        gc.enable()
