"""The group half-planes of the swept-footprint proof (compile.py ``group_cell_items``) are sound:
every member part lies behind its group's half-plane, groups stay within one cell and one layer,
and each cell keeps its items (sorted by layer). The verdicts themselves are compared with the
previous tree by ``benchmarks/compare_world_verdicts.py``."""

from __future__ import annotations

import numpy as np
import pytest

from trace_forecast.scenario.registry import make_scenario
from trace_forecast.world.compile import group_cell_items
from trace_forecast.world.model import WorldModel


def _groups(m):
    """(cell, first item, size) of every group of MapArrays ``m``."""
    out = []
    for q in range(len(m.cell_start) - 1):
        j, j1 = m.cell_start[q], m.cell_start[q + 1]
        while j < j1:
            size = int(m.cell_axis[j, 7])
            assert size >= 1 and j + size <= j1  # a group never runs into the next cell
            out.append((q, j, size))
            j += size
    return out


@pytest.mark.parametrize("sid", ["T1", "T2", "T4", "T5"])
def test_every_member_lies_behind_its_group_half_plane(sid):
    m = WorldModel(make_scenario(sid))._map
    groups = _groups(m)
    assert any(size > 1 for _, _, size in groups)  # groups do form on this map
    for _, j, size in groups:
        n, d = m.cell_axis[j, 4:6], m.cell_axis[j, 6]
        assert np.all(m.cell_bit[j : j + size] == m.cell_bit[j])  # one layer per group
        for jj in range(j, j + size):
            p = m.cell_items[jj]
            v = m.verts[m.part_vstart[p] : m.part_vstart[p + 1]]
            assert (v @ n).max() + 1e-6 <= d + 1e-12


@pytest.mark.parametrize("sid", ["T4", "T5"])
def test_cells_keep_their_items_in_layer_order(sid):
    m = WorldModel(make_scenario(sid))._map
    for q in range(len(m.cell_start) - 1):
        sl = slice(m.cell_start[q], m.cell_start[q + 1])
        assert np.all(np.diff(m.cell_bit[sl]) >= 0)  # layer-major, as before the grouping
        assert len(set(m.cell_items[sl].tolist())) == sl.stop - sl.start


def test_grouping_takes_parts_along_one_edge_line_only():
    # Three unit squares in one cell: one below y = 0, one next to it 1 cm higher (within the
    # grouping tolerance), one at y in [0.5, 1.5].
    sq = np.array([[0.0, -1.0], [1.0, -1.0], [1.0, 0.0], [0.0, 0.0]])
    verts = np.concatenate([sq, sq + np.array([1.0, 0.01]), sq + np.array([0.0, 1.5])])
    vstart = np.array([0, 4, 8, 12])
    start = np.array([0, 3])
    items = np.array([0, 1, 2])
    axis = np.array([[0.0, 1.0, 1e-6, -1.0 - 1e-6]] * 3)  # each one's top edge normal (+y)
    bit = np.array([32, 32, 32])
    perm, group = group_cell_items(start, items, axis, bit, vstart, verts, 1e-6)
    assert perm.tolist() == [0, 1, 2]
    assert group[0, 3] == 2 and group[2, 3] == 1  # the third square is not behind y = 0
    assert group[0, 2] == pytest.approx(0.01 + 1e-6)  # the offset holds the higher square
