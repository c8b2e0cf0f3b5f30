"""The scenario file format: pydantic models validated once at the boundary.

A scenario file is YAML. Coordinates are metres in the map frame (x east, y north); headings in the
file are degrees counter-clockwise from +x (``heading_deg``), converted to radians inside.

Validation is strict (docs/scenarios.md, "Validation"): numbers must be finite (``.nan`` and
``.inf`` are errors), a boolean is never read as a number (``dt_s: true`` is an error, not 1 s) and
a string is never read as a number or a boolean; every behaviour's policy parameters are checked
at load, whichever behaviour a seed draws; a scenario whose grid would be too large to allocate
(:data:`MAX_HORIZON_STEPS`, :data:`MAX_EPISODE_STEPS`) is refused before anything is allocated.
"""

from __future__ import annotations

import itertools
import math
from typing import Annotated, Any, Literal

from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    Strict,
    ValidationError,
    field_validator,
    model_serializer,
    model_validator,
)
from pydantic_core import PydanticCustomError

# Strict scalar types: ints are accepted as floats, but bools and strings are never coerced.
Float = Annotated[float, Strict()]
Int = Annotated[int, Strict()]
Bool = Annotated[bool, Strict()]
Str = Annotated[str, Strict()]
Point = tuple[Float, Float]

#: Most waypoint steps in one hypothesis (``horizon_s / dt_s``): Γ* and every generator hold
#: ``(B, steps + 1, 4)`` float64 arrays, so a longer grid is refused before it is allocated.
MAX_HORIZON_STEPS = 2000
#: Most steps of one simulated episode (last update time + horizon, over ``dt_s``).
MAX_EPISODE_STEPS = 200_000
#: Most measurement updates per episode.
MAX_UPDATES = 100


def _fail(field: str, msg: str) -> PydanticCustomError:
    """A model-level error naming the field below the model it ran on (``load_spec`` appends it)."""
    return PydanticCustomError("scenario_check", "{msg}", {"msg": msg, "field": field})


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class PolygonSpec(_Model):
    """A polygon: an exterior ring and optional holes, each a list of ``[x, y]`` [m]."""

    kind: Literal["polygon"] = "polygon"
    exterior: list[Point] = Field(min_length=3)
    holes: list[list[Point]] = Field(default_factory=list)
    name: Str = ""


class CircleSpec(_Model):
    """A disc (e.g. a fountain) [m]. Compiled to a 32-gon: circumscribed for obstacles and restricted
    zones, inscribed for navigable areas, so the polygon is always the conservative side of the disc."""

    kind: Literal["circle"]
    center: Point
    radius_m: Float = Field(gt=0)
    name: Str = ""


class RectSpec(_Model):
    """A rotated rectangle (e.g. a building): centre, length along heading, width across [m]."""

    kind: Literal["rect"]
    center: Point
    length_m: Float = Field(gt=0)
    width_m: Float = Field(gt=0)
    heading_deg: Float = 0.0
    name: Str = ""


Shape = Annotated[PolygonSpec | CircleSpec | RectSpec, Field(discriminator="kind")]


class LaneSpec(_Model):
    """A lane (road) or channel (water): a centre line with width and travel direction.

    ``direction``: ``forward`` means travel along the centre line's point order, ``backward``
    against it, ``both`` either way (a two-way channel: then Rule 9 says keep to starboard).
    """

    id: Str
    centerline: list[Point] = Field(min_length=2)
    width_m: Float = Field(gt=0)
    direction: Literal["forward", "backward", "both"] = "forward"
    kind: Literal["lane", "channel"] = "lane"
    speed_limit_mps: Float | None = Field(default=None, gt=0)
    # A lane of a junction box (the crossing and turning lanes of an intersection): still road,
    # and its direction still tells a route which way it runs, but lanes cross one another there,
    # so being "against" one of them is no violation (``road.wrong_way`` skips junction lanes).
    junction: bool = False

    @model_serializer(mode="wrap")
    def _drop_default_junction(self, handler: Any) -> dict[str, Any]:
        # Written only where set: a lane without it serialises (and hashes: bench variants, Γ*
        # cache keys) exactly as before the field existed.
        out = handler(self)
        if not self.junction:
            out.pop("junction", None)
        return out


