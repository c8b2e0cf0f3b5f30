"""The runtime scenario: a validated spec compiled into geometry and arrays the hot paths use."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
import shapely
from shapely.geometry import Polygon
from shapely.ops import unary_union

from ..errors import ScenarioError
from .recording import Recording
from .schema import (
    CircleSpec,
    LaneSpec,
    LimitsSpec,
    PolygonSpec,
    RectSpec,
    RuleSpec,
    ScenarioSpec,
)

_CIRCLE_SIDES = 32


@dataclass(frozen=True)
class Limits:
    """Kinematic limits in SI units."""

    max_speed_mps: float
    min_speed_mps: float
    max_accel_mps2: float
    max_decel_mps2: float
    min_turn_radius_m: float
    max_yaw_rate_radps: float

    @classmethod
    def from_spec(cls, s: LimitsSpec) -> Limits:
        return cls(
            max_speed_mps=s.max_speed_mps,
            min_speed_mps=s.min_speed_mps,
            max_accel_mps2=s.max_accel_mps2,
            max_decel_mps2=s.max_decel_mps2 or s.max_accel_mps2,
            min_turn_radius_m=s.min_turn_radius_m,
            max_yaw_rate_radps=s.max_yaw_rate_radps or s.max_speed_mps / s.min_turn_radius_m,
        )

    @property
    def max_curvature_1pm(self) -> float:
        """Largest curvature [1/m] = 1 / min turn radius."""
        return 1.0 / self.min_turn_radius_m


@dataclass(frozen=True)
class Lane:
    """A lane or channel: centre line (P, 2) [m], width [m], travel direction."""

    id: str
    centerline: np.ndarray
    width_m: float
    direction: str  # forward | backward | both
    kind: str  # lane | channel
    speed_limit_mps: float | None
    junction: bool = False  # a junction lane: no wrong-way verdict inside it (LaneSpec.junction)

    @cached_property
    def polygon(self) -> Polygon:
        return shapely.LineString(self.centerline).buffer(self.width_m / 2, cap_style="flat")


def shape_to_polygon(
    shape: PolygonSpec | CircleSpec | RectSpec, *, inscribed: bool = False
) -> Polygon:
    """A layer shape as a shapely polygon [m]; circles become 32-gons (see :class:`CircleSpec`)."""
    if isinstance(shape, PolygonSpec):
        return Polygon(shape.exterior, shape.holes)
    if isinstance(shape, CircleSpec):
        # A regular n-gon with apothem r circumscribes the circle; with circumradius r it is inscribed.
        r = shape.radius_m if inscribed else shape.radius_m / math.cos(math.pi / _CIRCLE_SIDES)
        a = np.linspace(0, 2 * math.pi, _CIRCLE_SIDES, endpoint=False) + math.pi / _CIRCLE_SIDES
        return Polygon(np.c_[shape.center[0] + r * np.cos(a), shape.center[1] + r * np.sin(a)])
    h = math.radians(shape.heading_deg)
    c, s = math.cos(h), math.sin(h)
    hl, hw = shape.length_m / 2, shape.width_m / 2
    corners = np.array([[hl, hw], [-hl, hw], [-hl, -hw], [hl, -hw]])
    rot = corners @ np.array([[c, s], [-s, c]])
    return Polygon(rot + np.asarray(shape.center))


def footprint_corners(states: np.ndarray, length_m: float, width_m: float) -> np.ndarray:
    """Footprint rectangle corners for states ``(..., >=3)`` [x, y, heading] → ``(..., 4, 2)`` [m]."""
    x, y, h = states[..., 0], states[..., 1], states[..., 2]
    c, s = np.cos(h)[..., None], np.sin(h)[..., None]
    lx = np.array([1, -1, -1, 1]) * length_m / 2
    ly = np.array([1, 1, -1, -1]) * width_m / 2
    cx = x[..., None] + lx * c - ly * s
    cy = y[..., None] + lx * s + ly * c
    return np.stack([cx, cy], axis=-1)


@dataclass(frozen=True)
class ObserverPath:
    """The observer's known plan: a polyline followed at constant speed; states at any time."""

    waypoints: np.ndarray  # (P, 2) [m]
    speed_mps: float

    @cached_property
    def _cum(self) -> np.ndarray:
        seg = np.linalg.norm(np.diff(self.waypoints, axis=0), axis=1)
        return np.r_[0.0, np.cumsum(seg)]

    def states(self, t_s: np.ndarray | float) -> np.ndarray:
        """Observer state ``(..., 4)`` [x m, y m, heading rad, speed m/s] at times ``t_s`` [s].

        After the end of the polyline the observer continues straight on at the same speed.
        """
        t = np.asarray(t_s, dtype=float)
        d = t * self.speed_mps
        cum = self._cum
        idx = np.clip(np.searchsorted(cum, d, side="right") - 1, 0, len(cum) - 2)
        p0, p1 = self.waypoints[idx], self.waypoints[idx + 1]
        seg = np.maximum(cum[idx + 1] - cum[idx], 1e-12)
        u = ((d - cum[idx]) / seg)[..., None]
        pos = p0 + u * (p1 - p0)
        hd = np.arctan2(p1[..., 1] - p0[..., 1], p1[..., 0] - p0[..., 0])
        return np.concatenate([pos, hd[..., None], np.full((*t.shape, 1), self.speed_mps)], axis=-1)


