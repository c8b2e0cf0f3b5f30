"""The offline proposer's prior as versioned data: ``prior-v1.yaml`` beside this module.

Every number that shapes the offline proposer's proposals lives in that file, named, with its
unit; it is read with ``yaml.safe_load`` and validated here (an unknown, missing or mistyped key
is a :class:`~trace_forecast.errors.ParseError` naming the key). Like the prompts
(``propose/prompts/*.yaml``), a changed prior is a new version.
"""

from __future__ import annotations

from functools import lru_cache
from importlib import resources

import yaml
from pydantic import BaseModel, ConfigDict, ValidationError

from ....errors import ParseError

PRIOR_VERSION = "1"

Range = tuple[float, float]


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Pool(_Section):
    size: int
    per_k: int
    giot_temperature_per_round: float
    giot_max_rounds: int


class PathScale(_Section):
    min_speed_fraction: float
    min_body_lengths: float


class Feedback(_Section):
    kernel_fraction: float
    reject_strength: float
    feasible_gain: float
    edge_gain: float
    duplicate_fraction: float
    duplicate_damping: float
    transfer_reasons: tuple[str, ...]
    checkpoints: int


class Selection(_Section):
    repulsion: float
    bandwidth_duplicates: float


class FamilyPosterior(_Section):
    bandwidth_scale: float
    prior_accept: float
    prior_reject: float


class Tempering(_Section):
    p_sloppy: float
    p_sloppy_decay: float
    slop_extra: float
    slop_decay: float
    lookahead_extra: float
    lookahead_decay: float
    offset_decay: float
    port_decay: float
    left_decay: float
    lateral_reasons: tuple[str, ...]
    port_reasons: tuple[str, ...]
    left_reasons: tuple[str, ...]
    respect_limits_below: float


class Imitation(_Section):
    feasible_weight: float
    edge_weight: float
    max_share: float
    half_share_mass: float
    copies: int
    open_water_room_m: float
    lat_fraction: float
    lat_base_m: float
    lat_room_fraction: float
    min_room_m: float
    lon_fraction: float
    lon_base_m: float


class Scene(_Section):
    reach_speed_fraction: float
    reach_factor: float
    reach_extra_m: float
    extend_factor: float
    extend_extra_m: float
    lane_buffer_widths: float
    probe_m: float
    join_m: float
    join_deg: float
    max_chains: int
    chain_search_factor: int
    parallel_deg: float
    u_turn_deg: float
    min_branch_tail_m: float
    branch_probe_reach: float
    junction_probe_m: float
    default_lane_width_m: float
    smooth_corner_deg: float


class EncounterTolerances(_Section):
    head_on_bearing_deg: float
    reciprocal_deg: float
    give_way_bearing_deg: float


class SpeedScale(_Section):
    comfort_accel_mps2: float
    largest_speed_up: float
    min_mps: float


class FamilyWeights(_Section):
    keep: float
    slow: float
    speed_up: float
    stop: float
    shift_starboard: float
    shift_port: float
    alter_starboard: float
    alter_port: float
    branch: float


class RoadWeights(_Section):
    alter_starboard: float
    alter_port: float
    shift_port: float
    stop: float


class HeadOnBoost(_Section):
    alter_starboard: float
    shift_starboard: float
    alter_starboard_again: float


class GiveWayBoost(_Section):
    slow: float
    alter_starboard: float


class Families(_Section):
    base: FamilyWeights
    road: RoadWeights
    open_water_alter_starboard: float
    head_on: HeadOnBoost
    channel_shift_starboard: float
    give_way: GiveWayBoost
    stand_on_keep: float
    right_turn_setup_branch: float
    right_setup_offset_widths: float
    right_setup_angle_deg: float


class Sampling(_Section):
    open_water_room_m: float
    road_room_m: float
    min_room_m: float
    p_course_stand_on: float
    p_course: float
    course_heading_sigma_rad: float
    starboard_branch_weight: float
    port_branch_weight: float
    sharp_branch_weight: float
    offset_sigma_room: float
    dv_sigma_scale: float
    t_on: Range
    ramp: Range
    slow: Range
    stop: Range
    speed_up: Range
    shift_starboard: Range
    shift_port: Range
    alter_min_deg: float
    alter_max_open_water_deg: float
    alter_max_channel_deg: float
    alter_max_road_deg: float
    branch_slow: Range
    branch_offset: Range
    alter_ramp: Range
    lookahead_min: float
    slop_min: float
    sloppy_dv: Range
    speed_sigma_clip: float


class Nominal(_Section):
    open_water_room_m: float
    road_room_m: float
    shift_room: float
    slow: float
    speed_up: float
    alter_deg: float
    t_on: float
    ramp: float


class Pursuit(_Section):
    lookahead_turn_radii: float
    lookahead_speed_s: float
    min_speed_fraction: float
    believed_speed_slop: float


class Prior(_Section):
    """The whole prior file (one section per stage of the proposer)."""

    version: str
    pool: Pool
    path_scale: PathScale
    feedback: Feedback
    selection: Selection
    family_posterior: FamilyPosterior
    tempering: Tempering
    imitation: Imitation
    scene: Scene
    encounter: EncounterTolerances
    speed_scale: SpeedScale
    families: Families
    sampling: Sampling
    nominal: Nominal
    pursuit: Pursuit


def parse_prior(text: str, source: str = "<prior>") -> Prior:
    """Validate a prior file's text; a clear :class:`ParseError` naming the bad key otherwise."""
    try:
        raw = yaml.safe_load(text)
    except yaml.YAMLError as e:
        raise ParseError(f"{source}: not valid YAML ({e})") from e
    try:
        return Prior.model_validate(raw)
    except ValidationError as e:
        where = "; ".join(
            f"{'.'.join(str(p) for p in err['loc'])}: {err['msg']}" for err in e.errors()[:5]
        )
        raise ParseError(f"{source}: invalid offline prior ({where})") from e


def load_prior(version: str = PRIOR_VERSION) -> Prior:
    """The shipped prior ``prior-v{version}.yaml`` (read once per process and version)."""
    return _load(str(version))


@lru_cache(maxsize=4)
def _load(version: str) -> Prior:
    name = f"prior-v{version}.yaml"
    try:
        text = resources.files(__package__).joinpath(name).read_text(encoding="utf-8")
    except FileNotFoundError as e:
        raise ParseError(f"no offline prior version {version!r} ({name} is not shipped)") from e
    prior = parse_prior(text, name)
    if prior.version != version:
        raise ParseError(f"{name} says version {prior.version!r}, expected {version!r}")
    return prior


PRIOR: Prior = load_prior()
