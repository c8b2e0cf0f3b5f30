"""Read a recording back with the viewers' own readers and draw what it holds at one time.

Rerun's viewer and Foxglove's web app need a display (and Foxglove the internet); where neither
runs, :func:`draw_readback` shows what a viewer would: every geometric entity as the file stores it
at time ``t_s``, read with ``rerun.chunk.RrdReader`` or ``mcap.reader`` — not the run's own data.
Used for the pictures in docs/viewers.md (``python -m trace_forecast.viz.readback FILE T OUT``).
"""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError, require


@dataclass(frozen=True)
class Shape:
    """One drawable read back: ``kind`` ``line`` | ``loop`` | ``circle`` | ``arrow``, points (N, 2) [m],
    RGBA in 0..1, width [m] (lines) or radius [m] (circles)."""

    path: str
    kind: str
    points: np.ndarray
    rgba: tuple[float, float, float, float]
    size_m: float


def _latest(times: list[float | None], t_s: float) -> int | None:
    best = None
    for i, t in enumerate(times):
        if t is None or t <= t_s + 1e-9:
            if best is None or times[best] is None or (t is not None and t >= times[best]):
                best = i
    return best


def _unpack(c: int) -> tuple[float, float, float, float]:
    return tuple(((c >> s) & 0xFF) / 255.0 for s in (24, 16, 8, 0))  # type: ignore[return-value]


def read_rrd(path: str | Path, t_s: float) -> list[Shape]:
    """The geometry of a ``.rrd`` at ``t_s`` [s] (each entity's latest row, static rows too)."""
    rr = require("rerun", "rerun", "reading .rrd recordings")
    rows: dict[str, tuple[float | None, Any, int]] = {}
    for ch in rr.chunk.RrdReader(path).stream():
        b = ch.to_record_batch()
        names = b.schema.names
        times = (
            [None] * b.num_rows
            if ch.is_static or "sim_time" not in names
            else [t.total_seconds() for t in b.column("sim_time").to_pylist()]
        )
        i = _latest(times, t_s)
        if i is None:
            continue
        old = rows.get(ch.entity_path)
        if old is None or old[0] is None or (times[i] is not None and times[i] >= old[0]):
            rows[ch.entity_path] = (times[i], b, i)
    out = []
    for p, (_, b, i) in sorted(rows.items()):
        col = {n.split(":")[-1]: b.column(n)[i].as_py() for n in b.schema.names if ":" in n}
        cols = [_unpack(c) for c in (col.get("colors") or [])]
        radii = col.get("radii") or []

        def pick(seq, j, default):
            return seq[min(j, len(seq) - 1)] if seq else default

        if col.get("strips") is not None:
            for j, s in enumerate(col["strips"]):
                a = np.asarray(s, float)[:, :2]
                out.append(
                    Shape(p, "line", a, pick(cols, j, (0, 0, 0, 1)), 2 * pick(radii, j, 0.2))
                )
        elif col.get("positions") is not None and "Points3D" in str(b.schema):
            for j, s in enumerate(col["positions"]):
                a = np.asarray([s], float)[:, :2]
                out.append(Shape(p, "circle", a, pick(cols, j, (0, 0, 0, 1)), pick(radii, j, 0.5)))
        elif col.get("vectors") is not None:
            for j, (o, v) in enumerate(zip(col["origins"], col["vectors"], strict=True)):
                a = np.asarray([o, np.add(o, v)], float)[:, :2]
                out.append(Shape(p, "arrow", a, pick(cols, j, (0, 0, 0, 1)), 0.0))
    return out


