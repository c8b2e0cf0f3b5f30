"""Model answers → trajectories on the request's time grid. Never raises on model output.

Accepted answer: JSON ``{"rationale": str, "trajectories": [{"label": str, "waypoints": [[x, y],
...]}]}`` anywhere in the text (bare, inside prose, or in a ``` fence; trailing text is ignored).
Waypoints are map metres, either ``horizon_steps + 1`` points from the node's last position or
``horizon_steps`` points after it. Other counts are resampled to the grid by index, i.e. the given
points are taken as evenly spaced in time over the horizon (this keeps the model's speed profile,
which arc-length resampling would flatten). Unusable waypoint sets are dropped and counted:

* ``parse.empty``: the answer is empty, blank or ``null`` (the backends count it as a failed call);
* ``parse.malformed``: no JSON, or a trajectory that is not a list of numeric pairs (or < 2 points);
* ``parse.truncated``: the JSON ends early (complete trajectories before the cut are kept);
* ``parse.nonfinite``: NaN, infinity or null in a waypoint;
* ``parse.offmap``: a waypoint outside the scenario bounds;
* ``parse.extra``: more trajectories than asked (the first ``k`` are kept).
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from ..kinematics import derive_states, invert
from ..scenario.scenario import Limits
from .realise import realise

_FENCE = re.compile(r"```(?:json|JSON)?\s*\n?(.*?)```", re.DOTALL)

# Bounds that keep parsing linear on hostile text (a server answering 10 MB of brackets took
# hours: every failed json decode counts the newlines before its position). An answer is cut at
# MAX_ANSWER_CHARS (~60x what the largest output cap, 16384 tokens, can hold); per source at
# most MAX_DECODE_TRIES JSON starts are tried (prose before an answer has a handful), and at most
# MAX_FENCES fenced blocks are looked at.
MAX_ANSWER_CHARS = 1_000_000
MAX_DECODE_TRIES = 256
MAX_FENCES = 16


class _Trajectory(BaseModel):
    model_config = ConfigDict(extra="ignore")
    label: str = ""
    waypoints: list[list[float | None]] = Field(min_length=1)


class _Answer(BaseModel):
    model_config = ConfigDict(extra="ignore")
    rationale: str = ""
    trajectories: list[Any] = Field(default_factory=list)


# The JSON schema sent as response_format / tool input schema; kept in sync with _Answer. No
# minItems/maxItems: OpenAI's strict mode rejects them (extra numbers per point are ignored).
ANSWER_SCHEMA: dict[str, Any] = {
    "type": "object",
    "properties": {
        "rationale": {"type": "string"},
        "trajectories": {
            "type": "array",
            "items": {
                "type": "object",
                "properties": {
                    "label": {"type": "string"},
                    "waypoints": {
                        "type": "array",
                        "items": {
                            "type": "array",
                            "items": {"type": "number"},
                        },
                    },
                },
                "required": ["label", "waypoints"],
                "additionalProperties": False,
            },
        },
    },
    "required": ["rationale", "trajectories"],
    "additionalProperties": False,
}


@dataclass
class ParsedAnswer:
    """What could be used of one answer.

    Attributes:
        trajectories: ``(K, horizon_steps + 1, 4)`` [x m, y m, heading rad, speed m/s]; row 0 of
            each is the node's last state.
        rationale: the model's reasoning text (labels appended).
        labels: one label per kept trajectory.
        dropped: reason code → count.
        followed: ``(K,)`` True where the sketch was realisable within the limits (see
            :func:`~trace_forecast.propose.realise.realise`).
        controls: ``(K, horizon_steps, 2)`` [acceleration m/s², curvature 1/m], the
            trajectories' controls under the one kinematic model (inverted from the followed
            states, :func:`trace_forecast.kinematics.invert`); what ``Proposal.controls`` carries.
    """

    trajectories: np.ndarray
    rationale: str
    labels: list[str] = field(default_factory=list)
    dropped: dict[str, int] = field(default_factory=dict)
    followed: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    controls: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.controls is None:
            steps = max(self.trajectories.shape[1] - 1, 0) if self.trajectories.ndim == 3 else 0
            self.controls = np.zeros((0, steps, 2))

    def proposal(self, usage: Any, proposer: str) -> Any:
        """This answer as the generator's :class:`~trace_forecast.core.Proposal` (controls too)."""
        from ..core import Proposal

        return Proposal(
            self.trajectories, self.rationale, usage, proposer, self.dropped, controls=self.controls
        )


