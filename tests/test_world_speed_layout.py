"""Tests of the speed-only layouts of issue 10's world model:
the lane-row table (compile.py ``_lane_rows``, with its sub-cells of the partly covered lane
cells and its rows of three directed segments) and the halved map cell (``_REFINE_GROUPS``)
leave every verdict, first step and fast-path reason bit as the plain lists / the coarse grid
give."""

import numpy as np
import pytest

from trace_forecast.scenario.registry import make_scenario
from trace_forecast.world import kernels as K
from trace_forecast.world.compile import LANE_SUB, compile_map
from trace_forecast.world.model import WorldConfig, WorldModel


def _batch(sc, n=3000, seed=0):
    """Positions over the lanes' box, random headings and speeds: many wrong-way waypoints."""
    rng = np.random.default_rng(seed)
    i = sc.spec.target.initial
    x0 = np.array([i.x, i.y])
    T = 12
    xy0 = x0 + rng.normal(0, 15.0, (n, 2))
    h = rng.uniform(-np.pi, np.pi, (n, 1)) + np.cumsum(rng.normal(0, 0.05, (n, T)), axis=1)
    v = rng.uniform(0.5, sc.limits.max_speed_mps, (n, 1)) * np.ones((n, T))
    step = v * sc.dt_s
    x = xy0[:, :1] + np.cumsum(np.cos(h) * step, axis=1)
    y = xy0[:, 1:] + np.cumsum(np.sin(h) * step, axis=1)
    return np.ascontiguousarray(np.stack([x, y, h, v], axis=-1))


def _run(wm, traj, fast, lane_row):
    m, ln = wm._map, wm._lanes
    kp = wm._kp.copy()
    kp[K.K_FOUR] = 1.0
    obs = np.ascontiguousarray(wm.observer_states(0.0, traj.shape[1]))
    bits = np.zeros(len(traj), dtype=np.int64)
    first = np.zeros(len(traj), dtype=np.int64)
    K.check_kernel(
        traj, kp, wm._rp, wm._rules.colreg, obs, m.box, m.cell_m, m.nx, m.ny, m.cell_start,
        m.cell_items, m.cell_full, m.cell_axis, m.cell_bit, m.part_vstart, m.part_circle,
        m.verts, m.normals, m.emin, m.emax, ln.box, ln.cell_m, ln.nx, ln.ny, ln.cell_start,
        ln.cell_items, ln.cell_simple, ln.in_start, ln.in_items, ln.seg_a, ln.seg_b,
        ln.seg_lane, ln.seg_flags, ln.lane_halfw, ln.lane_dir, ln.lane_channel, ln.lane_speed,
        fast, bits, first, lane_row=lane_row,
    )  # fmt: skip
    return bits, first


@pytest.mark.parametrize("sid", ["T2", "T4", "T5"])
def test_lane_rows_give_the_list_verdicts(sid):
    wm = WorldModel(make_scenario(sid))
    ln = wm._lanes
    ids = ln.cell_row_id[: ln.nx * ln.ny]  # (a negative id: the cell's sub-cells decide)
    assert (ln.row_table[ids[ids >= 0], 0] != 0).mean() > 0.5  # the rows are in use
    traj = _batch(wm.scenario)
    for fast in (False, True):
        b0, f0 = _run(wm, traj, fast, None)
        b1, f1 = _run(wm, traj, fast, (ln.cell_row_id, ln.row_table))
        assert (b0 == b1).all() and (f0 == f1).all()
    wrong = K.CODES.index("road.wrong_way")
    if sid != "T2":  # the batch exercises the rule the rows decide
        assert ((b0 >> wrong) & 1).mean() > 0.05


@pytest.mark.parametrize("sid", ["T4", "T5"])
def test_halved_cells_nest_in_the_coarse_grid(sid):
    sc = make_scenario(sid)
    fine = compile_map(sc, 1e-6)
    coarse = compile_map(sc, 1e-6, cell_m=fine.lane_cell_m)
    assert fine.cell_m == 0.5 * coarse.cell_m and fine.nx == 2 * coarse.nx
    q = np.arange(fine.nx * fine.ny)
    parent = (q // fine.nx) // 2 * coarse.nx + (q % fine.nx) // 2
    assert (fine.cell_full == coarse.cell_full[parent]).all()
    assert np.diff(fine.cell_start).mean() < np.diff(coarse.cell_start).mean()
    wm_f = WorldModel(sc)
    wm_c = WorldModel(sc, WorldConfig(cell_m=fine.lane_cell_m))
    traj = _batch(sc, seed=1)
    for fast in (False, True):
        b0, f0, _ = wm_c._run(traj, 0.0, None, fast)
        b1, f1, _ = wm_f._run(traj, 0.0, None, fast)
        assert (b0 == b1).all() and (f0 == f1).all()


def _still(xy, heading):
    """One 2-waypoint trajectory per point, standing at it with the heading (speed 0): its
    wrong-way bit (T4 / T5 allow no contraflow time) is the lanes' verdict at that point."""
    t = np.zeros((len(xy), 2, 4))
    t[:, :, :2] = xy[:, None]
    t[:, :, 2] = heading[:, None]
    return t


@pytest.mark.parametrize("sid", ["T4", "T5"])
def test_lane_subcells_and_three_segment_rows_give_the_list_verdicts(sid):
    """Points in the partly covered lane cells (their sub-cells' rows, some points on sub-cell
    borders) and in the cells of three directed segments (T5's slip lane over the road) with
    random headings: the wrong-way verdict of each is the lists' one."""
    wm = WorldModel(make_scenario(sid))
    ln = wm._lanes
    n_cells = ln.nx * ln.ny
    ids = ln.cell_row_id
    split = np.flatnonzero(ids[:n_cells] < 0)
    assert len(split) > 100
    sub = ids[n_cells:]
    assert (ln.row_table[sub, 0] != 0).mean() > 0.5  # most sub-cells have a row
    own = np.maximum(ids[:n_cells], 0)
    three = np.flatnonzero((ids[:n_cells] >= 0) & (ln.row_table[own, 2] == 3))
    if sid == "T5":
        assert len(three) > 10
    rng = np.random.default_rng(2)
    cells = np.r_[rng.choice(split, 6000), rng.choice(three, 3000) if len(three) else []]
    cells = cells.astype(np.int64)
    corner = ln.box[:2] + np.c_[cells % ln.nx, cells // ln.nx] * ln.cell_m
    u = rng.uniform(0.0, 1.0, (len(cells), 2))
    on = rng.uniform(size=len(cells)) < 0.3  # on a sub-cell border (x or y)
    u[on, 0] = rng.integers(0, LANE_SUB + 1, on.sum()) / LANE_SUB
    xy = corner + u * ln.cell_m
    traj = _still(xy, rng.uniform(-np.pi, np.pi, len(cells)))
    b0, f0 = _run(wm, traj, False, None)
    b1, f1 = _run(wm, traj, False, (ln.cell_row_id, ln.row_table))
    assert (b0 == b1).all() and (f0 == f1).all()
    wrong = (b0 >> K.CODES.index("road.wrong_way")) & 1
    assert 0.2 < wrong.mean() < 0.8  # both verdicts are well represented
    if len(three):
        assert 0.1 < wrong[-3000:].mean() < 0.9
