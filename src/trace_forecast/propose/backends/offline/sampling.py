"""The prior over manoeuvres: family weights from the scene, parameter draws, the nominal member.

The common manoeuvres first, as VLMs propose them (paper, section I); every number is the
prior file's (``families:``, ``sampling:``, ``nominal:`` in ``prior-v1.yaml``).
"""

from __future__ import annotations

import math

import numpy as np
from shapely.geometry import LineString, Point

from ....kinematics import wrap_angle
from ....scenario.scenario import Limits
from .candidates import Candidates, F
from .prior import PRIOR
from .scene import SceneContext

_S, _SP, _NM, _FW = PRIOR.scene, PRIOR.sampling, PRIOR.nominal, PRIOR.families


def right_setup(ctx: SceneContext) -> bool:
    """Is the target positioned for a turn to starboard / right (offset or angled that way)?"""
    line = LineString(ctx.routes[0].points)
    s = line.project(Point(float(ctx.start[0]), float(ctx.start[1])))
    q0 = np.asarray(line.interpolate(max(s - _S.probe_m, 0.0)).coords[0])
    q1 = np.asarray(line.interpolate(s + _S.probe_m).coords[0])
    rel_h = float(wrap_angle(ctx.start[2] - math.atan2(q1[1] - q0[1], q1[0] - q0[0])))
    hw = ctx.routes[0].lane_half_width_m
    return start_offset(ctx) < -_FW.right_setup_offset_widths * hw or rel_h < -math.radians(
        _FW.right_setup_angle_deg
    )


def start_offset(ctx: SceneContext) -> float:
    """Signed lateral offset [m] of the start from the main route (+ = port / left of it)."""
    line = LineString(ctx.routes[0].points)
    p = Point(float(ctx.start[0]), float(ctx.start[1]))
    s = line.project(p)
    q0 = np.asarray(line.interpolate(max(s - _S.probe_m, 0.0)).coords[0])
    q1 = np.asarray(line.interpolate(s + _S.probe_m).coords[0])
    t = (q1 - q0) / max(float(np.linalg.norm(q1 - q0)), 1e-9)
    d = np.array([p.x, p.y]) - np.asarray(line.interpolate(s).coords[0])
    return float(t[0] * d[1] - t[1] * d[0])


def family_weights(ctx: SceneContext) -> dict[str, float]:
    """Prior weight of each family: the common manoeuvres first, as VLMs do (paper, section I).

    Keep lane / course and speed dominates; gentle changes follow; the rule-typical action of the
    encounter (alter to starboard head-on, keep to starboard in a channel, slow when giving way,
    stand on when stand-on) is boosted; the error-prone ones (port alterations, shifts to port /
    into the oncoming lane) keep a small weight, as a VLM sometimes proposes them.
    """
    w = _FW.base.model_dump()  # in FAMILIES order: the order the draws see
    if not any(r.side != 0 for r in ctx.routes):
        w["branch"] = 0.0
    rules = set(ctx.rule_ids)
    if not ctx.marine:
        w.update(_FW.road.model_dump())
    elif ctx.lane_id is None:
        w["alter_starboard"] = (
            _FW.open_water_alter_starboard
        )  # open water: course alterations are the natural manoeuvre
    if ctx.head_on and "colreg.r14" in rules:
        w["alter_starboard"] += _FW.head_on.alter_starboard
        w["shift_starboard"] += _FW.head_on.shift_starboard
    if ctx.lane_id is not None and ({"colreg.r9", "colreg.r13"} & rules):
        w["shift_starboard"] += _FW.channel_shift_starboard
    if ctx.give_way and "colreg.r15" in rules:
        w["slow"] += _FW.give_way.slow
        w["alter_starboard"] += _FW.give_way.alter_starboard
    if (not ctx.give_way) and (not ctx.head_on) and "colreg.r17" in rules:
        w["keep"] += _FW.stand_on_keep  # stand-on: maintain course and speed
    if ctx.head_on and "colreg.r14" in rules:
        w["alter_starboard"] += (
            _FW.head_on.alter_starboard_again
        )  # ... so that it, not "keep", is the single most typical answer
    if ctx.lane_id is not None and any(r.side < 0 for r in ctx.routes) and right_setup(ctx):
        # Set up for a right turn (right of the lane centre, nose angled right): the cue a VLM
        # reads as "it will turn" (paper, Fig. 4, T5) -- the turn becomes the typical answer.
        w["branch"] += _FW.right_turn_setup_branch
    return w