def _count(d: dict[str, int], code: str, n: int = 1) -> None:
    if n:
        d[code] = d.get(code, 0) + n


def _decode_candidates(text: str) -> tuple[Any | None, bool]:
    """The first answer-like JSON value in ``text``, and whether the text looks truncated."""
    dec = json.JSONDecoder()
    sources = [m.group(1) for _, m in zip(range(MAX_FENCES), _FENCE.finditer(text), strict=False)]
    if text.count("```") % 2 == 1:  # an unclosed fence: the answer was cut off inside it
        sources.append(text[text.rfind("```") + 3 :].removeprefix("json"))
    sources.append(text)
    truncated = False
    for src in sources:
        end = len(src.rstrip()) - 1
        starts = re.finditer(r"[\{\[]", src)
        for _, m in zip(range(MAX_DECODE_TRIES), starts, strict=False):
            try:
                obj, _ = dec.raw_decode(src, m.start())
            except RecursionError:  # nested deeper than Python's stack: not an answer
                continue
            except json.JSONDecodeError as e:
                if e.pos >= end or e.msg.startswith("Unterminated string"):
                    # Cut off: every later bracket is inside this unfinished value.
                    truncated = True
                    break
                continue  # prose like "{see below}" before the JSON
            if isinstance(obj, dict) and ("trajectories" in obj or "waypoints" in obj):
                return obj, False
            if isinstance(obj, list) and obj and isinstance(obj[0], dict):
                return {"trajectories": obj}, False
    return None, truncated


def _salvage(text: str) -> list[dict[str, Any]]:
    """Complete ``{"waypoints": ...}`` objects in a truncated answer (those before the cut)."""
    dec = json.JSONDecoder()
    out, end, failures = [], 0, 0
    for m in re.finditer(r"\{", text):
        if m.start() < end:
            continue  # inside an object already taken
        try:
            obj, stop = dec.raw_decode(text, m.start())
        except (json.JSONDecodeError, RecursionError):
            failures += 1
            if failures > MAX_DECODE_TRIES:
                break
            continue
        if isinstance(obj, dict) and "waypoints" in obj:
            out.append(obj)
            end = stop
    return out


def _rationale_of(text: str) -> str:
    m = re.search(r'"rationale"\s*:\s*"((?:[^"\\]|\\.)*)', text)
    return m.group(1) if m else ""


def _to_grid(xy: np.ndarray, start_xy: np.ndarray, horizon_steps: int, step_m: float) -> np.ndarray:
    """``(N, 2)`` waypoints → ``(horizon_steps + 1, 2)`` with row 0 = ``start_xy``."""
    n = len(xy)
    if n == horizon_steps + 1:
        pts = xy
    elif n == horizon_steps:
        pts = np.vstack([start_xy, xy])
    else:
        # Unknown convention: the first point is the start if it lies near it.
        near = np.linalg.norm(xy[0] - start_xy) <= max(1.0, 0.5 * step_m)
        pts = xy if near else np.vstack([start_xy, xy])
        u = np.linspace(0.0, len(pts) - 1, horizon_steps + 1)
        idx = np.arange(len(pts))
        pts = np.c_[np.interp(u, idx, pts[:, 0]), np.interp(u, idx, pts[:, 1])]
    pts = np.array(pts, dtype=float)
    pts[0] = start_xy
    return pts


