"""The scene as the VLM reads it: a compact text description of a request (the image is in
``propose.image``).

Everything is in the scenario's map frame (metres, x east, y north, headings in degrees
counter-clockwise from +x for readability). Example trajectories are downsampled so the prompt stays
small however long the feedback memory grows.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..core import REASONS, FeedbackExample, ProposalRequest

MAX_OBSERVATIONS = 8  # most recent observations listed
MAX_EXAMPLE_POINTS = 7  # waypoints shown per feedback example
MAX_POLYGON_POINTS = 24  # vertices shown per polygon (simplified beyond that)


def _f(v: float, nd: int = 1) -> str:
    return f"{v:.{nd}f}"


def _xy(p: Any, nd: int = 1) -> str:
    return f"({_f(float(p[0]), nd)}, {_f(float(p[1]), nd)})"


def _pts(points: Any, nd: int = 1) -> str:
    return "[" + ", ".join(_xy(p, nd) for p in points) + "]"


def start_row(request: ProposalRequest) -> np.ndarray:
    """The state ``(4,)`` continuations start from: the node's last row."""
    return np.asarray(request.node, dtype=float)[-1]


def start_time_s(request: ProposalRequest) -> float:
    """Time of the node's last row [s] (continuations start there)."""
    return float(request.t0_s + (len(request.node) - 1) * request.scenario.dt_s)


def downsample(points: np.ndarray, n: int = MAX_EXAMPLE_POINTS) -> np.ndarray:
    """At most ``n`` rows of ``points``, evenly spaced by index, first and last always kept."""
    points = np.asarray(points)
    if len(points) <= n:
        return points
    idx = np.unique(np.round(np.linspace(0, len(points) - 1, n)).astype(int))
    return points[idx]


def _shape_text(shape: Any) -> str:
    kind = getattr(shape, "kind", "polygon")
    name = f" '{shape.name}'" if getattr(shape, "name", "") else ""
    if kind == "circle":
        return f"circle{name} centre {_xy(shape.center)} radius {_f(shape.radius_m)} m"
    if kind == "rect":
        return (
            f"rectangle{name} centre {_xy(shape.center)} length {_f(shape.length_m)} m "
            f"width {_f(shape.width_m)} m heading {_f(shape.heading_deg, 0)} deg"
        )
    return f"polygon{name} {_pts(downsample(np.asarray(shape.exterior), MAX_POLYGON_POINTS))}"


def _polygon_text(poly: Any) -> str:
    ext = np.asarray(poly.exterior.coords)[:-1]
    return f"polygon {_pts(downsample(ext, MAX_POLYGON_POINTS))}"


def _layer_lines(scenario: Any, layer: str) -> list[str]:
    shapes = [_shape_text(s) for s in getattr(scenario.spec.map, layer)]
    # GeoJSON layers have no spec shapes; describe their compiled polygons instead.
    geo = scenario._geojson_layers.get(layer, []) if scenario.spec.map.geojson else []
    return shapes + [_polygon_text(p) for p in geo]


def map_text(scenario: Any) -> str:
    """Bounds, navigable region, obstacles, restricted zones and lanes/channels as text."""
    xmin, ymin, xmax, ymax = scenario.bounds
    lines = [f"Map bounds: x in [{_f(xmin)}, {_f(xmax)}] m, y in [{_f(ymin)}, {_f(ymax)}] m."]
    for layer, title in (
        ("navigable", "Navigable region (the footprint must stay inside)"),
        ("obstacles", "Obstacles (must not be touched)"),
        ("restricted", "Restricted zones (must not be entered)"),
    ):
        items = _layer_lines(scenario, layer)
        if layer == "navigable" and not items:
            lines.append(f"{title}: the whole map.")
        elif items:
            lines.append(f"{title}:")
            lines += [f"  - {t}" for t in items]
    for lane in scenario.lanes:
        way = {
            "forward": "travel along the listed point order",
            "backward": "travel against the listed point order",
            "both": "two-way",
        }[lane.direction]
        limit = f", speed limit {_f(lane.speed_limit_mps)} m/s" if lane.speed_limit_mps else ""
        lines.append(
            f"{lane.kind.capitalize()} '{lane.id}': width {_f(lane.width_m)} m, {way}{limit}, "
            f"centre line {_pts(downsample(lane.centerline, MAX_POLYGON_POINTS))}"
        )
    return "\n".join(lines)


def limits_text(scenario: Any) -> str:
    lim = scenario.limits
    length, width = scenario.footprint
    return (
        f"Target limits: speed {_f(lim.min_speed_mps, 2)}..{_f(lim.max_speed_mps, 2)} m/s, "
        f"acceleration <= {_f(lim.max_accel_mps2, 2)} m/s^2, deceleration <= "
        f"{_f(lim.max_decel_mps2, 2)} m/s^2, turn radius >= {_f(lim.min_turn_radius_m)} m, yaw rate "
        f"<= {_f(math.degrees(lim.max_yaw_rate_radps), 1)} deg/s; footprint {_f(length)} m x "
        f"{_f(width)} m (length x width)."
    )


def _state_text(s: np.ndarray) -> str:
    return (
        f"position {_xy(s[:2])} m, heading {_f(math.degrees(float(s[2])), 0)} deg, "
        f"speed {_f(float(s[3]), 2)} m/s"
    )