def sample_prior(
    ctx: SceneContext,
    rng: np.random.Generator,
    m: int,
    limits: Limits,
    footprint_width_m: float,
    *,
    p_sloppy: float,
    slop_max: float,
    lookahead_max: float,
    offset_scale: float,
    family_scale: dict[str, float] | None = None,
    temperature: float = 1.0,
) -> Candidates:
    """Draw ``m`` manoeuvres from the prior (every candidate's prior weight is 1).

    ``family_scale`` multiplies family weights (lessons from reason codes); ``temperature`` > 1
    flattens the family prior (more exploration).
    """
    w = family_weights(ctx)
    for name, f in (family_scale or {}).items():
        w[name] = w.get(name, 0.0) * f
    names = [n for n in w if w[n] > 0]
    p = np.array([w[n] for n in names]) ** (1.0 / temperature)
    fam = np.array([F[n] for n in names])[rng.choice(len(names), size=m, p=p / p.sum())]
    v0 = float(ctx.start[3])
    vmax = ctx.speed_scale_mps or limits.max_speed_mps
    hw = ctx.routes[0].lane_half_width_m
    # Room to shift inside the lane; in open water a few boat lengths / a lane width.
    room = (
        hw - footprint_width_m / 2
        if math.isfinite(hw)
        else (_SP.open_water_room_m if ctx.marine else _SP.road_room_m)
    )
    room = max(room, _SP.min_room_m) * offset_scale

    off0 = start_offset(ctx)
    route = np.zeros(m, dtype=int)
    branches = np.array([i for i, r in enumerate(ctx.routes) if r.side != 0], dtype=int)
    course = [i for i, r in enumerate(ctx.routes) if i > 0 and r.side == 0]
    if course:
        # In a channel: hold the course line (mostly, when stand-on) or follow the channel.
        stand_on = "colreg.r17" in ctx.rule_ids and not ctx.give_way
        p_course = _SP.p_course_stand_on if stand_on else _SP.p_course
        # An uncertain heading makes the course line a guess; the channel's direction is not.
        p_course /= 1.0 + (ctx.heading_sigma_rad / _SP.course_heading_sigma_rad) ** 2
        same_path = ~np.isin(fam, [F["branch"], F["alter_starboard"], F["alter_port"]])
        route[same_path & (rng.random(m) < p_course)] = course[0]
    if len(branches):
        # Starboard / right turns are the common branch (drive on the right; starboard in COLREG).
        port_f = (family_scale or {}).get("alter_port", 1.0)
        bw = np.array(
            [
                _SP.starboard_branch_weight
                if ctx.routes[b].side < 0
                else _SP.port_branch_weight * port_f
                for b in branches
            ]
        )
        smooth = [ctx.routes[b].sharpest_corner_deg < _S.smooth_corner_deg for b in branches]
        bw *= np.array([1.0 if ok else _SP.sharp_branch_weight for ok in smooth])
        isb = fam == F["branch"]
        route[isb] = rng.choice(branches, size=int(isb.sum()), p=bw / bw.sum())

    offset = rng.normal(0.0, _SP.offset_sigma_room * room, m)
    dv = rng.normal(0.0, _SP.dv_sigma_scale * vmax, m)
    turn = np.zeros(m)
    t_on = rng.uniform(*_SP.t_on, m)
    ramp = rng.uniform(*_SP.ramp, m)

    def put(name, arr, values):
        sel = fam == F[name]
        arr[sel] = values(int(sel.sum()))

    put("slow", dv, lambda n: -min(v0, vmax) * rng.uniform(*_SP.slow, n))
    put("stop", dv, lambda n: -v0 * rng.uniform(*_SP.stop, n))
    put("speed_up", dv, lambda n: vmax * rng.uniform(*_SP.speed_up, n))
    put("shift_starboard", offset, lambda n: -room * rng.uniform(*_SP.shift_starboard, n))
    put("shift_port", offset, lambda n: room * rng.uniform(*_SP.shift_port, n))
    # Boats in open water swing wide; in a channel less; a car veers a little.
    big = (
        (_SP.alter_max_open_water_deg if ctx.lane_id is None else _SP.alter_max_channel_deg)
        if ctx.marine
        else _SP.alter_max_road_deg
    )
    put("alter_starboard", turn, lambda n: -np.radians(rng.uniform(_SP.alter_min_deg, big, n)))
    put("alter_port", turn, lambda n: np.radians(rng.uniform(_SP.alter_min_deg, big, n)))
    if not ctx.marine:
        put("branch", dv, lambda n: -v0 * rng.uniform(*_SP.branch_slow, n))  # slow for the turn
    # Through a turn, keep roughly the side of the lane one is on (no swerve to the centre first).
    put("branch", offset, lambda n: off0 * rng.uniform(*_SP.branch_offset, n))
    alter = np.isin(fam, [F["alter_starboard"], F["alter_port"]])
    ramp[alter] = rng.uniform(*_SP.alter_ramp, int(alter.sum()))
    lookahead = rng.uniform(_SP.lookahead_min, lookahead_max, m)
    sloppy = rng.random(m) < p_sloppy
    slop = np.where(sloppy, rng.uniform(_SP.slop_min, max(slop_max, _SP.slop_min), m), 1.0)
    # A sloppy candidate also hurries (it means to use its looser limits) and draws its path a
    # little too long for the time, the commonest slip of a generator that sketches in pixels.
    ramp = ramp / slop**2
    dv = dv + np.where(sloppy, rng.uniform(*_SP.sloppy_dv, m) * v0 * (slop - 1.0), 0.0)
    # A speed estimated from two noisy fixes is uncertain by speed_sigma (recorded targets; 0
    # elsewhere): each candidate re-estimates it, N(0, sigma) clipped at 2 sigma, drawn last so
    # that the draws above are the same as without it.
    dv0 = None
    if ctx.speed_sigma_mps > 0:
        sig = ctx.speed_sigma_mps
        dv0 = clip = _SP.speed_sigma_clip
        dv0 = np.clip(rng.normal(0.0, sig, m), -clip * sig, clip * sig)
    return Candidates(
        fam, route, offset, dv, turn, t_on, ramp, lookahead, slop, np.ones(m), dv0_mps=dv0
    )


