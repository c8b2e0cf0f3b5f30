"""Map rasters for the critic: signed distances, navigable mask and a travel-direction field.

One global raster per scenario, over its bounds, computed once with vectorised shapely queries and
kept in the critic's own per-scenario cache (:class:`~trace_forecast.scenario.cache.SceneCache`);
the network and the loss sample it bilinearly at any point (a local target-centred raster for
the environment encoder, footprint corners for L_feas).

Channels (all float32, ``(C, H, W)``, row = y, column = x), see :data:`CHANNELS`:

* ``sdf_nav``: signed distance to the navigable boundary [m], + inside;
* ``sdf_obs`` / ``sdf_res``: signed distance to the obstacles / restricted zones [m], + outside;
* ``lane1``, ``d1c``, ``d1s``: inside a directed lane, and its unit travel direction; ``lane2``…:
  a second directed lane overlapping the first (junctions: agreeing with either is legal);
* ``chan``, ``tc``, ``ts``, ``lat``: inside a two-way channel, its centre-line tangent (point
  order) and the signed lateral offset from the centre line [m], + left of the point order.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely
from shapely.ops import unary_union

from ..scenario.cache import SceneCache

CHANNELS = (
    "sdf_nav",
    "sdf_obs",
    "sdf_res",
    "lane1",
    "d1c",
    "d1s",
    "lane2",
    "d2c",
    "d2s",
    "chan",
    "tc",
    "ts",
    "lat",
)
_FAR_M = 1e3  # signed distance used where a layer is empty
_CACHE_KEY = "critic_raster"

SCENE_CACHE = SceneCache()


@dataclass(frozen=True)
class MapRaster:
    """A scenario's global raster. ``grid`` is ``(C, H, W)``; cell centres span ``extent``."""

    grid: np.ndarray
    extent: tuple[float, float, float, float]  # xmin, ymin, xmax, ymax of the cell centres [m]
    cell_m: float

    def sample(self, xy: np.ndarray) -> np.ndarray:
        """Bilinear samples at points ``(..., 2)`` [m] → ``(..., C)``; clamped at the border."""
        xmin, ymin, _xmax, _ymax = self.extent
        _C, H, W = self.grid.shape
        fx = np.clip((xy[..., 0] - xmin) / self.cell_m, 0, W - 1)
        fy = np.clip((xy[..., 1] - ymin) / self.cell_m, 0, H - 1)
        x0 = np.minimum(np.floor(fx).astype(int), W - 2)
        y0 = np.minimum(np.floor(fy).astype(int), H - 2)
        ax, ay = (fx - x0)[..., None], (fy - y0)[..., None]
        g = np.moveaxis(self.grid, 0, -1)
        return (
            g[y0, x0] * (1 - ax) * (1 - ay)
            + g[y0, x0 + 1] * ax * (1 - ay)
            + g[y0 + 1, x0] * (1 - ax) * ay
            + g[y0 + 1, x0 + 1] * ax * ay
        )


def _signed_distance(geom, x: np.ndarray, y: np.ndarray, inside_positive: bool) -> np.ndarray:
    if geom is None or geom.is_empty:
        return np.full(x.shape, _FAR_M if not inside_positive else -_FAR_M)
    boundary = geom.boundary
    d = shapely.distance(boundary, shapely.points(x, y))
    inside = shapely.contains_xy(geom, x, y)
    return np.where(inside, d, -d) if inside_positive else np.where(inside, -d, d)


def _lane_fields(lanes, x: np.ndarray, y: np.ndarray) -> list[np.ndarray]:
    """Directed-lane masks and directions (two slots: where lanes overlap, either may be followed)
    and the two-way channel fields, at points ``x, y``."""
    n = x.shape
    lane1, d1c, d1s = np.zeros(n), np.zeros(n), np.zeros(n)
    lane2, d2c, d2s = np.zeros(n), np.zeros(n), np.zeros(n)
    chan, tc, ts, lat = np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n)
    pts = shapely.points(x, y)
    for ln in lanes:
        line = shapely.LineString(ln.centerline)
        inside = shapely.contains_xy(ln.polygon, x, y)
        if not inside.any():
            continue
        idx = np.flatnonzero(inside)
        s = shapely.line_locate_point(line, pts[idx])
        # Tangent from the centre line around the projection (finite difference, 0.5 m each side).
        p0 = shapely.get_coordinates(shapely.line_interpolate_point(line, np.maximum(s - 0.5, 0)))
        p1 = shapely.get_coordinates(
            shapely.line_interpolate_point(line, np.minimum(s + 0.5, line.length))
        )
        t = p1 - p0
        t /= np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-9)
        foot = shapely.get_coordinates(shapely.line_interpolate_point(line, s))
        rel = np.c_[x[idx], y[idx]] - foot
        side = t[:, 0] * rel[:, 1] - t[:, 1] * rel[:, 0]  # [m], + left of the centre line's order
        if ln.direction == "both":
            chan[idx], tc[idx], ts[idx], lat[idx] = 1.0, t[:, 0], t[:, 1], side
            continue
        sign = 1.0 if ln.direction == "forward" else -1.0
        first = lane1[idx] == 0
        a, b = idx[first], idx[~first]
        lane1[a], d1c[a], d1s[a] = 1.0, sign * t[first, 0], sign * t[first, 1]
        lane2[b], d2c[b], d2s[b] = 1.0, sign * t[~first, 0], sign * t[~first, 1]
    return [lane1, d1c, d1s, lane2, d2c, d2s, chan, tc, ts, lat]


def build_raster(scenario, max_cells: int = 512) -> MapRaster:
    """Compute the global raster of ``scenario``: cells of half the footprint width (bilinear
    samples of the signed distance are then good to a few centimetres where it matters), at most
    ``max_cells`` along the longer side."""
    xmin, ymin, xmax, ymax = scenario.bounds
    cell = max(0.5 * scenario.footprint[1], max(xmax - xmin, ymax - ymin) / (max_cells - 1))
    xs = np.arange(xmin, xmax + 0.5 * cell, cell)
    ys = np.arange(ymin, ymax + 0.5 * cell, cell)
    X, Y = np.meshgrid(xs, ys)
    x, y = X.ravel(), Y.ravel()
    obs = unary_union(scenario.obstacles) if scenario.obstacles else None
    res = unary_union(scenario.restricted) if scenario.restricted else None
    chans = [
        _signed_distance(scenario.navigable, x, y, inside_positive=True),
        _signed_distance(obs, x, y, inside_positive=False),
        _signed_distance(res, x, y, inside_positive=False),
        *_lane_fields(scenario.lanes, x, y),
    ]
    grid = np.stack([c.reshape(X.shape) for c in chans]).astype(np.float32)
    return MapRaster(grid=grid, extent=(xs[0], ys[0], xs[-1], ys[-1]), cell_m=float(cell))


def scenario_raster(scenario) -> MapRaster:
    """The cached global raster of ``scenario`` (built on first use)."""
    return SCENE_CACHE.get(scenario, _CACHE_KEY, lambda: build_raster(scenario))
