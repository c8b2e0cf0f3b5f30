"""Render a scenario (map, agents, observations, hypotheses) to a PNG with metric axes.

The same picture is the VLM's input image, so it is drawn to be read at ~1024 px: a labelled
metre grid fine enough to read coordinates off, the observer and target named on the map,
lane directions as arrows, restricted zones hatched. matplotlib is imported lazily (the ``viz``
extra) and drawn with the Agg canvas directly, without pyplot, so rendering never touches global
backend state.
"""

from __future__ import annotations

import io
import math
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import MissingExtra
from .layers import (
    OBSERVER_COLOUR,
    STYLE,
    VERDICT_COLOURS,
    draw_episode,
    draw_footprint,
    draw_grid,
    draw_map,
)


def _mpl():
    try:
        import matplotlib

        matplotlib.use("Agg", force=False)
        from matplotlib import patches
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError as e:
        raise MissingExtra("matplotlib", "viz", "rendering scenes") from e
    return Figure, FigureCanvasAgg, patches


def _nice_step(span_m: float, target_ticks: int = 10) -> float:
    """A 1-2-5 tick spacing [m] giving about ``target_ticks`` labelled ticks over ``span_m``."""
    raw = span_m / target_ticks
    mag = 10 ** math.floor(math.log10(raw))
    return min((m * mag for m in (1, 2, 5, 10)), key=lambda s: abs(s - raw))


def _view(scenario: Any, pts: np.ndarray | None) -> tuple[float, float, float, float]:
    """View box (xmin, xmax, ymin, ymax) [m]: the map bounds, or a padded box around ``pts``
    with an aspect ratio of at most 2:1 so thin maps (a road) stay legible."""
    bx0, by0, bx1, by1 = scenario.bounds
    if pts is None or len(pts) == 0:
        return bx0, bx1, by0, by1
    x0, y0 = pts.min(axis=0)
    x1, y1 = pts.max(axis=0)
    pad = 0.12 * max(x1 - x0, y1 - y0) + (8.0 if scenario.domain == "road" else 15.0)
    x0, x1, y0, y1 = x0 - pad, x1 + pad, y0 - pad, y1 + pad
    w, h = x1 - x0, y1 - y0
    if w > 2 * h:
        c = 0.5 * (y0 + y1)
        y0, y1 = c - w / 4, c + w / 4
    elif h > 2 * w:
        c = 0.5 * (x0 + x1)
        x0, x1 = c - h / 4, c + h / 4

    # Stay inside the map where the box fits; the outside holds nothing.
    def fit(a, b, lo, hi):
        if b - a >= hi - lo:
            return lo, hi
        if a < lo:
            return lo, lo + (b - a)
        if b > hi:
            return hi - (b - a), hi
        return a, b

    x0, x1 = fit(x0, x1, bx0, bx1)
    y0, y1 = fit(y0, y1, by0, by1)
    return x0, x1, y0, y1


def _labels(verdicts: Any, n: int) -> list[str]:
    if verdicts is None:
        return ["unknown"] * n
    feas = getattr(verdicts, "feasible", None)
    if feas is not None:
        return ["feasible" if f else "rejected" for f in np.asarray(feas)]
    v = list(verdicts)
    if len(v) != n:
        raise ValueError(f"verdicts has {len(v)} entries for {n} hypotheses")
    out = []
    for x in v:
        if isinstance(x, str | np.str_):
            out.append(str(x) if str(x) in VERDICT_COLOURS else "unknown")
        else:
            out.append("feasible" if bool(x) else "rejected")
    return out