class BackgroundSpec(_Model):
    """A background raster (satellite image, chart) drawn under the map layers: the paper's env."""

    image: Str
    extent: tuple[Float, Float, Float, Float]  # xmin, xmax, ymin, ymax [m]


class MapSpec(_Model):
    bounds: tuple[Float, Float, Float, Float]  # xmin, ymin, xmax, ymax [m]
    navigable: list[Shape] = Field(default_factory=list)
    obstacles: list[Shape] = Field(default_factory=list)
    restricted: list[Shape] = Field(default_factory=list)
    lanes: list[LaneSpec] = Field(default_factory=list)
    geojson: Str | None = None  # optional FeatureCollection file; features carry a `layer` property
    background: BackgroundSpec | None = None

    @field_validator("bounds")
    @classmethod
    def _bounds_ordered(cls, v: tuple[Float, Float, Float, Float]):
        if not (v[0] < v[2] and v[1] < v[3]):
            raise ValueError(
                "bounds must be [xmin, ymin, xmax, ymax] with xmin < xmax and ymin < ymax"
            )
        return v


class LimitsSpec(_Model):
    """Kinematic limits of an agent."""

    max_speed_mps: Float = Field(gt=0)
    min_speed_mps: Float = Field(default=0.0, ge=0)
    max_accel_mps2: Float = Field(gt=0)
    max_decel_mps2: Float | None = Field(default=None, gt=0)  # defaults to max_accel_mps2
    min_turn_radius_m: Float = Field(gt=0)
    max_yaw_rate_radps: Float | None = Field(default=None, gt=0)  # defaults to vmax / rmin

    @model_validator(mode="after")
    def _speeds(self):
        if self.min_speed_mps >= self.max_speed_mps:
            raise ValueError("min_speed_mps must be below max_speed_mps")
        return self


class FootprintSpec(_Model):
    length_m: Float = Field(gt=0)
    width_m: Float = Field(gt=0)


class StateSpec(_Model):
    x: Float
    y: Float
    heading_deg: Float
    speed_mps: Float = Field(ge=0)


def _increasing_times(v: list[tuple[float, float]]) -> list[tuple[float, float]]:
    if any(b[0] <= a[0] for a, b in itertools.pairwise(v)):
        raise ValueError("times must be strictly increasing, e.g. [[0, 0.5], [30, 0.4]]")
    return v


#: A piecewise-linear schedule ``[[t_s, value], ...]`` (see :mod:`trace_forecast.sim.policies`).
ScheduleSpec = Annotated[list[Point], Field(min_length=1), AfterValidator(_increasing_times)]


class PolicyParamsSpec(_Model):
    """The parameters of a behaviour's policy (``target.behaviours[i].params``); see
    :mod:`trace_forecast.sim.policies` for what each does. Validated for every behaviour at load."""

    mode: Literal["heading", "path"] | None = None  # default: path if path/lane given, else heading
    heading: ScheduleSpec | None = None  # [[t_s, deg to starboard of the initial course], ...]
    lateral: ScheduleSpec | None = None  # [[t_s, m to the left (+) / right (-)], ...]
    speed: ScheduleSpec | None = None  # [[t_s, speed_mps], ...]
    path: list[Point] | None = Field(default=None, min_length=2)
    lane: Str | None = None
    time_jitter_s: Float = Field(default=0.0, ge=0)
    accel_mps2: Float | None = Field(default=None, gt=0)
    lookahead_s: Float | None = Field(default=None, gt=0)
    lookahead_min_m: Float | None = Field(default=None, gt=0)
    heading_tau_s: Float | None = Field(default=None, gt=0)

    @model_validator(mode="after")
    def _mode(self):
        follows = self.path is not None or self.lane is not None
        if self.mode == "path" and not follows:
            raise ValueError("mode 'path' needs a 'path' ([[x, y], ...]) or a 'lane' (a lane id)")
        if self.mode == "heading" and (follows or self.lateral is not None):
            raise ValueError("mode 'heading' ignores path/lane/lateral; drop them or use 'path'")
        if self.path is not None and self.lane is not None:
            raise ValueError("give either 'path' or 'lane', not both")
        return self