def _example_lines(examples: list[FeedbackExample], with_reasons: bool) -> list[str]:
    out = []
    for i, ex in enumerate(examples, 1):
        traj = np.asarray(ex.trajectory)
        pts = _pts(downsample(traj[:, :2]))
        # Positions alone hide speed changes (an edge case may differ only in speed).
        line = f"  {i}. {pts}, speed {_f(traj[0, 3], 2)} -> {_f(traj[-1, 3], 2)} m/s"
        if with_reasons and ex.reasons:
            line += " -- rejected for: " + "; ".join(
                f"{r} ({REASONS.get(r, 'see the rules')})" for r in ex.reasons
            )
        if ex.note:
            line += f" -- {ex.note}"
        out.append(line)
    return out


def memory_text(request: ProposalRequest) -> str:
    """The feedback memory: feasible, rejected (with reason meanings) and edge-case examples."""
    mem = request.memory
    if mem is None or not mem.examples:
        return "Feedback from earlier rounds: none yet."
    lines = [
        "Feedback from earlier rounds (waypoints downsampled, [x, y] in m; checked by the world model):"
    ]
    for kind, title, reasons in (
        ("feasible", "Feasible hypotheses (accepted)", False),
        ("rejected", "Rejected hypotheses (do not repeat these failure modes)", True),
        ("edge_case", "Edge cases found by the critic that you missed (feasible)", False),
    ):
        exs = mem.of_kind(kind)
        if exs:
            lines.append(f"{title}:")
            lines += _example_lines(exs, reasons)
    return "\n".join(lines)


def describe_request(request: ProposalRequest) -> str:
    """The whole scene of a request as compact text (the ``$context`` of every prompt)."""
    sc = request.scenario
    est = request.estimate
    t_start = start_time_s(request)
    obs_now = np.asarray(request.observer_state, dtype=float)
    plan = sc.observer
    parts = [
        f"Scenario {sc.id} ({sc.domain}): {sc.spec.summary}",
        "Rules that apply:\n" + (sc.describe_rules() or "- none beyond the map and the limits"),
        limits_text(sc),
        map_text(sc),
        (
            f"Target estimate at t = {_f(est.t_s)} s: {_state_text(est.state)}; 1-sigma: position "
            f"{_f(est.position_sigma_m, 2)} m, heading {_f(math.degrees(est.heading_sigma_rad), 1)} "
            f"deg, speed {_f(est.speed_sigma_mps, 2)} m/s."
        ),
        (
            f"Observer (us) at t = {_f(request.t0_s)} s: {_state_text(obs_now)}; its known plan: "
            f"waypoints {_pts(plan.waypoints)} at {_f(plan.speed_mps, 2)} m/s from t = 0 s."
        ),
    ]
    obs = request.observations[-MAX_OBSERVATIONS:]
    if obs:
        skipped = len(request.observations) - len(obs)
        head = (
            f"Observations of the target ({skipped} earlier ones omitted)"
            if skipped
            else ("Observations of the target")
        )
        parts.append(
            head
            + ": "
            + "; ".join(f"t={_f(o.t_s)} s at {_xy(o.xy)} (sigma {_f(o.sigma_m, 2)} m)" for o in obs)
        )
    node = np.asarray(request.node, dtype=float)
    if len(node) > 1:
        parts.append(
            f"Node to expand: a partial trajectory from t = {_f(request.t0_s)} s to t = "
            f"{_f(t_start)} s, waypoints {_pts(downsample(node[:, :2]))}; it ends in the state "
            f"{_state_text(node[-1])}."
        )
    else:
        parts.append(f"Node to expand: the target's estimated state, {_state_text(node[-1])}.")
    parts.append(
        f"Time grid: continuations start at t = {_f(t_start)} s, step dt = {_f(sc.dt_s, 2)} s, "
        f"{request.horizon_steps} steps ({request.horizon_steps + 1} waypoints including the start); "
        f"{request.k} continuation(s) wanted."
    )
    parts.append(memory_text(request))
    return "\n\n".join(parts)


def previous_text(request: ProposalRequest) -> str:
    """``request.previous`` (the strategy's previous answer) as numbered lines, waypoints
    downsampled like the feedback examples, with each one's speed profile; ``""`` when none."""
    prev = request.previous
    if prev is None or len(prev) == 0:
        return ""
    return "\n".join(
        f"  {i}. {_pts(downsample(t[:, :2]))}, speed {_f(t[0, 3], 2)} -> {_f(t[-1, 3], 2)} m/s"
        for i, t in enumerate(np.asarray(prev, dtype=float), 1)
    )


def request_stage(request: ProposalRequest) -> str:
    """Where an iterating strategy's call stands (a prompt with ``stages`` picks its text by it):
    ``start`` / ``iterate`` (not concluding, without / with a previous answer), ``conclude`` /
    ``final`` (the first part of the final set, with / without one), ``final_more`` (a later
    part: ``previous`` holds the ``final_given`` already given)."""
    has_previous = request.previous is not None and len(request.previous) > 0
    if request.final_n <= 0:
        return "iterate" if has_previous else "start"
    if request.final_given > 0:
        return "final_more"
    return "conclude" if has_previous else "final"


def prompt_fields(request: ProposalRequest) -> dict[str, object]:
    """The fields every prompt template may use."""
    return {
        "context": describe_request(request),
        "k": request.k,
        "horizon_steps": request.horizon_steps,
        "n_waypoints": request.horizon_steps + 1,
        "t_start_s": _f(start_time_s(request), 2),
        "dt_s": _f(request.scenario.dt_s, 2),
        "start_xy": _xy(start_row(request)[:2], 2),
        "round_index": request.round_index,
        "iteration": request.round_index + 1,
        "stage": request_stage(request),
        "previous": previous_text(request),
        "previous_count": 0 if request.previous is None else len(request.previous),
        "final_n": request.final_n,
        "final_given": request.final_given,
        "final_first": request.final_given + 1,
        "final_last": request.final_given + request.k,
    }
