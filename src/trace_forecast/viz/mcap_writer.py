"""Write a :class:`~trace_forecast.viz.recording.Recording` as an MCAP file for Foxglove (extra ``foxglove``).

Foxglove's well-known schemas in JSON encoding (schema encoding ``jsonschema``, message encoding
``json``), so the file opens in Foxglove's 3D, Plot and Log panels without a custom layout:

* every geometric entity → topic ``/{path}``, schema ``foxglove.SceneUpdate``: each message first
  deletes the topic's previous entities, then holds one ``SceneEntity`` per item (id
  ``{path}#{i}``, ``metadata`` = the item's properties: verdict, reason codes, level...) with a
  ``LinePrimitive`` (polylines, outlines), ``SpherePrimitive`` (observations, diameter 2σ) or
  ``ArrowPrimitive`` (lane directions, estimated heading), in frame ``map`` on the ground plane z = 0;
* scalars → ``/{path}``, schema ``trace_forecast.Scalar`` (``{"t_s", "value"}``; plot ``.value``);
* texts → ``/{path}``, schema ``foxglove.Log``.

Log and publish times are the simulation time [ns from t = 0]; the static map is published at 0
with an infinite lifetime.
"""

from __future__ import annotations

import functools
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import require
from .recording import Entity, Recording

FRAME = "map"

_VEC3 = {
    "type": "object",
    "properties": {"x": {"type": "number"}, "y": {"type": "number"}, "z": {"type": "number"}},
}
_QUAT = {
    "type": "object",
    "properties": {k: {"type": "number"} for k in ("x", "y", "z", "w")},
}
_POSE = {"type": "object", "properties": {"position": _VEC3, "orientation": _QUAT}}
_COLOR = {"type": "object", "properties": {k: {"type": "number"} for k in ("r", "g", "b", "a")}}
_TIME = {
    "type": "object",
    "properties": {"sec": {"type": "integer", "minimum": 0}, "nsec": {"type": "integer"}},
}
_LINE = {
    "title": "foxglove.LinePrimitive",
    "type": "object",
    "properties": {
        "type": {"type": "integer", "description": "0 LINE_STRIP, 1 LINE_LOOP, 2 LINE_LIST"},
        "pose": _POSE,
        "thickness": {"type": "number"},
        "scale_invariant": {"type": "boolean"},
        "points": {"type": "array", "items": _VEC3},
        "color": _COLOR,
        "colors": {"type": "array", "items": _COLOR},
        "indices": {"type": "array", "items": {"type": "integer"}},
    },
}
_SPHERE = {
    "title": "foxglove.SpherePrimitive",
    "type": "object",
    "properties": {"pose": _POSE, "size": _VEC3, "color": _COLOR},
}
_ARROW = {
    "title": "foxglove.ArrowPrimitive",
    "type": "object",
    "properties": {
        "pose": _POSE,
        "shaft_length": {"type": "number"},
        "shaft_diameter": {"type": "number"},
        "head_length": {"type": "number"},
        "head_diameter": {"type": "number"},
        "color": _COLOR,
    },
}
_EMPTY_ARRAY = {"type": "array", "items": {"type": "object"}}
SCENE_UPDATE = {
    "title": "foxglove.SceneUpdate",
    "type": "object",
    "properties": {
        "deletions": {
            "type": "array",
            "items": {
                "title": "foxglove.SceneEntityDeletion",
                "type": "object",
                "properties": {
                    "timestamp": _TIME,
                    "type": {"type": "integer", "description": "0 MATCHING_ID, 1 ALL"},
                    "id": {"type": "string"},
                },
            },
        },
        "entities": {
            "type": "array",
            "items": {
                "title": "foxglove.SceneEntity",
                "type": "object",
                "properties": {
                    "timestamp": _TIME,
                    "frame_id": {"type": "string"},
                    "id": {"type": "string"},
                    "lifetime": _TIME,
                    "frame_locked": {"type": "boolean"},
                    "metadata": {
                        "type": "array",
                        "items": {
                            "title": "foxglove.KeyValuePair",
                            "type": "object",
                            "properties": {"key": {"type": "string"}, "value": {"type": "string"}},
                        },
                    },
                    "arrows": {"type": "array", "items": _ARROW},
                    "cubes": _EMPTY_ARRAY,
                    "spheres": {"type": "array", "items": _SPHERE},
                    "cylinders": _EMPTY_ARRAY,
                    "lines": {"type": "array", "items": _LINE},
                    "triangles": _EMPTY_ARRAY,
                    "texts": _EMPTY_ARRAY,
                    "models": _EMPTY_ARRAY,
                },
            },
        },
    },
}
LOG = {
    "title": "foxglove.Log",
    "type": "object",
    "properties": {
        "timestamp": _TIME,
        "level": {"type": "integer", "description": "1 DEBUG, 2 INFO, 3 WARNING, 4 ERROR, 5 FATAL"},
        "message": {"type": "string"},
        "name": {"type": "string"},
        "file": {"type": "string"},
        "line": {"type": "integer", "minimum": 0},
    },
}
SCALAR = {
    "title": "trace_forecast.Scalar",
    "type": "object",
    "properties": {"t_s": {"type": "number"}, "value": {"type": ["number", "null"]}},
}
SCHEMAS = {
    "foxglove.SceneUpdate": SCENE_UPDATE,
    "foxglove.Log": LOG,
    "trace_forecast.Scalar": SCALAR,
}
_IDENTITY = {
    "position": {"x": 0.0, "y": 0.0, "z": 0.0},
    "orientation": {"x": 0, "y": 0, "z": 0, "w": 1},
}
_IDENTITY_JSON = json.dumps(_IDENTITY, separators=(",", ":"))


