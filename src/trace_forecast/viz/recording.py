"""A run as a neutral list of timed entities, for the Rerun and Foxglove (MCAP) writers.

:func:`build_recording` turns what a run already computed (the scenario's map layers, the episode,
the per-update results with the tree events a :class:`Tap` saw, Γ*) into a :class:`Recording`: a list
of :class:`Entity`, each a path (``map/obstacles``, ``forecast/L1/proposals/rejected``...), a kind
(``lines``, ``loops``, ``points``, ``arrows``, ``scalar``, ``text``), a simulation time ``t_s`` [s]
(None: static) and its items with colours, labels and per-item properties (verdict, reason codes).
Nothing is recomputed: the tree's proposals and counterfactuals are the batches F judged during the
run, captured by :class:`Tap` around the world model, the generator and the critic.

The writers (:mod:`.rerun_writer`, :mod:`.mcap_writer`) only translate entities; their packages are
imported there, never here, so this module costs numpy and shapely only.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import require
from .layers import GT_COLOUR, OBSERVER_COLOUR, STYLE, TARGET_COLOUR, VERDICT_COLOURS

# Γ* can hold 10⁵ trajectories; a viewer needs a picture of its spread, not all of it.
GT_SAMPLE = 200

TRUE_FUTURE_COLOUR = "#000000"
OBS_COLOUR = "#b8860b"
EST_COLOUR = "#e64a19"
RESTRICTED_COLOUR = "#c0392b"
WRITERS = {"rerun": ("rerun", "rerun"), "mcap": ("mcap", "foxglove")}


def rgba(hex_colour: str, alpha: float = 1.0) -> tuple[int, int, int, int]:
    """``#rrggbb`` → (r, g, b, a) in 0..255."""
    h = hex_colour.lstrip("#")
    return int(h[0:2], 16), int(h[2:4], 16), int(h[4:6], 16), round(255 * alpha)


@dataclass(frozen=True)
class Entity:
    """One thing to show at one time.

    Attributes:
        path: hierarchical name, ``/``-separated (a Rerun entity path, an MCAP topic).
        kind: ``lines`` (open polylines), ``loops`` (closed outlines), ``points`` (with radii),
            ``arrows`` (origin → tip), ``scalar`` (``value``), ``text`` (``text``).
        t_s: simulation time [s]; None for static layers (the map).
        items: per item an ``(N_i, 2)`` array [m]: a polyline, an outline, one point ``(1, 2)`` or
            an arrow ``(2, 2)`` (origin, tip).
        colours: ``(n, 4)`` uint8 RGBA per item.
        width_m: line width [m] (a hint; viewers may draw lines in pixels).
        radii_m: ``(n,)`` point radii [m] (observations: their σ).
        labels: per-item labels (may be empty).
        props: per-item string properties (``verdict``, ``reasons``...), each a tuple of length n.
        value: the number of a ``scalar``.
        text: the text of a ``text``.
    """

    path: str
    kind: str
    t_s: float | None
    items: tuple[np.ndarray, ...] = ()
    colours: np.ndarray | None = None
    width_m: float = 0.5
    radii_m: np.ndarray | None = None
    labels: tuple[str, ...] = ()
    props: dict[str, tuple[str, ...]] = field(default_factory=dict)
    value: float = float("nan")
    text: str = ""

    @property
    def count(self) -> int:
        """Number of items (1 for a scalar or a text)."""
        return 1 if self.kind in ("scalar", "text") else len(self.items)


@dataclass
class Recording:
    """A run's entities plus what names it (task, method, proposer, seed; never a path or a key)."""

    meta: dict[str, Any]
    entities: list[Entity]

    def paths(self) -> list[str]:
        return sorted({e.path for e in self.entities})

    def at(self, path: str) -> list[Entity]:
        """Every entity logged under ``path``, in time order (static first)."""
        es = [e for e in self.entities if e.path == path]
        return sorted(es, key=lambda e: -1.0 if e.t_s is None else e.t_s)

    def write_rerun(self, path: str | Path) -> Path:
        from .rerun_writer import write_rerun

        return write_rerun(self, path)

    def write_mcap(self, path: str | Path) -> Path:
        from .mcap_writer import write_mcap

        return write_mcap(self, path)