@dataclass(frozen=True)
class Scenario:
    """A compiled scenario. Build with :func:`trace_forecast.make_scenario`.

    Attributes:
        spec: the validated file contents.
        source: where it came from (a path or a built-in id).
    """

    spec: ScenarioSpec
    source: str = ""
    # Imported recorded traffic (CommonRoad files, docs/real-traffic.md); None for built-in tasks.
    recording: Recording | None = field(default=None, compare=False, repr=False)
    target_id: int | None = None  # the recorded vehicle that is the target
    # The observer when it is not the spec's constant-speed plan (a recorded vehicle or ego).
    observer_path: Any = field(default=None, compare=False, repr=False)

    # --- identity -------------------------------------------------------------------------
    @property
    def id(self) -> str:
        return self.spec.id

    @property
    def domain(self) -> str:
        return self.spec.domain

    @property
    def dt_s(self) -> float:
        return self.spec.dt_s

    @property
    def horizon_s(self) -> float:
        return self.spec.horizon_s

    @property
    def n_steps(self) -> int:
        """Number of dt steps in one hypothesis; a hypothesis has ``n_steps + 1`` waypoints."""
        return round(self.spec.horizon_s / self.spec.dt_s)

    # --- agents ---------------------------------------------------------------------------
    @cached_property
    def limits(self) -> Limits:
        return Limits.from_spec(self.spec.target.limits)

    @property
    def footprint(self) -> tuple[float, float]:
        """Target footprint (length_m, width_m)."""
        f = self.spec.target.footprint
        return f.length_m, f.width_m

    @cached_property
    def observer(self) -> ObserverPath:
        if self.observer_path is not None:
            return self.observer_path
        p = self.spec.observer.plan
        return ObserverPath(np.asarray(p.waypoints, dtype=float), p.speed_mps)

    @property
    def rules(self) -> list[RuleSpec]:
        return list(self.spec.rules)

    def rule(self, rule_id: str) -> RuleSpec | None:
        return next((r for r in self.spec.rules if r.id == rule_id), None)

    # --- map ------------------------------------------------------------------------------
    @property
    def bounds(self) -> tuple[float, float, float, float]:
        return self.spec.map.bounds

    @cached_property
    def _geojson_layers(self) -> dict[str, list[Polygon]]:
        return (
            _load_geojson_layers(self.spec.map.geojson, self.source)
            if self.spec.map.geojson
            else {}
        )

    def _layer(self, name: str, inscribed: bool) -> list[Polygon]:
        shapes = getattr(self.spec.map, name)
        polys = [shape_to_polygon(s, inscribed=inscribed) for s in shapes]
        return polys + self._geojson_layers.get(name, [])

    @cached_property
    def navigable(self):
        """Where the target's footprint must stay (shapely geometry). Defaults to the bounds."""
        polys = self._layer("navigable", inscribed=True)
        if not polys:
            return shapely.box(*self.bounds)
        return unary_union(polys)

    @cached_property
    def obstacles(self) -> list[Polygon]:
        return self._layer("obstacles", inscribed=False)

    @cached_property
    def restricted(self) -> list[Polygon]:
        return self._layer("restricted", inscribed=False)

    @cached_property
    def lanes(self) -> list[Lane]:
        return [_lane(s) for s in self.spec.map.lanes]

    def describe_rules(self) -> str:
        """The rules that apply, as plain text (for prompts and the critic)."""
        lines = []
        for r in self.spec.rules:
            if not r.enabled:  # switched off (schema.RuleSpec.enabled): not a rule that applies
                continue
            params = ", ".join(f"{k}={v:g}" for k, v in r.params.items())
            lines.append(f"- {r.id}: {r.text}" + (f" ({params})" if params else ""))
        return "\n".join(lines)

    def to_dict(self) -> dict[str, Any]:
        return self.spec.model_dump(mode="json")