def _time(ns: int) -> dict[str, int]:
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _colour(c: np.ndarray) -> dict[str, float]:
    r, g, b, a = (round(float(v) / 255.0, 4) for v in c)
    return {"r": r, "g": g, "b": b, "a": a}


def _points(a: np.ndarray) -> list[dict[str, float]]:
    return [{"x": x, "y": y, "z": 0.0} for x, y in np.round(np.asarray(a, float), 3).tolist()]


def _primitive(e: Entity, i: int, colour: dict[str, float]) -> tuple[str, dict[str, Any]]:
    a = np.asarray(e.items[i], float)
    if e.kind in ("lines", "loops"):
        return "lines", {
            "type": 1 if e.kind == "loops" else 0,
            "pose": _IDENTITY,
            "thickness": e.width_m,
            "scale_invariant": False,
            "points": _points(a),
            "color": colour,
            "colors": [],
            "indices": [],
        }
    if e.kind == "points":
        d = 2.0 * float(e.radii_m[i]) if e.radii_m is not None else 1.0
        x, y = (float(v) for v in a[0])
        return "spheres", {
            "pose": {
                "position": {"x": x, "y": y, "z": 0.0},
                "orientation": _IDENTITY["orientation"],
            },
            "size": {"x": d, "y": d, "z": 0.05 * d},
            "color": colour,
        }
    if e.kind == "arrows":
        (x0, y0), (x1, y1) = a.tolist()
        length = math.hypot(x1 - x0, y1 - y0)
        yaw = math.atan2(y1 - y0, x1 - x0)
        return "arrows", {
            "pose": {
                "position": {"x": x0, "y": y0, "z": 0.0},
                "orientation": {"x": 0.0, "y": 0.0, "z": math.sin(yaw / 2), "w": math.cos(yaw / 2)},
            },
            "shaft_length": 0.7 * length,
            "shaft_diameter": 0.08 * length,
            "head_length": 0.3 * length,
            "head_diameter": 0.25 * length,
            "color": colour,
        }
    raise ValueError(f"entity kind {e.kind!r} at {e.path} has no scene primitive")


@functools.lru_cache(maxsize=256)
def _points_format(n: int) -> str:
    return ",".join(['{"x":%.3f,"y":%.3f,"z":0}'] * n)


def _points_json(a: np.ndarray) -> str:
    """``(N, 2)`` [m] → the JSON of N ``foxglove.Point3`` (millimetres are enough for a viewer).

    One %-format per polyline: a recording holds ~4·10⁵ points, and a dict (or an f-string) per
    point costs ~5x more, most of the T3 budget of < 2 s for both files.
    """
    a = np.asarray(a, float)
    return _points_format(len(a)) % tuple(a.ravel().tolist())


_EMPTY = ("arrows", "cubes", "spheres", "cylinders", "lines", "triangles", "texts", "models")


# The fields of a SceneEntity around its one filled primitive field, as constant text.
_AROUND = {
    f: (
        ",".join(f'"{k}":[]' for k in _EMPTY[: _EMPTY.index(f)]),
        ",".join(f'"{k}":[]' for k in _EMPTY[_EMPTY.index(f) + 1 :]),
    )
    for f in _EMPTY
}


