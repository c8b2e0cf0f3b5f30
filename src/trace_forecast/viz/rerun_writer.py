"""Write a :class:`~trace_forecast.viz.recording.Recording` as a Rerun ``.rrd`` file (extra ``rerun``).

One timeline, ``sim_time`` (simulation seconds); the map is static. Geometry lies on the ground
plane z = 0 of a right-handed z-up 3D space (Rerun's 2D views point y down; a map's y is north). Every entity path of the
recording is a Rerun entity path, so the viewer's tree toggles map layers, agents, each tree level's
proposals / counterfactuals (kept / rejected), the output set, Γ*'s sample and the truth. Per-item
verdicts and reason codes are ``AnyValues`` components (shown on hover / selection) and, for rejected
ones, labels. A blueprint lays out the map, the scalar series and the rationale.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ..errors import require
from .recording import Entity, Recording

TIMELINE = "sim_time"


def _xyz(a: np.ndarray, closed: bool = False) -> np.ndarray:
    """``(N, 2)`` map points [m] → ``(N, 3)`` on the ground plane z = 0 (closed: first point again)."""
    a = np.asarray(a, np.float32).reshape(-1, 2)
    if closed and len(a):
        a = np.vstack([a, a[:1]])
    out = np.zeros((len(a), 3), np.float32)
    out[:, :2] = a
    return out


def _strips(rr: Any, items: tuple[np.ndarray, ...], closed: bool) -> Any:
    """The strips as one Arrow array of Rerun's LineStrip3D type: rerun converts a list of arrays
    strip by strip (~35 µs each, 10⁴ strips in a T3 run); this is one concatenation."""
    import pyarrow as pa

    dt = rr.components.LineStrip3DBatch._ARROW_DATATYPE
    parts = [_xyz(a, closed) for a in items]
    pts = np.concatenate(parts) if parts else np.zeros((0, 3), np.float32)
    off = np.r_[0, np.cumsum([len(p) for p in parts], dtype=np.int64)].astype(np.int32)
    inner = pa.FixedSizeListArray.from_arrays(pa.array(pts.ravel()), type=dt.value_type)
    arr = pa.ListArray.from_arrays(pa.array(off), inner, type=dt)
    return arr if arr.type == dt else [_xyz(a, closed) for a in items]


def _archetypes(rr: Any, e: Entity) -> list[Any]:
    cols = e.colours if e.colours is not None and len(e.colours) else None
    labels = list(e.labels) if e.labels else None
    if e.kind in ("lines", "loops"):
        strips = _strips(rr, e.items, e.kind == "loops")
        arch = [rr.LineStrips3D(strips, colors=cols, radii=0.5 * e.width_m, labels=labels)]
    elif e.kind == "points":
        pos = _xyz(np.concatenate(e.items)) if e.items else np.zeros((0, 3), np.float32)
        arch = [rr.Points3D(pos, radii=e.radii_m, colors=cols, labels=labels)]
    elif e.kind == "arrows":
        a = np.stack(e.items) if e.items else np.zeros((0, 2, 2))
        o, tip = _xyz(a[:, 0]), _xyz(a[:, 1])
        arch = [rr.Arrows3D(origins=o, vectors=tip - o, colors=cols)]
    elif e.kind == "scalar":
        return [rr.Scalars(e.value)]
    elif e.kind == "text":
        return [rr.TextDocument(e.text)]
    else:
        raise ValueError(f"unknown entity kind {e.kind!r} at {e.path}")
    if e.props and e.count:
        arch.append(rr.AnyValues(**{k: list(v) for k, v in e.props.items()}))
    return arch


def _blueprint(rr: Any) -> Any:
    rrb = rr.blueprint
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(name="map (x east, y north, z up)", origin="/"),
            rrb.Vertical(
                rrb.TimeSeriesView(name="metrics", origin="/metrics"),
                rrb.TextDocumentView(name="rationale", origin="/forecast/rationale"),
            ),
            column_shares=[3, 1],
        ),
        collapse_panels=False,
    )


def write_rerun(recording: Recording, path: str | Path) -> Path:
    """Write ``recording`` to ``path`` (``.rrd``); returns the path."""
    rr = require("rerun", "rerun", "--rerun recordings")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    meta = recording.meta
    rid = "-".join(str(meta.get(k, "")) for k in ("task", "method", "seed"))
    rec = rr.RecordingStream(
        "trace_forecast", recording_id=rid or None, make_default=False, make_thread_default=False
    )
    rec.save(path, default_blueprint=_blueprint(rr))
    rec.send_recording_name(
        f"{meta.get('task', '')} · {meta.get('method', '')} · "
        f"{meta.get('proposer', '')} · seed {meta.get('seed', '')}"
    )
    # Everything is on the simulation's time line; wall-clock log times would only differ per run.
    rec.set_log_time_enabled(False)
    rec.set_log_tick_enabled(False)
    rec.log("/", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    if meta:
        rec.log("run", rr.AnyValues(**{k: str(v) for k, v in meta.items()}), static=True)
    for e in sorted(recording.entities, key=lambda e: -1.0 if e.t_s is None else e.t_s):
        if e.t_s is None:
            rec.log(e.path, *_archetypes(rr, e), static=True)
        else:
            rec.set_time(TIMELINE, duration=e.t_s)
            rec.log(e.path, *_archetypes(rr, e))
    rec.flush()
    rec.disconnect()
    return path