def require_writers(*, rerun: Any = None, mcap: Any = None) -> None:
    """Raise :class:`~trace_forecast.errors.MissingExtra` now if an asked-for writer's package is
    missing, so a command fails before it computes anything."""
    for name, want in (("rerun", rerun), ("mcap", mcap)):
        if want:
            module, extra = WRITERS[name]
            require(module, extra, f"--{name} recordings")


# --- capturing the tree during a run -------------------------------------------------------------
@dataclass(frozen=True)
class TreeEvent:
    """One batch F judged during an update.

    ``kind``: ``proposal`` (the generator's children, partial from the estimate to the level's end),
    ``counterfactual`` (the critic's Ξ + δ), ``prune`` (the previous output checked against the new
    observations) or ``check`` (anything else: seeds, samples of model-based methods).
    """

    kind: str
    level: int
    trajectories: np.ndarray  # (B, L, 2) [m]
    feasible: np.ndarray  # (B,) bool
    reasons: tuple[tuple[str, ...], ...]


class Tap:
    """Wraps the world model, the generator and the critic of one run and keeps every batch F judged.

    A check is a ``counterfactual`` when the critic was called since the previous check, a
    ``proposal`` when the generator was; the level is the number of proposal checks before it in
    the update. The world model's fast path (``feasible_mask``: TRACE's explorations) is kept as
    a ``check`` with no reasons. The wrapped objects forward every other attribute unchanged, so
    the run is the same run (the tap only copies positions).
    """

    def __init__(self) -> None:
        self.events: list[TreeEvent] = []
        self._last: str | None = None
        self._level = -1

    def take(self) -> list[TreeEvent]:
        """The events since the last call (one update's), and start the next update."""
        out, self.events, self._last, self._level = self.events, [], None, -1
        return out

    def world(self, world: Any) -> Any:
        return _Wrapped(world, self, "world")

    def proposer(self, proposer: Any) -> Any:
        return None if proposer is None else _Wrapped(proposer, self, "proposer")

    def critic(self, critic: Any) -> Any:
        return None if critic is None else _Wrapped(critic, self, "critic")

    def _checked(self, batch: Any, verdict: Any, observations: Any) -> None:
        if self._last == "critic":
            kind = "counterfactual"
        elif self._last == "proposer":
            kind = "proposal"
            self._level += 1
        else:
            kind = "prune" if observations else "check"
        self._last = None
        self._record(kind, batch, verdict.feasible, tuple(tuple(r) for r in verdict.reasons))

    def _record(self, kind: str, batch: Any, feasible: Any, reasons: tuple) -> None:
        b = np.asarray(batch, float)
        if b.ndim == 2:
            b = b[None]
        if len(b) == 0:
            return
        self.events.append(
            TreeEvent(
                kind,
                max(self._level, 0),
                np.array(b[..., :2], dtype=np.float32),
                np.asarray(feasible, bool).reshape(-1).copy(),
                reasons,
            )
        )


class _Wrapped:
    def __init__(self, inner: Any, tap: Tap, role: str) -> None:
        self._inner, self._tap, self._role = inner, tap, role

    def __getattr__(self, name: str) -> Any:
        return getattr(self._inner, name)

    def check(self, batch: Any, t0_s: float = 0.0, observations: Any = None) -> Any:
        v = self._inner.check(batch, t0_s, observations=observations)
        self._tap._checked(batch, v, observations)
        return v

    def feasible_mask(self, batch: Any, t0_s: float = 0.0, observations: Any = None) -> Any:
        """The fast path (verdicts without reasons): kept as a ``check`` event, reasons empty;
        it does not end a proposal or critic call (only :meth:`check` classifies batches)."""
        ok, first = self._inner.feasible_mask(batch, t0_s, observations=observations)
        ok_b = np.asarray(ok, bool).reshape(-1)
        self._tap._record("check", batch, ok_b, ((),) * len(ok_b))
        return ok, first

    def propose(self, request: Any) -> Any:
        self._tap._last = "proposer"
        return self._inner.propose(request)

    def counterfactuals(self, *args: Any, **kw: Any) -> Any:
        self._tap._last = "critic"
        return self._inner.counterfactuals(*args, **kw)