def _policy_params(v: dict[str, Any]) -> dict[str, Any]:
    # Kept a plain dict (the policies read it as one); validated here so a typo in any
    # behaviour fails at load, not only for the seeds that draw that behaviour.
    try:
        PolicyParamsSpec.model_validate(v)
    except ValidationError as e:
        err = e.errors()[0]
        loc = "".join(f"[{p}]" if isinstance(p, int) else f".{p}" for p in err["loc"])
        msg = err["msg"].removeprefix("Value error, ")
        if err["type"] == "extra_forbidden":
            known = ", ".join(sorted(PolicyParamsSpec.model_fields))
            msg = f"unknown policy parameter; known: {known}"
        raise _fail(loc, msg) from None
    return v


class BehaviourSpec(_Model):
    """One target behaviour the simulator can sample; ``params`` are the policy's own
    (:class:`PolicyParamsSpec`)."""

    name: Str
    weight: Float = Field(gt=0)
    rare: Bool = False
    params: Annotated[dict[Str, Any], AfterValidator(_policy_params)] = Field(default_factory=dict)


class TargetSpec(_Model):
    limits: LimitsSpec
    footprint: FootprintSpec
    initial: StateSpec
    initial_jitter: StateSpec | None = None  # per-seed uniform jitter half-widths (same units)
    behaviours: list[BehaviourSpec] = Field(min_length=1)

    @model_validator(mode="after")
    def _initial_speed(self):
        lim, v = self.limits, self.initial.speed_mps
        if not lim.min_speed_mps <= v <= lim.max_speed_mps:
            raise _fail(
                "initial.speed_mps",
                f"initial speed {v} m/s is outside the limits [{lim.min_speed_mps},"
                f" {lim.max_speed_mps}] m/s; lower it or raise target.limits.max_speed_mps",
            )
        names = [b.name for b in self.behaviours]
        dup = next((n for i, n in enumerate(names) if n in names[:i]), None)
        if dup is not None:
            raise _fail("behaviours", f"two behaviours are called {dup!r}; give each a unique name")
        return self


class ObserverPlanSpec(_Model):
    """The observer's known plan: a polyline followed at a constant speed from t = 0."""

    waypoints: list[Point] = Field(min_length=2)
    speed_mps: Float = Field(gt=0)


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
    params: dict[Str, Float] = Field(default_factory=dict)
    text: Str = ""  # the rule as plain text, for prompts and the critic's constraint embedding
    # False switches the rule off; the one use: a marine task applies COLREG 13/14/15/17 whether
    # listed or not (docs/world.md), and ``{id: colreg.r15, enabled: false}`` opts out of one.
    enabled: Bool = True

    @model_validator(mode="after")
    def _off_has_no_params(self):
        if not self.enabled and self.params:
            raise ValueError(
                f"rule {self.id} has enabled: false and params; a switched-off rule reads no"
                " parameters: drop the params or the enabled: false"
            )
        return self


class ObservationSpec(_Model):
    """When and how well the observer sees the target."""

    first_time_s: Float = Field(default=0.0, ge=0)
    min_interval_s: Float = Field(gt=0)
    max_interval_s: Float = Field(gt=0)
    position_sigma_m: Float = Field(ge=0)
    dropout_prob: Float = Field(default=0.0, ge=0, lt=1)
    n_updates: Int = Field(default=5, ge=1)
    gate_sigmas: Float = Field(
        default=3.0, gt=0
    )  # consistency gate: |p - z| <= gate_sigmas * sigma

    @model_validator(mode="after")
    def _interval(self):
        if self.min_interval_s > self.max_interval_s:
            raise ValueError("min_interval_s must not exceed max_interval_s")
        return self


