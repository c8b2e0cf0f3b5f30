"""The scene as the VLM sees it: a compact text description and an annotated PNG of a request.

Everything is in the scenario's map frame (metres, x east, y north, headings in degrees
counter-clockwise from +x for readability). Example trajectories are downsampled so the prompt stays
small however long the feedback memory grows.
"""

from __future__ import annotations

import io
import math
import threading
from collections import OrderedDict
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
    }


# --- image ------------------------------------------------------------------------------------


def image_fingerprint(request: ProposalRequest) -> str:
    """A hash of everything :func:`render_request_png` draws (not k, seed or strategy), so
    requests that differ only in those can share one rendering."""
    import hashlib

    h = hashlib.sha256()
    e = request.estimate
    h.update(f"{request.scenario.id}|{request.scenario.source}|{request.t0_s!r}|{e.t_s!r}".encode())
    for a in (request.node, e.state, request.observer_state):
        h.update(np.ascontiguousarray(a, dtype=float).tobytes())
    h.update(repr((e.position_sigma_m, e.heading_sigma_rad, e.speed_sigma_mps)).encode())
    h.update(repr([(o.t_s, tuple(o.xy), o.sigma_m) for o in request.observations]).encode())
    for ex in request.memory.examples if request.memory is not None else []:
        h.update(ex.kind.encode())
        h.update(np.ascontiguousarray(ex.trajectory, dtype=float).tobytes())
    return h.hexdigest()


_PNG_CACHE: OrderedDict[str, bytes] = OrderedDict()  # fingerprint → PNG (process-wide LRU)
_PNG_LOCK = threading.Lock()
_PNG_CACHE_SIZE = 32


def cached_request_png(request: ProposalRequest) -> bytes:
    """:func:`render_request_png`, reusing the rendering of an identical scene (rendering takes
    ~0.3 s; a tree expansion asks about the same scene many times with other seeds or k)."""
    fp = image_fingerprint(request)
    with _PNG_LOCK:
        if fp in _PNG_CACHE:
            _PNG_CACHE.move_to_end(fp)
            return _PNG_CACHE[fp]
    png = render_request_png(request)
    with _PNG_LOCK:
        _PNG_CACHE[fp] = png
        while len(_PNG_CACHE) > _PNG_CACHE_SIZE:
            _PNG_CACHE.popitem(last=False)
    return png


class _RequestEpisode:
    """Just enough of an Episode for ``render_scene``: one update at the node's last time.

    Its time grid starts at ``request.t0_s``; ``target`` holds only the node (the past we
    assume), never a true future, so the image cannot leak the answer.
    """

    n_updates = 1

    def __init__(self, request: ProposalRequest) -> None:
        sc = request.scenario
        node = np.asarray(request.node, dtype=float)
        self._k = len(node) - 1
        self.update_times_s = np.array([start_time_s(request)])
        self.target = node
        t = request.t0_s + np.arange(self._k + sc.n_steps + 1) * sc.dt_s
        self.observer = sc.observer.states(t)
        self.observations = tuple(request.observations)
        self._estimate = request.estimate

    def update_step(self, update_index: int) -> int:
        return self._k

    def estimate(self, update_index: int) -> Any:
        return self._estimate


def render_request_png(request: ProposalRequest) -> bytes:
    """The annotated environment as PNG bytes, from ``viz.render.render_scene`` when it is there.

    A request has no Episode; a small adapter (:class:`_RequestEpisode`) gives ``render_scene``
    the observations, the estimate and the observer at the node's time. The feedback memory is
    drawn as hypotheses coloured by kind, the node (if longer than one state) as ``unknown``.
    Falls back to a minimal matplotlib map if the renderer is missing or rejects the adapter.
    """
    hyps, labels = _memory_batch(request)
    node = np.asarray(request.node, dtype=float)
    if len(node) > 1:
        hyps = node[None] if hyps is None else _stack_ragged([*hyps, node])
        labels = [*(labels or []), "unknown"]
    try:
        from ..viz.render import render_scene
    except ImportError:
        return _fallback_png(request, hyps)
    title = f"{request.scenario.id}  t = {start_time_s(request):g} s"
    try:
        return render_scene(
            request.scenario,
            episode=_RequestEpisode(request),
            update_index=0,
            hypotheses=hyps,
            verdicts=labels,
            title=title,
        )
    except (AttributeError, TypeError, IndexError) as e:  # renderer changed its Episode needs
        import logging

        logging.getLogger(__name__).warning("render_scene rejected the request adapter: %s", e)
        return _fallback_png(request, hyps)


def _stack_ragged(trajs: list[np.ndarray]) -> np.ndarray:
    """Trajectories of different lengths as one batch: shorter ones padded with their last row."""
    t = max(len(x) for x in trajs)
    return np.stack([np.vstack([x, np.repeat(x[-1:], t - len(x), axis=0)]) for x in trajs])


def _memory_batch(request: ProposalRequest) -> tuple[np.ndarray | None, list[str] | None]:
    """Memory examples as one batch, with their kinds as labels (feasible/rejected/edge_case)."""
    mem = request.memory
    if mem is None or not mem.examples:
        return None, None
    batch = _stack_ragged([np.asarray(e.trajectory, dtype=float) for e in mem.examples])
    return batch, [e.kind for e in mem.examples]


def _fallback_png(request: ProposalRequest, hyps: np.ndarray | None) -> bytes:
    """A minimal matplotlib map (used until ``viz.render`` exists); deterministic bytes."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    from matplotlib.patches import Polygon as MplPolygon

    sc = request.scenario
    fig, ax = plt.subplots(figsize=(6, 6), dpi=80)
    try:
        xmin, ymin, xmax, ymax = sc.bounds
        ax.set_xlim(xmin, xmax)
        ax.set_ylim(ymin, ymax)
        ax.set_aspect("equal")
        nav = sc.navigable
        for g in getattr(nav, "geoms", [nav]):
            ax.add_patch(MplPolygon(np.asarray(g.exterior.coords), fc="#dde8f0", ec="none"))
        for p in sc.obstacles:
            ax.add_patch(MplPolygon(np.asarray(p.exterior.coords), fc="#555555", ec="k"))
        for p in sc.restricted:
            ax.add_patch(
                MplPolygon(np.asarray(p.exterior.coords), fc="#f4b6b6", ec="r", hatch="//")
            )
        for lane in sc.lanes:
            c = lane.centerline
            ax.plot(c[:, 0], c[:, 1], "--", color="#888888", lw=1)
        if hyps is not None:
            for h in hyps:
                ax.plot(h[:, 0], h[:, 1], color="tab:green", lw=1, alpha=0.7)
        node = np.asarray(request.node)
        ax.plot(node[:, 0], node[:, 1], color="tab:orange", lw=2)
        s = node[-1]
        ax.arrow(s[0], s[1], math.cos(s[2]), math.sin(s[2]), color="tab:red", width=0.1)
        for o in request.observations:
            ax.plot(o.xy[0], o.xy[1], "x", color="tab:red")
        ob = np.asarray(request.observer_state)
        ax.plot(ob[0], ob[1], "s", color="tab:blue")
        ax.set_title(f"{sc.id} t={start_time_s(request):.1f}s")
        buf = io.BytesIO()
        fig.savefig(buf, format="png", metadata={"Software": None})
        return buf.getvalue()
    finally:
        plt.close(fig)