# --- building the entities -----------------------------------------------------------------------
def _rings(geom: Any) -> list[np.ndarray]:
    out = []
    for g in getattr(geom, "geoms", [geom]):
        if g.is_empty:
            continue
        out.append(np.asarray(g.exterior.coords)[:, :2])
        out += [np.asarray(r.coords)[:, :2] for r in g.interiors]
    return out


def _colours(hex_colour: str, n: int, alpha: float = 1.0) -> np.ndarray:
    return np.tile(np.array(rgba(hex_colour, alpha), np.uint8), (n, 1))


def map_entities(scenario: Any) -> list[Entity]:
    """The static map: navigable region, obstacles, restricted zones, lanes and their direction."""
    style = STYLE.get(scenario.domain, STYLE["marine"])
    nav = _rings(scenario.navigable)
    obst = [r for p in scenario.obstacles for r in _rings(p)]
    restr = [r for p in scenario.restricted for r in _rings(p)]
    out = [
        Entity("map/navigable", "loops", None, tuple(nav), _colours(style["nav_edge"], len(nav))),
        Entity("map/obstacles", "loops", None, tuple(obst), _colours(style["obst"], len(obst))),
        Entity(
            "map/restricted", "loops", None, tuple(restr), _colours(RESTRICTED_COLOUR, len(restr))
        ),
    ]
    lanes = list(scenario.lanes)
    if lanes:
        lane_colour = "#1f4e79"  # the road style's white lane marks vanish on a viewer's background
        out.append(
            Entity(
                "map/lanes/centerlines",
                "lines",
                None,
                tuple(np.asarray(ln.centerline, float) for ln in lanes),
                _colours(lane_colour, len(lanes)),
                labels=tuple(ln.id for ln in lanes),
                props={
                    "direction": tuple(ln.direction for ln in lanes),
                    "width_m": tuple(f"{ln.width_m:g}" for ln in lanes),
                },
            )
        )
        arrows = [a for ln in lanes for a in _lane_arrows(ln)]
        out.append(
            Entity(
                "map/lanes/direction",
                "arrows",
                None,
                tuple(arrows),
                _colours(lane_colour, len(arrows)),
            )
        )
    return out