def _entity_json(e: Entity, i: int, ts: str, colour: str, meta_json: str) -> str:
    if e.kind in ("lines", "loops"):
        field = "lines"
        kind = 1 if e.kind == "loops" else 0
        prim = (
            f'{{"type":{kind},"pose":{_IDENTITY_JSON},"thickness":{float(e.width_m)!r},'
            f'"scale_invariant":false,"points":[{_points_json(e.items[i])}],'
            f'"color":{colour},"colors":[],"indices":[]}}'
        )
    else:
        field, d = _primitive(e, i, json.loads(colour))
        prim = json.dumps(d)
    before, after = _AROUND[field]
    fields = ",".join(x for x in (before, f'"{field}":[{prim}]', after) if x)
    return (
        f'{{"timestamp":{ts},"frame_id":"{FRAME}","id":{json.dumps(f"{e.path}#{i}")},'
        f'"lifetime":{{"sec":0,"nsec":0}},"frame_locked":true,"metadata":{meta_json},{fields}}}'
    )


def _metadata(e: Entity) -> list[str]:
    """Per item the JSON of its ``foxglove.KeyValuePair`` list (values repeat: encoded once each)."""
    enc: dict[str, str] = {}

    def j(v: str) -> str:
        if v not in enc:
            enc[v] = json.dumps(v)
        return enc[v]

    cols = [(j(k), [str(x) for x in v]) for k, v in e.props.items()]
    if e.labels:
        cols.append((j("label"), list(e.labels)))
    return [
        "[" + ",".join(f'{{"key":{k},"value":{j(v[i])}}}' for k, v in cols) + "]"
        for i in range(e.count)
    ]


def scene_update(e: Entity, ns: int) -> str:
    """The ``foxglove.SceneUpdate`` JSON of one geometric entity at time ``ns`` [ns]: first delete
    the topic's entities, then one ``SceneEntity`` per item."""
    ts = json.dumps(_time(ns))
    white = np.full((max(e.count, 1), 4), 255, np.uint8)
    cols = e.colours if e.colours is not None and len(e.colours) else white
    col_json: dict[tuple, str] = {}
    for c in map(tuple, np.asarray(cols).tolist()):
        if c not in col_json:
            col_json[c] = json.dumps(_colour(np.asarray(c)))
    keys = [tuple(c) for c in np.asarray(cols).tolist()]
    meta = _metadata(e)
    ents = ",".join(
        _entity_json(e, i, ts, col_json[keys[min(i, len(keys) - 1)]], meta[i])
        for i in range(e.count)
    )
    return f'{{"deletions":[{{"timestamp":{ts},"type":1,"id":""}}],"entities":[{ents}]}}'


def _message(e: Entity, ns: int) -> tuple[str, str]:
    if e.kind == "scalar":
        v = None if math.isnan(e.value) else e.value
        return "trace_forecast.Scalar", json.dumps({"t_s": e.t_s, "value": v})
    if e.kind == "text":
        return "foxglove.Log", json.dumps(
            {
                "timestamp": _time(ns),
                "level": 2,
                "message": e.text,
                "name": e.path,
                "file": "",
                "line": 0,
            }
        )
    return "foxglove.SceneUpdate", scene_update(e, ns)


def write_mcap(recording: Recording, path: str | Path) -> Path:
    """Write ``recording`` to ``path`` (``.mcap``); returns the path."""
    require("mcap", "foxglove", "--mcap recordings")
    from mcap.writer import CompressionType, Writer

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    ents = sorted(recording.entities, key=lambda e: -1.0 if e.t_s is None else e.t_s)
    with path.open("wb") as f:
        w = Writer(f, compression=CompressionType.LZ4)  # ~3x faster than zstd here
        w.start(profile="", library="trace-forecast")
        schema_ids: dict[str, int] = {}
        channels: dict[str, int] = {}
        seq: dict[str, int] = {}
        if recording.meta:
            w.add_metadata("run", {k: str(v) for k, v in recording.meta.items()})
        for e in ents:
            ns = 0 if e.t_s is None else round(e.t_s * 1e9)
            schema, msg = _message(e, ns)
            if schema not in schema_ids:
                schema_ids[schema] = w.register_schema(
                    name=schema, encoding="jsonschema", data=json.dumps(SCHEMAS[schema]).encode()
                )
            topic = "/" + e.path
            if topic not in channels:
                channels[topic] = w.register_channel(
                    topic=topic, message_encoding="json", schema_id=schema_ids[schema]
                )
            seq[topic] = seq.get(topic, -1) + 1
            w.add_message(
                channel_id=channels[topic],
                log_time=ns,
                publish_time=ns,
                sequence=seq[topic],
                data=msg.encode(),
            )
        w.finish()
    return path