def render_scene(
    scenario: Any,
    *,
    episode: Any = None,
    update_index: int | None = None,
    hypotheses: np.ndarray | None = None,
    verdicts: Any = None,
    ground_truth: np.ndarray | None = None,
    grid_m: float | None = None,
    title: str | None = None,
    out: str | Path | None = None,
    show_truth: bool = False,
    dpi: int = 128,
) -> bytes:
    """Draw the scene and return PNG bytes (also written to ``out`` if given).

    Args:
        scenario: compiled scenario (map layers, observer plan, footprints).
        episode: a :class:`~trace_forecast.sim.episode.Episode`: observations, estimate, agents.
        update_index: which update to show (0 = M1); default the last one. Only observations up to
            it are drawn, and the agents at its time.
        hypotheses: ``(B, T, 4)`` or ``(B, T, 2)`` trajectories [m] to draw.
        verdicts: colour per hypothesis: a :class:`~trace_forecast.core.Verdict`, bools
            (feasible / rejected) or labels ``feasible`` | ``rejected`` | ``edge_case``.
        ground_truth: ``(M, T, >=2)`` Γ*, drawn thin and faint (at most 400, evenly subsampled).
        grid_m: labelled tick spacing [m]; default a 1-2-5 step giving about ten ticks.
        title: figure title.
        out: optional PNG path.
        show_truth: draw the target's true path (past solid, future dashed). Off by default so
            an image made for a generator never leaks the answer.
        dpi: 128 gives a 1024 px wide image.
    """
    Figure, FigureCanvasAgg, patches = _mpl()
    style = STYLE[scenario.domain]
    t_now = None
    k_now = None
    if episode is not None:
        ui = episode.n_updates - 1 if update_index is None else update_index
        k_now = episode.update_step(ui)
        t_now = float(episode.update_times_s[ui])
    pts = []
    if episode is not None:
        n = scenario.n_steps
        pts += [
            episode.target[max(0, k_now - n) : k_now + n + 1, :2],
            episode.observer[k_now : k_now + n + 1, :2],
        ]
        pts += [np.array([o.xy for o in episode.observations if o.t_s <= t_now + 1e-9])]
    if hypotheses is not None and len(hypotheses):
        pts.append(np.asarray(hypotheses)[..., :2].reshape(-1, 2))
    view = _view(scenario, np.concatenate(pts) if pts else None)
    x0, x1, y0, y1 = view
    aspect = (y1 - y0) / (x1 - x0)
    # The legend goes under the map (never over it), in the extra inch below the axes.
    fig = Figure(figsize=(8.0, max(3.0, min(8.0 * aspect, 10.0)) + 1.3), dpi=dpi)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    ax.set_facecolor(style["land"])
    draw_map(ax, patches, scenario, style)
    scale = 0.012 * max(x1 - x0, y1 - y0)

    # Observer: its whole known plan, and where it is now.
    wp = scenario.observer.waypoints
    ax.plot(
        wp[:, 0],
        wp[:, 1],
        color=OBSERVER_COLOUR,
        lw=1.3,
        ls="--",
        alpha=0.8,
        zorder=5,
        label="observer plan (known)",
    )
    t_obs = 0.0 if t_now is None else t_now
    ostate = scenario.observer.states(np.array([t_obs]))[0]
    ol, ow = scenario.spec.observer.footprint.length_m, scenario.spec.observer.footprint.width_m
    draw_footprint(ax, patches, ostate, ol, ow, OBSERVER_COLOUR, "observer", scale)

    if ground_truth is not None and len(ground_truth):
        g = np.asarray(ground_truth)
        idx = np.linspace(0, len(g) - 1, min(len(g), 400)).round().astype(int)
        for tr in g[np.unique(idx)]:
            ax.plot(tr[:, 0], tr[:, 1], color="#555555", lw=0.4, alpha=0.18, zorder=4)
        ax.plot([], [], color="#555555", lw=0.6, alpha=0.5, label=f"ground truth Γ* ({len(g)})")

    if hypotheses is not None and len(hypotheses):
        h = np.asarray(hypotheses)
        if h.ndim == 2:
            h = h[None]
        labs = _labels(verdicts, len(h))
        order = np.argsort(
            [{"rejected": 0, "unknown": 1, "feasible": 2, "edge_case": 3}[x] for x in labs]
        )
        for i in order:
            ax.plot(
                h[i, :, 0], h[i, :, 1], color=VERDICT_COLOURS[labs[i]], lw=1.1, alpha=0.8, zorder=6
            )
            ax.plot(h[i, -1, 0], h[i, -1, 1], "o", ms=2.5, color=VERDICT_COLOURS[labs[i]], zorder=6)
        for lab in ("feasible", "rejected", "edge_case", "unknown"):
            if lab in labs:
                ax.plot(
                    [],
                    [],
                    color=VERDICT_COLOURS[lab],
                    lw=1.5,
                    label=f"hypotheses: {lab.replace('_', ' ')} ({labs.count(lab)})",
                )

    if episode is not None:
        draw_episode(ax, patches, scenario, episode, ui, k_now, t_now, show_truth, scale)

    major = grid_m or _nice_step(max(x1 - x0, y1 - y0))
    draw_grid(ax, view, major)
    ax.set_title(
        title or f"{scenario.id}" + (f"  —  t = {t_now:g} s" if t_now is not None else ""),
        fontsize=11,
    )
    handles, labels = ax.get_legend_handles_labels()
    fig_h = fig.get_figheight()
    rows = max(1, math.ceil(len(labels) / 3))
    legend_frac = (0.12 + 0.2 * rows) / fig_h  # figure fraction kept free for the legend
    fig.legend(handles, labels, loc="lower center", ncol=3, fontsize=8, frameon=False)
    fig.tight_layout(rect=(0.0, legend_frac, 1.0, 1.0))
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    data = buf.getvalue()
    if out is not None:
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        Path(out).write_bytes(data)
    return data