def _lane_arrows(lane: Any) -> list[np.ndarray]:
    """Travel-direction arrows (origin, tip) about every quarter of a lane (as the PNGs draw them)."""
    c = np.asarray(lane.centerline, float)
    seg = np.linalg.norm(np.diff(c, axis=0), axis=1)
    cum = np.r_[0.0, np.cumsum(seg)]
    n = max(1, min(4, int(cum[-1] // 25)))
    size = min(0.6 * lane.width_m, 6.0)
    out = []
    for s in (np.arange(n) + 0.5) * cum[-1] / n:
        j = min(int(np.searchsorted(cum, s, side="right")) - 1, len(seg) - 1)
        u = (c[j + 1] - c[j]) / max(seg[j], 1e-9)
        p = c[j] + (s - cum[j]) * u
        dirs = {"forward": [u], "backward": [-u], "both": [u, -u]}[lane.direction]
        out += [np.stack([p - 0.5 * size * d, p + 0.5 * size * d]) for d in dirs]
    return out


def agent_entities(scenario: Any, episode: Any) -> list[Entity]:
    """True paths (the trail so far) and footprints of target and observer at every grid step."""
    from ..scenario.scenario import footprint_corners

    L, W = scenario.footprint
    fo = scenario.spec.observer.footprint
    out = [
        Entity(
            "agents/observer/plan",
            "lines",
            None,
            (np.asarray(scenario.observer.waypoints, float),),
            _colours(OBSERVER_COLOUR, 1, 0.6),
        )
    ]
    times = np.asarray(episode.times_s, float)
    for name, states, (fl, fw), col in (
        ("target", np.asarray(episode.target, float), (L, W), TARGET_COLOUR),
        (
            "observer",
            np.asarray(episode.observer, float),
            (fo.length_m, fo.width_m),
            OBSERVER_COLOUR,
        ),
    ):
        corners = footprint_corners(states, fl, fw)  # (N, 4, 2), one batch for the whole episode
        c1 = _colours(col, 1)
        for k, t in enumerate(times):
            t = float(t)
            out.append(Entity(f"agents/{name}/footprint", "loops", t, (corners[k],), c1))
            out.append(Entity(f"agents/{name}/path", "lines", t, (states[: k + 1, :2],), c1))
    obs = list(episode.observations)
    for j, o in enumerate(obs):
        seen = obs[: j + 1]
        out.append(
            Entity(
                "observations",
                "points",
                float(o.t_s),
                tuple(np.asarray([s.xy], float) for s in seen),
                _colours(OBS_COLOUR, len(seen)),
                radii_m=np.array([s.sigma_m for s in seen], float),
                labels=tuple(f"{s.t_s:g} s, σ {s.sigma_m:g} m" for s in seen),
                props={"sigma_m": tuple(f"{s.sigma_m:g}" for s in seen)},
            )
        )
    return out


def _verdict_entities(prefix: str, t: float, ev: list[TreeEvent], extra: dict) -> list[Entity]:
    """One entity per verdict (kept / rejected) so a viewer can toggle them."""
    if not ev:
        return []
    traj = (
        np.concatenate([e.trajectories[:, :, :2] for e in ev])
        if len(ev) > 1
        else ev[0].trajectories
    )
    feas = np.concatenate([e.feasible for e in ev])
    reasons = [r for e in ev for r in e.reasons]
    out = []
    for name, mask, col in (
        ("kept", feas, VERDICT_COLOURS["feasible"]),
        ("rejected", ~feas, VERDICT_COLOURS["rejected"]),
    ):
        idx = np.flatnonzero(mask)
        rs = tuple(",".join(reasons[i]) or "feasible" for i in idx)
        out.append(
            Entity(
                f"{prefix}/{name}",
                "lines",
                t,
                tuple(np.asarray(traj[i], float) for i in idx),
                _colours(col, len(idx), 0.85),
                width_m=0.3,
                labels=rs if name == "rejected" else (),
                props={
                    "verdict": ("feasible" if name == "kept" else "rejected",) * len(idx),
                    "reasons": rs,
                }
                | {k: (str(v),) * len(idx) for k, v in extra.items()},
            )
        )
    return out


def update_entities(
    scenario: Any, episode: Any, record: Any, gt: Any = None, events: Sequence[TreeEvent] = ()
) -> list[Entity]:
    """Everything of one update at its time t0: estimate, tree, output set, Γ*, truth, scalars."""
    row, res, ctx = record.row, record.result, record.context
    t = float(ctx.t0_s)
    m = int(row["update"])
    est = ctx.estimate
    x, y, h, v = (float(a) for a in np.asarray(est.state, float))
    ring = np.linspace(0.0, 2 * np.pi, 33)
    r_pos = max(2 * float(est.position_sigma_m), 0.1)
    reach = max(v * scenario.horizon_s / 6, 1.0)
    out = [
        Entity(
            "forecast/estimate/position",
            "loops",
            t,
            (np.c_[x + r_pos * np.cos(ring), y + r_pos * np.sin(ring)],),
            _colours(EST_COLOUR, 1),
            labels=(f"M{m} estimate {v:.2f} m/s (2σ circle)",),
        ),
        Entity(
            "forecast/estimate/heading",
            "arrows",
            t,
            (np.array([[x, y], [x + reach * np.cos(h), y + reach * np.sin(h)]]),),
            _colours(EST_COLOUR, 1),
            props={"heading_sigma_rad": (f"{float(est.heading_sigma_rad):.3f}",)},
        ),
    ]
    levels = sorted({e.level for e in events if e.kind in ("proposal", "counterfactual")})
    for lv in levels:
        for kind, name in (("proposal", "proposals"), ("counterfactual", "counterfactuals")):
            ev = [e for e in events if e.kind == kind and e.level == lv]
            out += _verdict_entities(f"forecast/L{lv + 1}/{name}", t, ev, {"level": lv + 1})
    out += _verdict_entities(
        "forecast/pruned_previous", t, [e for e in events if e.kind == "prune"], {}
    )
    hyps = np.asarray(res.hypotheses, float)
    feas = np.asarray(res.feasible, bool)
    out.append(
        Entity(
            "forecast/output",
            "lines",
            t,
            tuple(hyps[i, :, :2] for i in range(len(hyps))),
            np.stack(
                [
                    np.array(rgba(VERDICT_COLOURS["feasible" if f else "rejected"]), np.uint8)
                    for f in feas
                ]
            )
            if len(feas)
            else np.zeros((0, 4), np.uint8),
            width_m=0.4,
            props={"verdict": tuple("feasible" if f else "rejected" for f in feas)},
        )
    )
    if gt is not None:
        g = np.asarray(gt.trajectories, float)
        idx = (
            np.unique(np.linspace(0, len(g) - 1, min(len(g), GT_SAMPLE)).round().astype(int))
            if len(g)
            else []
        )
        out.append(
            Entity(
                "forecast/groundtruth_sample",
                "lines",
                t,
                tuple(g[i, :, :2] for i in idx),
                _colours(GT_COLOUR, len(idx), 0.35),
                width_m=0.15,
                props={"of_size": (str(len(g)),) * len(idx)},
            )
        )
    true = np.asarray(episode.true_future(m - 1), float)
    out.append(
        Entity(
            "forecast/true_future",
            "lines",
            t,
            (true[:, :2],),
            _colours(TRUE_FUTURE_COLOUR, 1),
            width_m=0.6,
        )
    )
    invalid = row.get("invalid_fraction")
    for key, val in (
        ("coverage", row.get("coverage")),
        ("oracle_coverage", row.get("oracle_coverage")),
        ("invalid_pct", None if invalid is None else 100.0 * invalid),
        ("calls", row.get("calls")),
        ("tokens", row.get("tokens")),
    ):
        out.append(
            Entity(f"metrics/{key}", "scalar", t, value=float("nan") if val is None else float(val))
        )
    out.append(
        Entity("forecast/rationale", "text", t, text=f"M{m}: {res.rationale or '(no rationale)'}")
    )
    return out


def build_recording(
    scenario: Any,
    episode: Any,
    records: Sequence[Any],
    gts: Sequence[Any] | None = None,
    *,
    events: Sequence[Sequence[TreeEvent]] | None = None,
    meta: dict[str, Any] | None = None,
) -> Recording:
    """The recording of one run (nothing recomputed).

    Args:
        scenario: the compiled scenario (its map layers; a CommonRoad import works the same).
        episode: the episode (true states, observations).
        records: per update an object with ``row`` (results.csv's row), ``result``
            (:class:`~trace_forecast.reasoning.base.UpdateResult`) and ``context``
            (:class:`~trace_forecast.reasoning.base.UpdateContext`): ``EpisodeRun.records``.
        gts: Γ* per update (``.trajectories``), subsampled to ``GT_SAMPLE``.
        events: per update the :class:`TreeEvent` list; default each record's ``events``.
        meta: task, method, proposer, seed (only names and numbers belong here).
    """
    ents = map_entities(scenario) + agent_entities(scenario, episode)
    per_update = []
    for i, rec in enumerate(records):
        ev = events[i] if events is not None else getattr(rec, "events", ())
        gt = gts[i] if gts is not None else None
        per_update.append(update_entities(scenario, episode, rec, gt, ev))
    # A path an update lacks (a tree level it did not reach) is logged empty at its time, so a
    # viewer does not keep showing the previous update's there.
    kinds = {e.path: e.kind for es in per_update for e in es}
    for es in per_update:
        have = {e.path for e in es}
        t = es[0].t_s
        es += [Entity(p, k, t) for p, k in sorted(kinds.items()) if p not in have]
        ents += es
    return Recording(dict(meta or {}), ents)


def tree_counts(events: Sequence[TreeEvent]) -> list[dict[str, int]]:
    """Per tree level the number of proposals and counterfactuals and how many F kept (for run.json)."""
    levels = sorted({e.level for e in events if e.kind in ("proposal", "counterfactual")})
    out = []
    for lv in levels:
        d: dict[str, int] = {"level": lv + 1}
        for kind, name in (("proposal", "proposals"), ("counterfactual", "counterfactuals")):
            ev = [e for e in events if e.kind == kind and e.level == lv]
            d[name] = sum(len(e.feasible) for e in ev)
            d[f"{name}_kept"] = sum(int(e.feasible.sum()) for e in ev)
        out.append(d)
    return out


def record_run(
    recording: Recording, *, rerun: str | Path | None = None, mcap: str | Path | None = None
) -> dict[str, str]:
    """Write the asked-for files; returns ``{"rerun": path, "mcap": path}`` as given."""
    out = {}
    if rerun:
        out["rerun"] = str(recording.write_rerun(rerun))
    if mcap:
        out["mcap"] = str(recording.write_mcap(mcap))
    return out


# --- bench --record: one chosen (task, method, run) of a bench, recorded where it runs ------------
# The request travels in the bench's RunContext (bench/context.py, pickled with every job), so it
# reaches the worker processes; the worker that runs the chosen episode writes the files itself.


def parse_record_spec(spec: str) -> tuple[str, str, int]:
    """``TASK:METHOD:RUN`` (``T2:trace:0``; TASK may itself hold ``:``) → (task, method, run)."""
    from ..errors import InputError

    parts = spec.rsplit(":", 2)
    if len(parts) != 3 or not parts[0] or not parts[1] or not parts[2].isdigit():
        raise InputError(
            f"--record {spec!r}: expected TASK:METHOD:RUN, e.g. T2:trace:0 (RUN a whole number ≥ 0)"
        )
    return parts[0], parts[1], int(parts[2])


def request_recording(
    scenario_id: str, method: str, run: int, *, rerun: Any = None, mcap: Any = None
) -> Any:
    """The request to record (``scenario_id``, ``method``, ``run``) to these files: a
    :class:`~trace_forecast.bench.context.RecordRequest` for the bench's ``RunContext``."""
    from ..bench.context import RecordRequest

    return RecordRequest(
        task=scenario_id,
        method=method,
        run=int(run),
        rerun=str(Path(rerun).resolve()) if rerun else None,
        mcap=str(Path(mcap).resolve()) if mcap else None,
    )


def recording_request(
    scenario_id: str, method: str, run: int, context: Any = None
) -> dict[str, Any] | None:
    """The request of ``context`` (a RunContext) as a dict if it names this episode, else None."""
    req = context.record_for(scenario_id, method, run) if context is not None else None
    return None if req is None else req.as_dict()


def write_requested(req: dict[str, Any], scenario: Any, run: Any, gts: Sequence[Any]) -> dict:
    """Record an ``EpisodeRun`` kept for ``req`` (from :func:`recording_request`)."""
    rows = run.rows
    meta = {
        "task": scenario.id,
        "method": rows[0]["method"] if rows else req["method"],
        "proposer": rows[0]["proposer"] if rows else "",
        "seed": int(req["run"]),
    }
    rec = build_recording(scenario, run.episode, run.records, gts, meta=meta)
    return record_run(rec, rerun=req.get("rerun"), mcap=req.get("mcap"))
