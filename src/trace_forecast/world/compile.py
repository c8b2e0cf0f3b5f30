"""Compile a scenario's map into flat arrays the numba kernels read (done once per WorldModel).

Geometry layers become convex parts:

* obstacles and restricted zones: each polygon as one part if it is convex and has no holes, else its
  constrained Delaunay triangles (exact: the triangles reuse the polygon's own vertices);
* the navigable region: the complement ``box \\ navigable`` of a box around the map (expanded by twice
  the footprint circumradius plus 1 m), triangulated the same way. A footprint is on the map iff it
  touches none of these parts and its centre is inside the box (the box edge strip is complement, so a
  footprint poking out of the box always touches a part).

A uniform grid over the box lists, for every cell, the parts that a separating-axis test cannot
separate from the cell grown by the footprint circumradius (a small superset of the parts within
reach). A footprint centred in a cell lies within its circumradius of the centre, so it can only
touch parts the cell lists. Cells a single part covers are flagged "full": any footprint centred
there touches that part's layer. Where the non-empty cells list many groups on average (kerbs
all along a road: T4, T5), the cell is halved, nested exactly in the coarse grid, with the coarse
cells' "full" flags and reach, so that only the lists the kernels read get shorter. All in numpy,
about 10-250 ms per map.

Lanes become segment arrays with their own grid (a segment is listed in the cells its half-width
capsule can reach), used for the point-in-lane tests of the road and channel rules; per cell, a
row in a small table of distinct rows says what the lanes decide wherever that is the same for
every point of the cell (``_lane_rows``), and per sub-cell of the cells a lane region covers only
partly.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import shapely
from numba import njit
from shapely.geometry import MultiPolygon, Polygon

from ..scenario.scenario import Lane, Scenario
from .kernels import LANE_SUB  # the lane cells' sub-cells per side (defined with the kernel)

# Layer indices; the kernels set map.* reason bits from them.
LAYER_OFFROAD, LAYER_COLLISION, LAYER_RESTRICTED = 0, 1, 2
_MAX_CELLS = 250_000  # bounds compile time and memory (a few MB)
# Halve the map's cell where its non-empty cells list at least this many groups on average (the
# road maps T4 / T5: about 2; sparse obstacle maps: about 1.1-1.4, where the 4x larger arrays
# cost more in cache misses than the shorter lists save; measured, docs/world.md "Speed").
_REFINE_GROUPS = 1.6
# How far [m] a part may reach beyond the leader's edge line and still join its group (a group
# half-plane lies that much nearer the road than the leader's own edge; any value is sound).
_GROUP_TOL_M = 0.02


@dataclass(frozen=True)
class MapArrays:
    """Convex parts, their edge normals and the cell lists (see module docstring).

    Units: metres. ``box`` is (xmin, ymin, xmax, ymax) of the region the grid and the navigable
    complement cover; ``cell_m`` the cell side; ``nx, ny`` the cell counts.
    """

    box: np.ndarray  # (4,) [m]
    cell_m: float
    nx: int
    ny: int
    part_layer: np.ndarray  # (P,) int64
    part_vstart: np.ndarray  # (P+1,) int64 into verts
    part_circle: np.ndarray  # (P, 3) bounding circle x, y, r [m]
    verts: np.ndarray  # (V, 2) CCW vertices of each part [m]
    normals: np.ndarray  # (V, 2) outward unit normal of edge v_i -> v_{i+1}
    emin: np.ndarray  # (V,) min over the part's vertices of v . n_i [m]
    emax: np.ndarray  # (V,) max over the part's vertices of v . n_i [m]
    cell_start: np.ndarray  # (nx*ny+1,) int64 CSR into cell_items
    cell_items: np.ndarray  # (N,) int64 part indices
    cell_full: np.ndarray  # (nx*ny,) int64 bitmask of layers covering the whole cell
    cell_axis: np.ndarray  # (N, 8) per cell item: the part's edge that best separates the cell's
    # centre from it: normal x, y, emax + margin_m, emin - margin_m (the kernels test it first);
    # then its group (``group_cell_items``; set on a group's first item, zeros on the others):
    # normal x, y, offset d [m] (every member part lies in {p . n <= d - margin_m}), size
    cell_bit: np.ndarray  # (N,) int64 per cell item: its reason bit, 1 << (5 + layer)
    sweep_reach_m: float = 0.0  # lists also cover a footprint centred this much outside the cell
    lane_cell_m: float = 0.0  # the unrefined cell [m], the lane grid's largest cell


@dataclass(frozen=True)
class LaneArrays:
    """Lane centre-line segments and their cell lists, on a grid of their own over the lanes'
    bounding box (finer than the map's, so most cells lie wholly inside or outside each lane)."""

    seg_a: np.ndarray  # (S, 2) [m]
    seg_b: np.ndarray  # (S, 2) [m]
    seg_lane: np.ndarray  # (S,) int64
    seg_flags: np.ndarray  # (S,) int64: bit 0 first segment of its lane, bit 1 last
    lane_halfw: np.ndarray  # (L,) half width [m]
    lane_dir: np.ndarray  # (L,) int64: +1 forward, -1 backward, 0 both
    lane_channel: np.ndarray  # (L,) int64: 1 for kind == channel
    lane_speed: np.ndarray  # (L,) speed limit [m/s], inf if none
    box: np.ndarray  # (4,) the lane grid's (xmin, ymin, xmax, ymax) [m]
    cell_m: float
    nx: int
    ny: int
    cell_start: np.ndarray
    cell_items: np.ndarray
    cell_simple: np.ndarray  # (nx*ny,) int64: 1 where in_items decides membership for the cell
    in_start: np.ndarray  # (nx*ny+1,) int64 CSR into in_items
    in_items: np.ndarray  # segments whose lane surely contains every point of a simple cell
    # What a cell's lanes decide (``_lane_rows``), as an index per cell into a table of the
    # distinct rows (a few dozen; the table stays in the L1 cache, the index is 4 bytes a cell).
    # After the nx*ny cells' ids, those of the partly covered cells' sub-cells (``LANE_SUB`` ** 2
    # per such cell, row-major); a negative id -i: the cell's sub-cell ids start at index i.
    cell_row_id: np.ndarray | None = None  # (nx*ny + subcells,) int32 into row_table
    row_table: np.ndarray | None = None  # (R, 10)


def _polys(geom) -> list[Polygon]:
    if geom is None or geom.is_empty:
        return []
    if isinstance(geom, Polygon):
        return [geom]
    if isinstance(geom, MultiPolygon):
        return list(geom.geoms)
    return [g for g in getattr(geom, "geoms", []) if isinstance(g, Polygon) and not g.is_empty]


def convex_parts(poly: Polygon) -> list[np.ndarray]:
    """A polygon as convex CCW vertex rings ``(n, 2)`` (no closing vertex) whose union is it."""
    if poly.is_empty or poly.area <= 0:
        return []
    if not poly.interiors and abs(poly.convex_hull.area - poly.area) <= 1e-12 * max(poly.area, 1.0):
        rings = [shapely.orient_polygons(poly, exterior_cw=False)]
    else:
        tri = shapely.constrained_delaunay_triangles(poly)
        rings = [shapely.orient_polygons(t, exterior_cw=False) for t in tri.geoms if t.area > 0]
    out = []
    for r in rings:
        v = np.asarray(r.exterior.coords)[:-1]
        keep = np.linalg.norm(np.roll(v, -1, axis=0) - v, axis=1) > 1e-12  # drop repeated points
        v = v[keep]
        if len(v) >= 3:
            out.append(v)
    return out


def _part_cells(
    ring, normals, emax, box, cell, nx, ny, grow
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cells (index ``iy * nx + ix``, as in the kernels) a convex part can touch from a footprint
    centred in them, cells the part covers entirely, and per candidate cell the part's edge that
    best separates it from the cell's centre (the kernels test that edge normal first).

    Candidates: the cell grown by ``grow`` on every side is not separated from the part along the
    part's edge normals nor along x / y (a separating-axis test, so a superset of the exact list).
    Covered: all four cell corners inside the part, with a little slack against rounding."""
    lo = np.floor((ring.min(axis=0) - grow - box[:2]) / cell).astype(int)
    hi = np.floor((ring.max(axis=0) + grow - box[:2]) / cell).astype(int)
    ix0, iy0 = max(lo[0], 0), max(lo[1], 0)
    ix1, iy1 = min(hi[0], nx - 1), min(hi[1], ny - 1)
    if ix0 > ix1 or iy0 > iy1:
        empty = np.zeros(0, dtype=np.int64)
        return empty, empty, empty
    gx, gy = np.meshgrid(np.arange(ix0, ix1 + 1), np.arange(iy0, iy1 + 1))
    gx, gy = gx.ravel(), gy.ravel()
    half = 0.5 * cell
    cx = box[0] + (gx + 0.5) * cell
    cy = box[1] + (gy + 0.5) * cell
    proj = cx[:, None] * normals[:, 0] + cy[:, None] * normals[:, 1]  # (cells, edges)
    extent = half * (np.abs(normals[:, 0]) + np.abs(normals[:, 1]))
    cand = (proj - extent - grow <= emax).all(axis=1)
    slack = 1e-9 * (1.0 + np.abs(emax))
    inside = (proj + extent <= emax - slack).all(axis=1)
    idx = (gy * nx + gx).astype(np.int64)
    best_edge = np.argmax(proj - emax, axis=1).astype(np.int64)
    return idx[cand], idx[inside], best_edge[cand]


def _csr(
    n_cells: int, cells: np.ndarray, items: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """CSR lists of ``items`` per cell, and the order that sorted the pairs (for side arrays)."""
    order = np.lexsort((items, cells))
    cells, items = cells[order], items[order]
    start = np.zeros(n_cells + 1, dtype=np.int64)
    np.add.at(start, cells + 1, 1)
    return np.cumsum(start), items.astype(np.int64), order


def compile_map(
    sc: Scenario, margin_m: float, cell_m: float | None = None, sweep: bool = True
) -> MapArrays:
    """Compile the geometry layers of ``sc`` (see module docstring). ``margin_m`` grows the cells'
    reach so the lists stay complete under the kernels' conservative margin; ``sweep`` grows it
    by ``sweep_reach_m`` (half the longest step at the speed limit, at least half a cell), so a
    cell's list also holds every part the footprint can touch on a step of chord at most
    ``2 * sweep_reach_m`` whose chord midpoint is in the cell (the swept-footprint check)."""
    length, width = sc.footprint
    radius = 0.5 * math.hypot(length, width)  # footprint circumradius [m]
    nav = sc.navigable
    xmin, ymin, xmax, ymax = sc.bounds
    if not nav.is_empty:
        b = nav.bounds
        xmin, ymin, xmax, ymax = min(xmin, b[0]), min(ymin, b[1]), max(xmax, b[2]), max(ymax, b[3])
    pad = 2 * radius + 1.0
    box = np.array([xmin - pad, ymin - pad, xmax + pad, ymax + pad])
    w, h = box[2] - box[0], box[3] - box[1]
    auto = cell_m is None
    if cell_m is None:
        cell_m = max(radius, math.sqrt(w * h / _MAX_CELLS))
    nx, ny = math.ceil(w / cell_m), math.ceil(h / cell_m)
    lane_cell = cell_m  # (the map's cell before any refinement below)

    layers = [
        (LAYER_OFFROAD, _polys(shapely.box(*box).difference(nav))),
        (LAYER_COLLISION, list(sc.obstacles)),
        (LAYER_RESTRICTED, list(sc.restricted)),
    ]
    rings, ring_layer = [], []
    for layer, polys in layers:
        for p in polys:
            for r in convex_parts(p):
                rings.append(r)
                ring_layer.append(layer)
    n_parts = len(rings)
    sizes = np.array([len(r) for r in rings], dtype=np.int64)
    vstart = np.r_[0, np.cumsum(sizes)].astype(np.int64)
    verts = np.concatenate(rings) if rings else np.zeros((0, 2))
    normals = np.zeros_like(verts)
    emin = np.zeros(len(verts))
    emax = np.zeros(len(verts))
    circle = np.zeros((n_parts, 3))
    for i, r in enumerate(rings):
        e = np.roll(r, -1, axis=0) - r
        n = np.c_[e[:, 1], -e[:, 0]] / np.linalg.norm(e, axis=1)[:, None]
        proj = r @ n.T  # (n_vertices, n_edges)
        sl = slice(vstart[i], vstart[i + 1])
        normals[sl], emin[sl], emax[sl] = n, proj.min(axis=0), proj.max(axis=0)
        c = 0.5 * (r.min(axis=0) + r.max(axis=0))
        circle[i] = (c[0], c[1], np.linalg.norm(r - c, axis=1).max())

    # Half the longest step the speed limit allows (or half a cell): then the cell of a step's
    # chord midpoint lists every part that step's swept footprint can touch.
    step_m = sc.limits.max_speed_mps * sc.dt_s * (1.0 + 1e-6)
    reach = max(0.5 * cell_m, 0.5 * step_m) if sweep else 0.0
    grow = radius + reach + 10 * margin_m + 1e-9 * max(w, h)
    parts = (rings, ring_layer, vstart, verts, normals, emin, emax)
    lists = _cell_lists(parts, box, cell_m, nx, ny, grow, margin_m)
    start, axis = lists[0], lists[3]
    cell_of = np.repeat(np.arange(nx * ny), np.diff(start))
    n_groups = np.bincount(cell_of, weights=axis[:, 7] > 0, minlength=nx * ny)
    listed = np.diff(start) > 0
    if (
        auto
        and listed.any()
        and n_groups[listed].mean() >= _REFINE_GROUPS
        and 4 * nx * ny <= _MAX_CELLS
    ):
        # Cells list many groups (kerbs all along a road): halve the cell, which shortens the
        # lists that the per-step proof reads. The fine grid nests in the coarse one exactly
        # (half the side, the same origin, twice the counts: a point's coarse cell is its fine
        # cell's parent, float for float), and the "full" flags are the coarse cell's, so every
        # verdict, first step and fast-path reason bit stays what the coarse grid gives; the
        # reach (sub-step chords, the lists' growth) stays that of the coarse cell too.
        full = lists[2]
        cell_m, nx, ny = 0.5 * cell_m, 2 * nx, 2 * ny
        lists = _cell_lists(parts, box, cell_m, nx, ny, grow, margin_m)
        q = np.arange(nx * ny)
        lists = (*lists[:2], full[(q // nx) // 2 * (nx // 2) + (q % nx) // 2], *lists[3:])
    start, cell_items, full, axis, bit = lists
    return MapArrays(
        box=box,
        cell_m=float(cell_m),
        nx=nx,
        ny=ny,
        part_layer=np.asarray(ring_layer, dtype=np.int64),
        part_vstart=vstart,
        part_circle=circle,
        verts=verts,
        normals=normals,
        emin=emin,
        emax=emax,
        cell_start=start,
        cell_items=cell_items,
        cell_full=full,
        cell_axis=axis,
        cell_bit=bit,
        sweep_reach_m=float(reach),
        lane_cell_m=float(lane_cell),
    )


def _cell_lists(parts, box, cell_m, nx, ny, grow, margin_m):
    """The cell lists of a grid (see module docstring): ``(cell_start, cell_items, cell_full,
    cell_axis, cell_bit)`` as ``MapArrays`` holds them (items grouped, ``group_cell_items``)."""
    rings, ring_layer, vstart, verts, normals, emin, emax = parts
    n_cells = nx * ny
    cells_l, items_l, edges_l = [], [], []
    full = np.zeros(n_cells, dtype=np.int64)
    for i, r in enumerate(rings):
        sl = slice(vstart[i], vstart[i + 1])
        cand, inside, edge = _part_cells(r, normals[sl], emax[sl], box, cell_m, nx, ny, grow)
        cells_l.append(cand)
        items_l.append(np.full(len(cand), i, dtype=np.int64))
        edges_l.append(edge + vstart[i])
        full[inside] |= 1 << ring_layer[i]
    empty = np.zeros(0, dtype=np.int64)
    cells = np.concatenate(cells_l) if cells_l else empty
    items = np.concatenate(items_l) if items_l else empty
    edges = np.concatenate(edges_l) if edges_l else empty
    start, cell_items, order = _csr(n_cells, cells, items)
    axis = np.c_[normals[edges], emax[edges] + margin_m, emin[edges] - margin_m][order]
    bit = (1 << (5 + np.asarray(ring_layer, dtype=np.int64)[items]))[order]
    perm, group = group_cell_items(start, cell_items, axis, bit, vstart, verts, margin_m)
    axis = np.ascontiguousarray(np.c_[axis[perm], group])
    return start, cell_items[perm], full, axis, bit[perm]


@njit(cache=True)
def group_cell_items(start, items, axis, bit, vstart, verts, margin_m, tol_m=_GROUP_TOL_M):
    """Groups of each cell's items for the kernels' swept-footprint proof: ``(perm, group)``.

    Within a cell, in list order, an item not yet in a group leads one; it takes every later item
    of the same layer whose part lies within ``tol_m`` beyond the leader's edge line (e.g. the
    triangles along one kerb). The group's half-plane is the leader's edge normal with offset
    ``d`` = the largest projection of any member's vertex plus ``margin_m``, so every member part
    lies in ``{p . n <= d - margin_m}``: a hull beyond it touches none of them. ``perm`` reorders
    the items so each group's members follow its leader; leaders keep the list order, so the
    items of a cell stay sorted by layer (the fast path then finds the same first hit).
    ``group (N, 4)``: on a leader normal x, y, ``d`` [m], the group size; zeros elsewhere."""
    n = len(items)
    perm = np.empty(n, dtype=np.int64)
    group = np.zeros((n, 4))
    taken = np.zeros(n, dtype=np.bool_)
    pos = 0
    for q in range(len(start) - 1):
        j1 = start[q + 1]
        for i in range(start[q], j1):
            if taken[i]:
                continue
            gx, gy = axis[i, 0], axis[i, 1]
            p = items[i]
            d = -np.inf
            for e in range(vstart[p], vstart[p + 1]):
                d = max(d, verts[e, 0] * gx + verts[e, 1] * gy)
            base = d
            lead = pos
            perm[pos] = i
            pos += 1
            for k in range(i + 1, j1):
                if taken[k] or bit[k] != bit[i]:
                    continue
                pk = items[k]
                s = -np.inf
                for e in range(vstart[pk], vstart[pk + 1]):
                    s = max(s, verts[e, 0] * gx + verts[e, 1] * gy)
                if s <= base + tol_m:
                    taken[k] = True
                    perm[pos] = k
                    pos += 1
                    d = max(d, s)
            group[lead, 0], group[lead, 1], group[lead, 2] = gx, gy, d + margin_m
            group[lead, 3] = pos - lead
    return perm, group


@dataclass(frozen=True)
class _Grid:
    box: np.ndarray
    cell_m: float
    nx: int
    ny: int


def _lane_grid(seg_a, seg_b, hw, seg_lane, grid: MapArrays) -> _Grid:
    """A grid over the lanes (within the map's box) with cells of a quarter of the narrowest lane
    width (at most the map's cell, at most ``_MAX_CELLS`` cells)."""
    if len(seg_a) == 0:
        return _Grid(grid.box, grid.lane_cell_m or grid.cell_m, 1, 1)
    r = hw[seg_lane][:, None] + 1e-6
    lo = np.maximum(np.minimum(seg_a, seg_b) - r, grid.box[:2]).min(axis=0)
    hi = np.minimum(np.maximum(seg_a, seg_b) + r, grid.box[2:]).max(axis=0)
    box = np.r_[lo, np.maximum(hi, lo + 1e-3)]
    w, h = box[2] - box[0], box[3] - box[1]
    cell = min(grid.lane_cell_m or grid.cell_m, 0.25 * hw.min())
    cell = max(cell, math.sqrt(w * h / _MAX_CELLS), 1e-3)
    return _Grid(box, float(cell), math.ceil(w / cell), math.ceil(h / cell))


def compile_lanes(lanes: Sequence[Lane], grid: MapArrays) -> LaneArrays:
    """Lane segments and, per cell of their grid, the segments whose capsule reaches that cell."""
    a, b, lane_of, flags = [], [], [], []
    halfw, direction, channel, speed = [], [], [], []
    for li, lane in enumerate(lanes):
        pts = lane.centerline
        seg = np.flatnonzero(np.linalg.norm(np.diff(pts, axis=0), axis=1) > 1e-12)
        for j, si in enumerate(seg):
            a.append(pts[si])
            b.append(pts[si + 1])
            lane_of.append(li)
            flags.append((1 if j == 0 else 0) | (2 if j == len(seg) - 1 else 0))
        halfw.append(0.5 * lane.width_m)
        # A junction lane has no direction for the wrong-way rule (crossing lanes overlap there).
        direction.append(
            0 if lane.junction else {"forward": 1, "backward": -1}.get(lane.direction, 0)
        )
        channel.append(1 if lane.kind == "channel" else 0)
        speed.append(lane.speed_limit_mps if lane.speed_limit_mps else np.inf)
    seg_a = np.asarray(a, dtype=float).reshape(-1, 2)
    seg_b = np.asarray(b, dtype=float).reshape(-1, 2)
    seg_lane = np.asarray(lane_of, dtype=np.int64)
    hw = np.asarray(halfw, dtype=float)
    grid = _lane_grid(seg_a, seg_b, hw, seg_lane, grid)
    cells_l, items_l = [], []
    cell = grid.cell_m
    for s in range(len(seg_a)):
        r = hw[seg_lane[s]] + 1e-9
        lo = np.minimum(seg_a[s], seg_b[s]) - r
        hi = np.maximum(seg_a[s], seg_b[s]) + r
        ix0, iy0 = np.floor((lo - grid.box[:2]) / cell).astype(int)
        ix1, iy1 = np.floor((hi - grid.box[:2]) / cell).astype(int)
        ix0, ix1 = max(ix0, 0), min(ix1, grid.nx - 1)
        iy0, iy1 = max(iy0, 0), min(iy1, grid.ny - 1)
        if ix0 > ix1 or iy0 > iy1:
            continue
        gx, gy = np.meshgrid(np.arange(ix0, ix1 + 1), np.arange(iy0, iy1 + 1))
        cs = (gy * grid.nx + gx).ravel()
        cells_l.append(cs)
        items_l.append(np.full(len(cs), s))
    cells = np.concatenate(cells_l) if cells_l else np.zeros(0, dtype=np.int64)
    items = np.concatenate(items_l) if items_l else np.zeros(0, dtype=np.int64)
    start, cell_items, _ = _csr(grid.nx * grid.ny, cells.astype(np.int64), items.astype(np.int64))
    flags_a = np.asarray(flags, dtype=np.int64)
    simple, in_start, in_items, multi_start, multi_items, partial = _lane_cells(
        grid, start, cell_items, seg_a, seg_b, seg_lane, flags_a, hw
    )
    lane_dir = np.asarray(direction, dtype=np.int64)
    lane_channel = np.asarray(channel, dtype=np.int64)
    lane_speed = np.asarray(speed, dtype=float)
    n_cells = grid.nx * grid.ny
    # The cells a lane region covers only partly (kerb and lane borders: a sixth of T5's
    # all-feasible waypoints), split into LANE_SUB x LANE_SUB sub-cells classified the same way
    # from the cell's candidate segments: most sub-cells are wholly inside or outside each lane,
    # and their rows spare the kernel the list loops there.
    par = np.flatnonzero(partial)
    kk = LANE_SUB * LANE_SUB
    n_sub = len(par) * kk
    cnt = np.repeat(np.diff(start)[par], kk)  # candidates of each sub-cell: its parent's
    sub_of = np.repeat(np.arange(n_sub), cnt)  # per candidate item: its sub-cell
    first_item = np.repeat(np.cumsum(cnt) - cnt, cnt)
    parent = par[sub_of // kk]
    sub_items = cell_items[start[parent] + np.arange(len(sub_of)) - first_item]
    s = sub_of % kk
    sub_m = grid.cell_m / LANE_SUB
    sx0 = grid.box[0] + (parent % grid.nx * LANE_SUB + s % LANE_SUB) * sub_m
    sy0 = grid.box[1] + (parent // grid.nx * LANE_SUB + s // LANE_SUB) * sub_m
    s_simple, s_in_start, s_in_items, s_multi_start, s_multi_items, _ = _classify_cells(
        n_sub, sub_of, sx0, sy0, sub_m, _lane_grid_slack(grid), sub_items, seg_a, seg_b, seg_lane,
        flags_a, hw, 1e-6,
    )  # fmt: skip
    # Simple cells and those only a lane's several segments make general: their containing
    # segments (a cell is in at most one of the two lists); the sub-cells after the cells.
    n_all = n_cells + n_sub
    cells2 = np.r_[np.repeat(np.arange(n_cells), np.diff(in_start)),
                   np.repeat(np.arange(n_cells), np.diff(multi_start)),
                   n_cells + np.repeat(np.arange(n_sub), np.diff(s_in_start)),
                   n_cells + np.repeat(np.arange(n_sub), np.diff(s_multi_start))]  # fmt: skip
    c_start, c_items, _ = _csr(
        n_all, cells2.astype(np.int64), np.r_[in_items, multi_items, s_in_items, s_multi_items]
    )
    multi = np.r_[np.diff(multi_start) > 0, np.diff(s_multi_start) > 0]
    table, row_id = _lane_rows(np.r_[simple, s_simple], multi, c_start, c_items, seg_a, seg_b,
                               seg_lane, lane_dir, lane_channel, lane_speed)  # fmt: skip
    # Keep the sub-cells of the cells where some sub-cell has a row (not where channel lanes or
    # several directed segments leave every one to the lists); such a cell's id is -(the index
    # of its first sub-cell's id in the same array).
    blocks = row_id[n_cells:].reshape(len(par), kk)
    useful = (table[blocks, 0] != 0.0).any(axis=1)
    row_id = np.r_[row_id[:n_cells], blocks[useful].ravel()].astype(np.int32)
    row_id[par[useful]] = -(n_cells + kk * np.arange(int(useful.sum()))).astype(np.int32)
    return LaneArrays(
        seg_a=seg_a,
        seg_b=seg_b,
        seg_lane=seg_lane,
        seg_flags=flags_a,
        box=grid.box,
        cell_m=grid.cell_m,
        nx=grid.nx,
        ny=grid.ny,
        lane_halfw=hw,
        lane_dir=lane_dir,
        lane_channel=lane_channel,
        lane_speed=lane_speed,
        cell_start=start,
        cell_items=cell_items,
        cell_simple=simple,
        in_start=in_start,
        in_items=in_items,
        cell_row_id=row_id,
        row_table=table,
    )


def _lane_cells(grid, start, items, seg_a, seg_b, seg_lane, flags, hw, slack=1e-6):
    """Cells where lane membership is the same for every point: each listed segment's lane region
    (within the half width, not beyond a flat end cap) either surely contains the whole cell
    (its four corners ``slack`` [m] inside: the region is convex) or surely misses it (the
    centre farther than the half diagonal plus ``slack`` outside), and no lane surely contains
    it through two segments (then the nearest one, found per point, gives the direction).

    Returns ``cell_simple (nx*ny,)``, the CSR lists of the segments that contain each simple
    cell, the same for the cells general only because a lane contains them through several
    segments, and ``partial (nx*ny,)`` bool: the cells some lane region partly covers. Far above
    rounding, the slack makes the kernels' per-point test agree on these cells."""
    n_cells = grid.nx * grid.ny
    cell_of = np.repeat(np.arange(n_cells), np.diff(start))
    if len(items) == 0:
        z = np.zeros(n_cells + 1, dtype=np.int64)
        return np.zeros(n_cells, dtype=np.int64), z, items, z, items, np.zeros(n_cells, bool)
    c = grid.cell_m
    ix, iy = cell_of % grid.nx, cell_of // grid.nx
    x0, y0 = grid.box[0] + ix * c, grid.box[1] + iy * c
    return _classify_cells(n_cells, cell_of, x0, y0, c, _lane_grid_slack(grid), items, seg_a,
                           seg_b, seg_lane, flags, hw, slack)  # fmt: skip


def _lane_grid_slack(grid) -> float:
    """How far [m] the kernels' cell (or sub-cell) of a point may be off by rounding, far above
    it: every cell is classified grown by this much."""
    return 1e-9 * (1.0 + float(np.abs(grid.box).max()))


def _classify_cells(n_cells, cell_of, x0, y0, c, g, items, seg_a, seg_b, seg_lane, flags, hw,
                    slack):  # fmt: skip
    """:func:`_lane_cells` for ``n_cells`` square cells of side ``c`` [m], given per candidate
    item (segment ``items[i]`` of cell ``cell_of[i]``) its cell's lower left corner ``x0, y0``
    [m]; ``g`` [m] grows every cell (a point's computed cell may be off by rounding)."""
    a, e = seg_a[items], seg_b[items] - seg_a[items]
    ee = (e * e).sum(axis=1)
    length = np.sqrt(ee)
    w = hw[seg_lane[items]]
    f = flags[items]

    def probe(px, py):  # the kernel's projection and squared distance, vectorised
        t = ((px - a[:, 0]) * e[:, 0] + (py - a[:, 1]) * e[:, 1]) / ee
        tc = np.clip(t, 0.0, 1.0)
        dx, dy = a[:, 0] + tc * e[:, 0] - px, a[:, 1] + tc * e[:, 1] - py
        return t, dx * dx + dy * dy

    inside = np.ones(len(items), dtype=bool)
    for cx in (x0 - g, x0 + c + g):
        for cy in (y0 - g, y0 + c + g):
            t, d2 = probe(cx, cy)
            ok = d2 <= np.maximum(w - slack, 0.0) ** 2
            ok &= ~((f & 1) != 0) | (t * length >= slack)
            ok &= ~((f & 2) != 0) | ((1.0 - t) * length >= slack)
            inside &= ok & (w > slack)
    half_diag = 0.5 * math.sqrt(2.0) * c + g
    t, d2 = probe(x0 + 0.5 * c, y0 + 0.5 * c)
    out = np.sqrt(d2) - half_diag > w + slack
    out |= ((f & 1) != 0) & (t * length < -half_diag - slack)
    out |= ((f & 2) != 0) & ((t - 1.0) * length > half_diag + slack)
    partial = np.zeros(n_cells, dtype=bool)
    partial[cell_of[~inside & ~out]] = True
    general = partial.copy()
    key = cell_of[inside] * (len(hw) + 1) + seg_lane[items[inside]]
    uniq, count = np.unique(key, return_counts=True)
    general[uniq[count > 1] // (len(hw) + 1)] = True
    simple = ~general
    keep = inside & simple[cell_of]
    in_start, in_items, _ = _csr(n_cells, cell_of[keep].astype(np.int64), items[keep])
    # Cells general only because a lane contains them through several segments (e.g. along a
    # curve): the segments that contain all of them (for ``_lane_rows``).
    keep = inside & (general & ~partial)[cell_of]
    multi_start, multi_items, _ = _csr(n_cells, cell_of[keep].astype(np.int64), items[keep])
    return simple.astype(np.int64), in_start, in_items, multi_start, multi_items, partial


def _lane_rows(simple, multi, c_start, c_items, seg_a, seg_b, seg_lane, lane_dir, lane_channel,
               lane_speed) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """Per lane cell, what its lanes decide for every point of the cell, so that the kernel reads
    one row instead of the cell's list and each segment's properties: ``(table (R, 10), row_id
    (n_cells,) int32)``, the distinct rows ``kind, vlim, nd, d1x, d1y, d2x, d2y, pair, d0x, d0y``
    and each cell's index into them.

    ``c_start, c_items``: per cell, the segments that contain every point of it (the simple
    cells' lists, and those of the ``multi`` cells: general only because one lane contains them
    through several segments). ``kind`` 1: such a cell without channel segments and with at most
    two directed segments, or three of which two are one lane's; ``vlim`` the largest speed
    limit of its segments' lanes (-1 if none, inf if one has none, as the kernel's list loop
    gives), ``nd`` the number of directed segments and ``d1``, ``d2`` their vectors (``seg_b -
    seg_a``, as the kernel computes them) times the lane's direction (+-1, so ``h . d`` is
    exactly the kernel's ``along * direction``; ``d2 = d1`` if only one). ``pair`` 1: both are
    segments of one lane, whose direction at a point is that of the nearer one; where ``h . d1``
    and ``h . d2`` have the same sign either gives the verdict, otherwise the kernel reads the
    lists. ``nd`` 3: ``d1``, ``d2`` are such a pair and ``d0`` the third, another lane's segment
    (a heading that agrees with it agrees with a lane whichever of the pair is nearer).
    ``kind`` 0 (an all-zero row): any other cell; the kernel reads its lists as before."""
    n_cells = len(simple)
    row = np.zeros((n_cells, 10))
    cell_of = np.repeat(np.arange(n_cells), np.diff(c_start))
    lane = seg_lane[c_items]
    dirl = lane_dir[lane]
    directed = dirl != 0
    chan = np.zeros(n_cells, dtype=np.int64)
    np.add.at(chan, cell_of, lane_channel[lane])
    nd = np.zeros(n_cells, dtype=np.int64)
    np.add.at(nd, cell_of, directed.astype(np.int64))
    vlim = np.full(n_cells, -1.0)
    np.maximum.at(vlim, cell_of, lane_speed[lane])
    usable = ((simple != 0) | multi) & (chan == 0)
    d = (seg_b[c_items] - seg_a[c_items]) * dirl[:, None].astype(float)
    di = np.flatnonzero(directed)  # list order within each cell (CSR)
    dc = cell_of[di]
    rank = np.arange(len(di)) - np.searchsorted(dc, dc)  # index among its cell's directed ones
    s = np.full((n_cells, 3), -1, dtype=np.int64)  # a cell's first three directed items
    s[dc[rank < 3], rank[rank < 3]] = di[rank < 3]
    # Three directed segments: usable where exactly two are one lane's (the pair: d1, d2).
    three = usable & (nd == 3)
    c3 = np.flatnonzero(three)
    l3 = lane[s[c3]]  # (n3, 3)
    p01, p02, p12 = l3[:, 0] == l3[:, 1], l3[:, 0] == l3[:, 2], l3[:, 1] == l3[:, 2]
    ok3 = (p01 ^ p02 ^ p12) & ~(p01 & p02)  # exactly one equal pair
    single = np.where(p12, 0, np.where(p02, 1, 2))
    order = np.where(single[:, None] == 0, [1, 2, 0], np.where(single[:, None] == 1, [0, 2, 1],
                                                                [0, 1, 2]))  # fmt: skip
    s[c3] = np.take_along_axis(s[c3], order, axis=1)  # pair first, the single last
    three[c3[~ok3]] = False
    fast = usable & ((nd <= 2) | three)
    has1, has2 = s[:, 0] >= 0, s[:, 1] >= 0
    row[:, 0], row[:, 1], row[:, 2] = 1.0, vlim, nd
    row[has1, 3:5] = d[s[has1, 0]]
    row[has1, 5:7] = d[s[has1, 0]]
    row[has2, 5:7] = d[s[has2, 1]]
    # A pair: the second directed segment's lane is the first one's.
    row[has2, 7] = (lane[s[has2, 1]] == lane[s[has2, 0]]).astype(float)
    row[:, 8:10] = np.nan  # no third: the kernel's h . d0 >= 0 is then false
    row[three, 8:10] = d[s[three, 2]]
    row[~fast] = 0.0
    # Distinct rows: a fast row is a function of its cell's directed segments (in the order
    # above), its count of them and its vlim, so an integer key of those finds them (np.unique
    # over whole rows costs about a second on a 250,000-cell grid).
    n_seg = len(seg_a) + 1
    s[~three, 2] = -1
    sid = np.where(s >= 0, c_items[np.maximum(s, 0)], -1) if len(c_items) else s
    _, v_rank = np.unique(vlim, return_inverse=True)
    key = v_rank.reshape(-1).astype(np.int64)
    for j in range(3):
        key = key * n_seg + sid[:, j] + 1
    key = key * 4 + np.minimum(nd, 3)
    key = np.where(fast, key + 1, 0)  # 0: every other cell, an all-zero row
    _, pick, row_id = np.unique(key, return_index=True, return_inverse=True)
    return np.ascontiguousarray(row[pick]), row_id.reshape(-1).astype(np.int32)