def read_mcap(path: str | Path, t_s: float) -> list[Shape]:
    """The geometry of an ``.mcap`` at ``t_s`` [s]: each SceneUpdate topic's latest message."""
    reader = require("mcap.reader", "foxglove", "reading .mcap recordings")
    latest: dict[str, dict] = {}
    with open(path, "rb") as f:
        for schema, channel, m in reader.make_reader(f).iter_messages():
            if schema.name == "foxglove.SceneUpdate" and m.log_time <= t_s * 1e9 + 1:
                latest[channel.topic] = json.loads(m.data)
    out = []
    for topic, msg in sorted(latest.items()):
        for e in msg["entities"]:
            for ln in e["lines"]:
                a = np.array([[q["x"], q["y"]] for q in ln["points"]], float)
                c = ln["color"]
                kind = "loop" if ln["type"] == 1 else "line"
                out.append(Shape(topic, kind, a, (c["r"], c["g"], c["b"], c["a"]), ln["thickness"]))
            for sp in e["spheres"]:
                q, c = sp["pose"]["position"], sp["color"]
                out.append(
                    Shape(
                        topic,
                        "circle",
                        np.array([[q["x"], q["y"]]]),
                        (c["r"], c["g"], c["b"], c["a"]),
                        sp["size"]["x"] / 2,
                    )
                )
            for ar in e["arrows"]:
                q, o, c = ar["pose"]["position"], ar["pose"]["orientation"], ar["color"]
                yaw = 2 * np.arctan2(o["z"], o["w"])
                n = ar["shaft_length"] + ar["head_length"]
                a = np.array(
                    [[q["x"], q["y"]], [q["x"] + n * np.cos(yaw), q["y"] + n * np.sin(yaw)]]
                )
                out.append(Shape(topic, "arrow", a, (c["r"], c["g"], c["b"], c["a"]), 0.0))
    return out


def draw_readback(
    path: str | Path,
    t_s: float,
    out: str | Path,
    *,
    skip: tuple[str, ...] = (),
    view: tuple[float, float, float, float] | None = None,
) -> Path:
    """Draw the entities of a ``.rrd`` or ``.mcap`` at ``t_s`` [s] to a PNG; returns ``out``.

    ``skip``: path prefixes left out (e.g. the tree's thousands of counterfactuals).
    ``view``: (xmin, xmax, ymin, ymax) [m]; default the data's extent.
    """
    path = Path(path)
    if path.suffix == ".rrd":
        shapes, reader = read_rrd(path, t_s), "rerun.chunk.RrdReader"
    elif path.suffix == ".mcap":
        shapes, reader = read_mcap(path, t_s), "mcap.reader.make_reader"
    else:
        raise InputError(f"{path.name}: expected a .rrd or .mcap recording")
    shapes = [s for s in shapes if not s.path.lstrip("/").startswith(skip)]
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Circle

    fig = Figure(figsize=(8, 4.6), dpi=128)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    ax.set_facecolor("#f4f4f4")
    for s in shapes:
        a = s.points
        if s.kind in ("line", "loop"):
            if s.kind == "loop":
                a = np.vstack([a, a[:1]])
            ax.plot(a[:, 0], a[:, 1], color=s.rgba, lw=max(0.4, min(2.0, 2 * s.size_m)))
        elif s.kind == "circle":
            ax.add_patch(Circle(a[0], s.size_m, color=s.rgba, alpha=0.6))
        else:
            ax.annotate("", xy=a[1], xytext=a[0], arrowprops={"arrowstyle": "-|>", "color": s.rgba})
    if view is not None:
        ax.set_xlim(view[0], view[1])
        ax.set_ylim(view[2], view[3])
    ax.set_aspect("equal")
    ax.grid(alpha=0.3)
    ax.set_xlabel("x [m] (east)", fontsize=8)
    ax.set_ylabel("y [m] (north)", fontsize=8)
    ax.tick_params(labelsize=7)
    n_paths = len({s.path for s in shapes})
    ax.set_title(
        f"{path.name} read back with {reader} at t = {t_s:g} s: {len(shapes)} shapes, "
        f"{n_paths} entities",
        fontsize=8.5,
    )
    fig.tight_layout()
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=128)
    return Path(out)


if __name__ == "__main__":
    if len(sys.argv) < 4:
        raise SystemExit("usage: python -m trace_forecast.viz.readback FILE T_S OUT.png [SKIP...]")
    draw_readback(sys.argv[1], float(sys.argv[2]), sys.argv[3], skip=tuple(sys.argv[4:]))