def nominal(ctx: SceneContext, family: str) -> Candidates:
    """The single most typical member of ``family`` (for CoT): no noise, true limits."""
    v0 = float(ctx.start[3])
    hw = ctx.routes[0].lane_half_width_m
    room = hw if math.isfinite(hw) else (_NM.open_water_room_m if ctx.marine else _NM.road_room_m)
    offset = {"shift_starboard": -_NM.shift_room * room, "shift_port": _NM.shift_room * room}.get(
        family, 0.0
    )
    dv = {"slow": -_NM.slow * v0, "stop": -v0, "speed_up": _NM.speed_up * v0}.get(family, 0.0)
    alter = math.radians(_NM.alter_deg)
    turn = {"alter_starboard": -alter, "alter_port": alter}.get(family, 0.0)
    route = 0
    course = [i for i, r in enumerate(ctx.routes) if i > 0 and r.side == 0]
    if course and "colreg.r17" in ctx.rule_ids and not ctx.give_way:
        route = course[0]  # stand-on: maintain course
    if family == "branch":
        turns = [i for i, r in enumerate(ctx.routes) if r.side != 0]
        turns.sort(key=lambda i: (ctx.routes[i].side >= 0, ctx.routes[i].sharpest_corner_deg))
        route = turns[0]  # starboard / right first, the smoothest first
    one = np.ones(1)
    return Candidates(
        np.array([F[family]]),
        np.array([route]),
        one * offset,
        one * dv,
        one * turn,
        one * _NM.t_on,
        one * _NM.ramp,
        one * 1.0,
        one * 1.0,
        one * 1.0,
    )
