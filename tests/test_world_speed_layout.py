"""Tests of the speed-only layouts of issue 10's world model:
the lane-row table (compile.py ``_lane_rows``) and the halved map cell (``_REFINE_GROUPS``) leave
every verdict, first step and fast-path reason bit as the plain lists / the coarse grid give."""

import numpy as np
import pytest

from trace_forecast.scenario.registry import make_scenario
from trace_forecast.world import kernels as K
from trace_forecast.world.compile import compile_map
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
    assert (ln.row_table[ln.cell_row_id, 0] != 0).mean() > 0.5  # the rows are in use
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
