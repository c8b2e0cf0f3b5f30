"""The scenario file format: pydantic models validated once at the boundary.

A scenario file is YAML. Coordinates are metres in the map frame (x east, y north); headings in the
file are degrees counter-clockwise from +x (``heading_deg``), converted to radians inside.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

Point = tuple[float, float]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class PolygonSpec(_Model):
    """A polygon: an exterior ring and optional holes, each a list of ``[x, y]`` [m]."""

    kind: Literal["polygon"] = "polygon"
    exterior: list[Point] = Field(min_length=3)
    holes: list[list[Point]] = Field(default_factory=list)
    name: str = ""


class CircleSpec(_Model):
    """A disc (e.g. a fountain) [m]. Compiled to a 32-gon: circumscribed for obstacles and restricted
    zones, inscribed for navigable areas, so the polygon is always the conservative side of the disc."""

    kind: Literal["circle"]
    center: Point
    radius_m: float = Field(gt=0)
    name: str = ""


class RectSpec(_Model):
    """A rotated rectangle (e.g. a building): centre, length along heading, width across [m]."""

    kind: Literal["rect"]
    center: Point
    length_m: float = Field(gt=0)
    width_m: float = Field(gt=0)
    heading_deg: float = 0.0
    name: str = ""


Shape = Annotated[PolygonSpec | CircleSpec | RectSpec, Field(discriminator="kind")]


class LaneSpec(_Model):
    """A lane (road) or channel (water): a centre line with width and travel direction.

    ``direction``: ``forward`` means travel along the centre line's point order, ``backward``
    against it, ``both`` either way (a two-way channel: then Rule 9 says keep to starboard).
    """

    id: str
    centerline: list[Point] = Field(min_length=2)
    width_m: float = Field(gt=0)
    direction: Literal["forward", "backward", "both"] = "forward"
    kind: Literal["lane", "channel"] = "lane"
    speed_limit_mps: float | None = Field(default=None, gt=0)


class BackgroundSpec(_Model):
    """A background raster (satellite image, chart) drawn under the map layers: the paper's env."""

    image: str
    extent: tuple[float, float, float, float]  # xmin, xmax, ymin, ymax [m]


class MapSpec(_Model):
    bounds: tuple[float, float, float, float]  # xmin, ymin, xmax, ymax [m]
    navigable: list[Shape] = Field(default_factory=list)
    obstacles: list[Shape] = Field(default_factory=list)
    restricted: list[Shape] = Field(default_factory=list)
    lanes: list[LaneSpec] = Field(default_factory=list)
    geojson: str | None = None  # optional FeatureCollection file; features carry a `layer` property
    background: BackgroundSpec | None = None

    @field_validator("bounds")
    @classmethod
    def _bounds_ordered(cls, v: tuple[float, float, float, float]):
        if not (v[0] < v[2] and v[1] < v[3]):
            raise ValueError(
                "bounds must be [xmin, ymin, xmax, ymax] with xmin < xmax and ymin < ymax"
            )
        return v


class LimitsSpec(_Model):
    """Kinematic limits of an agent."""

    max_speed_mps: float = Field(gt=0)
    min_speed_mps: float = Field(default=0.0, ge=0)
    max_accel_mps2: float = Field(gt=0)
    max_decel_mps2: float | None = Field(default=None, gt=0)  # defaults to max_accel_mps2
    min_turn_radius_m: float = Field(gt=0)
    max_yaw_rate_radps: float | None = Field(default=None, gt=0)  # defaults to vmax / rmin

    @model_validator(mode="after")
    def _speeds(self):
        if self.min_speed_mps >= self.max_speed_mps:
            raise ValueError("min_speed_mps must be below max_speed_mps")
        return self


class FootprintSpec(_Model):
    length_m: float = Field(gt=0)
    width_m: float = Field(gt=0)


class StateSpec(_Model):
    x: float
    y: float
    heading_deg: float
    speed_mps: float = Field(ge=0)