def parse_answer(
    text: str,
    *,
    start_state: np.ndarray,
    horizon_steps: int,
    dt_s: float,
    bounds: tuple[float, float, float, float],
    k: int,
    limits: Limits | None = None,
    follow_tol_m: float = 1.0,
) -> ParsedAnswer:
    """Parse one model answer into trajectories on the grid. Never raises on ``text``.

    Args:
        text: the raw answer.
        start_state: ``(4,)`` the node's last state; row 0 of every trajectory is set to it.
        horizon_steps: steps per continuation (output has ``horizon_steps + 1`` rows).
        dt_s: grid step [s] (for heading/speed derivation).
        bounds: ``(xmin, ymin, xmax, ymax)`` [m]; a waypoint outside drops its trajectory.
        k: how many trajectories were asked for; extra ones are dropped as ``parse.extra``.
        limits: the target's limits: the waypoints are then *followed* with the arc model
            (:mod:`~trace_forecast.propose.realise`, within ``follow_tol_m`` [m]); without them
            heading and speed only come from ``derive_states`` (rarely passes F's exact checks).
    """
    dropped: dict[str, int] = {}
    empty = np.zeros((0, horizon_steps + 1, 4))
    text = text if isinstance(text, str) else ""
    text = text[:MAX_ANSWER_CHARS]
    if not text.strip() or text.strip() == "null":
        _count(dropped, "parse.empty")
        return ParsedAnswer(empty, "", [], dropped)
    obj, truncated = _decode_candidates(text)
    if obj is None:
        items = _salvage(text) if truncated else []
        _count(dropped, "parse.truncated" if truncated else "parse.malformed")
        answer = _Answer(rationale=_rationale_of(text), trajectories=items)
    else:
        if "waypoints" in obj and "trajectories" not in obj:
            obj = {"trajectories": [obj]}
        try:
            answer = _Answer.model_validate(obj)
        except ValidationError:
            _count(dropped, "parse.malformed")
            return ParsedAnswer(empty, _rationale_of(text), [], dropped)
    start = np.asarray(start_state, dtype=float)
    step_m = max(float(start[3]) * dt_s, 1e-6)
    xmin, ymin, xmax, ymax = bounds
    kept, labels = [], []
    for item in answer.trajectories:
        try:
            tr = _Trajectory.model_validate(item)
            if any(len(w) < 2 for w in tr.waypoints):
                raise ValueError("a waypoint needs [x, y]")
        except (ValidationError, ValueError):
            _count(dropped, "parse.malformed")
            continue
        raw = [[math.nan if v is None else v for v in w[:2]] for w in tr.waypoints]
        xy = np.asarray(raw, dtype=float)
        if not np.isfinite(xy).all():
            _count(dropped, "parse.nonfinite")
            continue
        if len(xy) < 2 and not (len(xy) == 1 and horizon_steps == 1):
            _count(dropped, "parse.malformed")
            continue
        inside = (xy[:, 0] >= xmin) & (xy[:, 0] <= xmax) & (xy[:, 1] >= ymin) & (xy[:, 1] <= ymax)
        if not inside.all():
            _count(dropped, "parse.offmap")
            continue
        if len(kept) >= k:
            _count(dropped, "parse.extra")
            continue
        kept.append(_to_grid(xy, start[:2], horizon_steps, step_m))
        labels.append(tr.label)
    if not kept:
        return ParsedAnswer(empty, answer.rationale, [], dropped)
    sketch = np.stack(kept)
    if limits is not None:
        states, followed = realise(sketch, start, dt_s, limits, follow_tol_m)
    else:
        states, followed = derive_states(sketch, dt_s), np.zeros(len(sketch), bool)
        states[:, 0] = start  # continuity with the tree: each continuation starts at node[-1]
    rationale = answer.rationale
    if any(labels):
        rationale += ("\n" if rationale else "") + "labels: " + "; ".join(labels)
    return ParsedAnswer(states, rationale, labels, dropped, followed, invert(states, dt_s))


def parse_for_request(text: str, request: Any) -> ParsedAnswer:
    """:func:`parse_answer` with everything taken from a ProposalRequest (backends, replay).

    Sketches are followed within half the target's body length (``footprint length / 2``).
    """
    sc = request.scenario
    return parse_answer(
        text,
        start_state=np.asarray(request.node, dtype=float)[-1],
        horizon_steps=request.horizon_steps,
        dt_s=sc.dt_s,
        bounds=sc.bounds,
        k=request.k,
        limits=sc.limits,
        follow_tol_m=0.5 * sc.footprint[0],
    )