def _lane(s: LaneSpec) -> Lane:
    return Lane(
        id=s.id,
        centerline=np.asarray(s.centerline, dtype=float),
        width_m=s.width_m,
        direction=s.direction,
        kind=s.kind,
        speed_limit_mps=s.speed_limit_mps,
        junction=s.junction,
    )


def _load_geojson_layers(path: str, source: str) -> dict[str, list[Polygon]]:
    p = Path(path)
    if not p.is_absolute() and source and Path(source).exists():
        p = Path(source).parent / p
    try:
        data = json.loads(p.read_bytes().decode("utf-8"))
    except (OSError, ValueError, RecursionError) as e:  # JSONDecodeError, UnicodeDecodeError
        raise ScenarioError(source, "map.geojson", f"cannot read GeoJSON file {p}: {e}") from e
    feats = data.get("features") if isinstance(data, dict) else None
    if not isinstance(feats, list) or not all(isinstance(f, dict) for f in feats):
        raise ScenarioError(
            source, "map.geojson", f"{p} must be a GeoJSON FeatureCollection (a list of features)"
        )
    layers: dict[str, list[Polygon]] = {}
    for i, feat in enumerate(feats):
        props = feat.get("properties")
        layer = props.get("layer") if isinstance(props, dict) else None
        if layer not in ("navigable", "obstacles", "restricted"):
            raise ScenarioError(
                source,
                f"map.geojson.features[{i}].properties.layer",
                f"must be one of navigable, obstacles, restricted (got {layer!r})",
            )
        try:
            geom = shapely.geometry.shape(feat["geometry"])
        except Exception as e:  # shapely raises many types on malformed GeoJSON
            raise ScenarioError(
                source, f"map.geojson.features[{i}].geometry", f"not a GeoJSON geometry: {e}"
            ) from e
        parts = list(geom.geoms) if hasattr(geom, "geoms") else [geom]
        for g in parts:
            if not isinstance(g, Polygon) or not g.is_valid:
                raise ScenarioError(
                    source, f"map.geojson.features[{i}].geometry", "must be a valid (Multi)Polygon"
                )
            layers.setdefault(layer, []).append(g)
    return layers


def check_start(sc: Scenario) -> None:
    """Refuse a scenario whose target cannot start where it is placed: its footprint at the initial
    state, and at the 8 corners of the ``initial_jitter`` box (x, y, heading), must lie inside the
    navigable region and clear of every obstacle and restricted zone (otherwise Γ* is empty and
    every method scores nan). Raises :class:`ScenarioError` naming the layer and the shape."""
    t = sc.spec.target
    ini, jit = t.initial, t.initial_jitter
    base = np.array([ini.x, ini.y, math.radians(ini.heading_deg)])
    half = np.zeros(3) if jit is None else np.array([jit.x, jit.y, math.radians(jit.heading_deg)])
    signs = np.array([[sx, sy, sh] for sx in (0, -1, 1) for sy in (0, -1, 1) for sh in (0, -1, 1)])
    signs = signs[(signs == 0).all(axis=1) | (signs != 0).all(axis=1)]  # nominal + 8 corners
    states = base + signs * half
    length, width = sc.footprint
    where = sc.source or sc.id
    nav = sc.navigable.buffer(1e-6)  # the world model's contact margin is 1e-6 m
    for k, st in enumerate(states):
        fp = Polygon(footprint_corners(st, length, width))
        what = (
            "initial state"
            if k == 0
            else f"initial state jittered to x = {st[0]:g} m, y = {st[1]:g} m, heading ="
            f" {math.degrees(st[2]):g} deg"
        )
        fix = "move target.initial" if k == 0 else "move target.initial or shrink initial_jitter"
        if not nav.covers(fp):
            raise ScenarioError(
                where,
                "target.initial",
                f"the target's footprint at its {what} is not inside map.navigable; {fix}",
            )
        for layer in ("obstacles", "restricted"):
            for i, poly in enumerate(getattr(sc, layer)):
                if fp.intersects(poly):
                    raise ScenarioError(
                        where,
                        "target.initial",
                        f"the target's footprint at its {what} touches map.{layer}[{i}]; {fix}",
                    )