class BehaviourSpec(_Model):
    """One target behaviour the simulator can sample; ``params`` are the policy's own."""

    name: str
    weight: float = Field(gt=0)
    rare: bool = False
    params: dict[str, Any] = Field(default_factory=dict)


class TargetSpec(_Model):
    limits: LimitsSpec
    footprint: FootprintSpec
    initial: StateSpec
    initial_jitter: StateSpec | None = None  # per-seed uniform jitter half-widths (same units)
    behaviours: list[BehaviourSpec] = Field(min_length=1)


class ObserverPlanSpec(_Model):
    """The observer's known plan: a polyline followed at a constant speed from t = 0."""

    waypoints: list[Point] = Field(min_length=2)
    speed_mps: float = Field(gt=0)


class ObserverSpec(_Model):
    footprint: FootprintSpec
    plan: ObserverPlanSpec


RuleId = Literal[
    "colreg.r9",
    "colreg.r13",
    "colreg.r14",
    "colreg.r15",
    "colreg.r17",
    "road.wrong_way",
    "road.oncoming_lane",
    "sep.observer",
]


class RuleSpec(_Model):
    id: RuleId
    params: dict[str, float] = Field(default_factory=dict)
    text: str = ""  # the rule as plain text, for prompts and the critic's constraint embedding


class ObservationSpec(_Model):
    """When and how well the observer sees the target."""

    first_time_s: float = Field(default=0.0, ge=0)
    min_interval_s: float = Field(gt=0)
    max_interval_s: float = Field(gt=0)
    position_sigma_m: float = Field(ge=0)
    dropout_prob: float = Field(default=0.0, ge=0, lt=1)
    n_updates: int = Field(default=5, ge=1)
    gate_sigmas: float = Field(
        default=3.0, gt=0
    )  # consistency gate: |p - z| <= gate_sigmas * sigma

    @model_validator(mode="after")
    def _interval(self):
        if self.min_interval_s > self.max_interval_s:
            raise ValueError("min_interval_s must not exceed max_interval_s")
        return self


class LatticeSpec(_Model):
    """The control lattice that enumerates Gamma* (see docs/protocol.md)."""

    segments: int = Field(default=5, ge=1)
    accel_levels: list[float] = Field(default_factory=lambda: [-1.0, 0.0, 1.0])  # x max accel
    curvature_levels: list[float] = Field(
        default_factory=lambda: [-1.0, -0.5, 0.0, 0.5, 1.0]
    )  # x 1 / min turn radius
    heading_samples: int = Field(
        default=3, ge=1
    )  # initial-state samples across heading uncertainty
    speed_samples: int = Field(default=3, ge=1)
    dedup_cell_m: float = Field(default=1.0, gt=0)
    dedup_heading_deg: float = Field(default=10.0, gt=0)
    dedup_speed_mps: float = Field(default=0.5, gt=0)


class EvaluationSpec(_Model):
    epsilon_m: float = Field(gt=0)
    n_hypotheses: int = Field(default=64, ge=1)  # output budget N per update
    max_calls: int = Field(default=12, ge=1)  # generator-call budget per update
    lattice: LatticeSpec = Field(default_factory=LatticeSpec)


class ScenarioSpec(_Model):
    id: str
    domain: Literal["marine", "road"]
    summary: str
    description: str = ""
    dt_s: float = Field(gt=0)
    horizon_s: float = Field(gt=0)
    map: MapSpec
    target: TargetSpec
    observer: ObserverSpec
    rules: list[RuleSpec] = Field(default_factory=list)
    observation: ObservationSpec
    evaluation: EvaluationSpec

    @model_validator(mode="after")
    def _grid(self):
        steps = self.horizon_s / self.dt_s
        if abs(steps - round(steps)) > 1e-6 or round(steps) < 1:
            raise ValueError(
                f"horizon_s ({self.horizon_s}) must be a positive whole multiple of dt_s ({self.dt_s})"
            )
        return self