Level = Annotated[Float, Field(ge=-1.0, le=1.0)]


class LatticeSpec(_Model):
    """The control lattice that enumerates Gamma* (see docs/protocol.md)."""

    segments: Int = Field(default=5, ge=1)
    # Levels are fractions of the limit: beyond +-1 a member would break the limits it enumerates.
    accel_levels: list[Level] = Field(
        default_factory=lambda: [-1.0, 0.0, 1.0], min_length=1, max_length=64
    )  # x max accel (max decel for negative levels)
    curvature_levels: list[Level] = Field(
        default_factory=lambda: [-1.0, -0.5, 0.0, 0.5, 1.0], min_length=1, max_length=64
    )  # x 1 / min turn radius
    heading_samples: Int = Field(
        default=3, ge=1
    )  # initial-state samples across heading uncertainty
    speed_samples: Int = Field(default=3, ge=1)
    dedup_cell_m: Float = Field(default=1.0, gt=0)
    dedup_heading_deg: Float = Field(default=10.0, gt=0)
    dedup_speed_mps: Float = Field(default=0.5, gt=0)


class EvaluationSpec(_Model):
    epsilon_m: Float = Field(gt=0)
    n_hypotheses: Int = Field(default=64, ge=1)  # output budget N per update
    max_calls: Int = Field(default=12, ge=1)  # generator-call budget per update
    lattice: LatticeSpec = Field(default_factory=LatticeSpec)


class ScenarioSpec(_Model):
    id: Str
    domain: Literal["marine", "road"]
    summary: Str
    description: Str = ""
    dt_s: Float = Field(gt=0)
    horizon_s: Float = Field(gt=0)
    map: MapSpec
    target: TargetSpec
    observer: ObserverSpec
    rules: list[RuleSpec] = Field(default_factory=list)
    observation: ObservationSpec
    evaluation: EvaluationSpec

    @model_validator(mode="after")
    def _grid(self):
        steps = self.horizon_s / self.dt_s
        if not math.isfinite(steps) or abs(steps - round(steps)) > 1e-6 or round(steps) < 1:
            raise ValueError(
                f"horizon_s ({self.horizon_s}) must be a positive whole multiple of dt_s ({self.dt_s})"
            )
        if round(steps) > MAX_HORIZON_STEPS:
            raise _fail(
                "horizon_s",
                f"horizon_s / dt_s = {round(steps)} steps is above the limit of {MAX_HORIZON_STEPS};"
                " use a shorter horizon_s or a larger dt_s",
            )
        o = self.observation
        if o.n_updates > MAX_UPDATES:
            raise _fail(
                "observation.n_updates",
                f"{o.n_updates} updates is above the limit of {MAX_UPDATES}; lower n_updates",
            )
        # The episode is simulated up to the last update plus the horizon; bound it before
        # make_episode allocates it (dropouts can lengthen it, so allow a factor for them).
        last_s = o.first_time_s + (o.n_updates + 1) * o.max_interval_s / (1.0 - o.dropout_prob)
        episode_steps = (last_s + self.horizon_s) / self.dt_s
        if episode_steps > MAX_EPISODE_STEPS:
            raise _fail(
                "observation",
                f"an episode would need about {episode_steps:.3g} steps of dt_s, above the limit of"
                f" {MAX_EPISODE_STEPS}; use shorter observation intervals, fewer updates or a"
                " larger dt_s",
            )
        lanes = {ln.id for ln in self.map.lanes}
        for i, b in enumerate(self.target.behaviours):
            lane = b.params.get("lane")
            if lane is not None and lane not in lanes:
                raise _fail(
                    f"target.behaviours[{i}].params.lane",
                    f"no lane {lane!r}; map.lanes has {sorted(lanes)}",
                )
        return self
