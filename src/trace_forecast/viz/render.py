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
    GT_COLOUR,
    OBSERVER_COLOUR,
    STYLE,
    VERDICT_COLOURS,
    draw_episode,
    draw_footprint,
    draw_grid,
    draw_map,
    map_legend,
)

# Γ* members drawn at most (evenly subsampled): enough to show its spread, few enough to stay faint.
GT_DRAWN = 400
# The paper (ieeeconf, 10 pt, letter) prints its qualitative Fig. 4 across the page (figure*):
# \textwidth = 7.0 in; a single column is 3.5 in.
TEXT_WIDTH_IN = 7.0
COLUMN_WIDTH_IN = 3.5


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


def _when(episode: Any, update_index: int | None) -> tuple[int | None, int | None, float | None]:
    """(update index, grid step, time [s]) of the update shown; all None without an episode."""
    if episode is None:
        return None, None, None
    ui = episode.n_updates - 1 if update_index is None else update_index
    return ui, episode.update_step(ui), float(episode.update_times_s[ui])


def _points(scenario: Any, episode: Any, k_now: Any, t_now: Any, hypotheses: Any) -> list:
    """What the view must show: agents around now, observations so far, the hypotheses."""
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
    return [p.reshape(-1, 2) for p in pts if len(p)]


def _draw(
    ax,
    patches,
    scenario: Any,
    view: tuple[float, float, float, float],
    *,
    episode: Any = None,
    update_index: int | None = None,
    hypotheses: np.ndarray | None = None,
    verdicts: Any = None,
    ground_truth: np.ndarray | None = None,
    show_truth: bool = False,
    compact: bool = False,
) -> None:
    """Everything of one scene onto ``ax`` (labelled artists feed the legend)."""
    style = STYLE[scenario.domain]
    ui, k_now, t_now = _when(episode, update_index)
    x0, x1, y0, y1 = view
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
        label="observer plan (known, blue dashes)",
    )
    ostate = scenario.observer.states(np.array([0.0 if t_now is None else t_now]))[0]
    ol, ow = scenario.spec.observer.footprint.length_m, scenario.spec.observer.footprint.width_m
    draw_footprint(
        ax, patches, ostate, ol, ow, OBSERVER_COLOUR, "" if compact else "observer", scale
    )

    if ground_truth is not None and len(ground_truth):
        g = np.asarray(ground_truth)
        idx = np.unique(np.linspace(0, len(g) - 1, min(len(g), GT_DRAWN)).round().astype(int))
        for tr in g[idx]:
            ax.plot(tr[:, 0], tr[:, 1], color=GT_COLOUR, lw=0.35, alpha=0.2, zorder=4)
        what = f"≤ {GT_DRAWN} drawn" if compact else f"{len(idx)} of {len(g)} drawn"
        ax.plot(
            [],
            [],
            color=GT_COLOUR,
            lw=1.0,
            alpha=0.6,
            label=f"Γ* (ground truth set, magenta): {what}",
        )

    if hypotheses is not None and len(hypotheses):
        h = np.asarray(hypotheses)
        if h.ndim == 2:
            h = h[None]
        labs = _labels(verdicts, len(h))
        order = np.argsort(
            [{"rejected": 0, "unknown": 1, "feasible": 2, "edge_case": 3}[x] for x in labs]
        )
        lw = 0.8 if compact else 1.1
        for i in order:
            c = VERDICT_COLOURS[labs[i]]
            ax.plot(h[i, :, 0], h[i, :, 1], color=c, lw=lw, alpha=0.8, zorder=6)
            ax.plot(h[i, -1, 0], h[i, -1, 1], "o", ms=2.0 if compact else 2.5, color=c, zorder=6)
        for lab in ("feasible", "rejected", "edge_case", "unknown"):
            if lab in labs:
                n = "" if compact else f" ({labs.count(lab)})"
                ax.plot(
                    [],
                    [],
                    color=VERDICT_COLOURS[lab],
                    lw=1.5,
                    label=f"hypotheses: {lab.replace('_', ' ')}{n}",
                )

    if episode is not None:
        draw_episode(
            ax, patches, scenario, episode, ui, k_now, t_now, show_truth, scale, compact=compact
        )
    if compact:
        _thin(ax, 0.55)


def _thin(ax, f: float) -> None:
    """Scale every line width, marker and arrow head on ``ax`` by ``f``: the layers are drawn for
    an 8 in figure; a grid panel is ~1.75 in wide."""
    for ln in ax.lines:
        ln.set_linewidth(ln.get_linewidth() * f)
        ln.set_markersize(ln.get_markersize() * f)
        ln.set_markeredgewidth(ln.get_markeredgewidth() * f)
    for pa in ax.patches:
        pa.set_linewidth(pa.get_linewidth() * f)
    for t in ax.texts:
        arrow = getattr(t, "arrow_patch", None)
        if arrow is not None:
            arrow.set_mutation_scale(arrow.get_mutation_scale() * f)
            arrow.set_linewidth(arrow.get_linewidth() * f)


def _legend_items(ax, patches, scenario: Any) -> tuple[list, list[str]]:
    """The map's key first (colours, hatching, lane arrows), then the labelled artists."""
    items = map_legend(patches, scenario, STYLE[scenario.domain])
    handles, labels = ax.get_legend_handles_labels()
    return [h for h, _ in items] + handles, [lab for _, lab in items] + labels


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
        ground_truth: ``(M, T, >=2)`` Γ*, drawn thin, faint and magenta (at most 400, evenly
            subsampled), so it cannot pass for the target's true path (black).
        grid_m: labelled tick spacing [m]; default a 1-2-5 step giving about ten ticks.
        title: figure title.
        out: optional PNG path.
        show_truth: draw the target's true path (past solid, future dashed). Off by default so
            an image made for a generator never leaks the answer.
        dpi: 128 gives a 1024 px wide image.
    """
    Figure, FigureCanvasAgg, patches = _mpl()
    _, k_now, t_now = _when(episode, update_index)
    pts = _points(scenario, episode, k_now, t_now, hypotheses)
    view = _view(scenario, np.concatenate(pts) if pts else None)
    x0, x1, y0, y1 = view
    aspect = (y1 - y0) / (x1 - x0)
    # The legend goes under the map (never over it), in the extra space below the axes.
    fig = Figure(figsize=(8.0, max(3.0, min(8.0 * aspect, 10.0)) + 1.6), dpi=dpi)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    _draw(
        ax,
        patches,
        scenario,
        view,
        episode=episode,
        update_index=update_index,
        hypotheses=hypotheses,
        verdicts=verdicts,
        ground_truth=ground_truth,
        show_truth=show_truth,
    )
    major = grid_m or _nice_step(max(x1 - x0, y1 - y0))
    draw_grid(ax, view, major)
    ax.set_title(
        title or f"{scenario.id}" + (f"  —  t = {t_now:g} s" if t_now is not None else ""),
        fontsize=11,
    )
    handles, labels = _legend_items(ax, patches, scenario)
    fig_h = fig.get_figheight()
    rows = max(1, math.ceil(len(labels) / 3))
    legend_frac = (0.12 + 0.2 * rows) / fig_h  # figure fraction kept free for the legend
    fig.legend(handles, labels, loc="lower center", ncol=3, fontsize=8, frameon=False)
    fig.tight_layout(rect=(0.0, legend_frac, 1.0, 1.0))
    return _save(fig, dpi, out)


def _save(fig, dpi: int, out: str | Path | None) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    data = buf.getvalue()
    if out is not None:
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        Path(out).write_bytes(data)
    return data


def render_grid(
    groups: list[list[dict[str, Any]]],
    *,
    ncols: int = 4,
    width_in: float = TEXT_WIDTH_IN,
    title: str | None = None,
    out: str | Path | None = None,
    dpi: int = 200,
) -> bytes:
    """Many scenes as one printable grid (the paper's Fig. 4); returns PNG bytes.

    Args:
        groups: rows of panels; each group (e.g. one task, every method) starts a new grid row.
            A panel is the keyword arguments of :func:`render_scene` it shares (``scenario``,
            ``episode``, ``update_index``, ``hypotheses``, ``verdicts``, ``ground_truth``,
            ``show_truth``) plus its ``title``.
        ncols: panels per row.
        width_in: printed width [in]: :data:`TEXT_WIDTH_IN` (figure*) or :data:`COLUMN_WIDTH_IN`.
        title: the figure's title (name the proposer and the runs shown).
        out: optional PNG path.
        dpi: 200 gives 1400 px across at 7 in.

    Every panel of one scenario has the same view (one x and one y range), so methods compare at
    a glance; the grid has one legend, in the first free cell (or under the grid), naming every
    map colour, the hatching, lane arrows, Γ*, the truth and the verdict colours.
    """
    Figure, FigureCanvasAgg, patches = _mpl()
    panels = [p for g in groups for p in g]
    if not panels:
        raise ValueError("render_grid needs at least one panel")
    views: dict[str, tuple[float, float, float, float]] = {}
    for sid in dict.fromkeys(p["scenario"].id for p in panels):
        ps = [p for p in panels if p["scenario"].id == sid]
        pts = []
        for p in ps:
            _, k, t = _when(p.get("episode"), p.get("update_index"))
            h = p.get("hypotheses")
            if h is not None and len(h):
                # The view frames what F accepted: a rejected output may run far off the map
                # and would shrink every panel's map to a strip; it is drawn, clipped.
                keep = np.array([x != "rejected" for x in _labels(p.get("verdicts"), len(h))])
                h = np.asarray(h)[keep]
            pts += _points(p["scenario"], p.get("episode"), k, t, h)
        views[sid] = _view(ps[0]["scenario"], np.concatenate(pts) if pts else None)
    cells: list[dict[str, Any] | None] = []
    ratios: list[float] = []
    for g in groups:
        if not g:
            continue
        cells += list(g) + [None] * (-len(g) % ncols)
        v = views[g[0]["scenario"].id]
        ratios += [min((v[3] - v[2]) / (v[1] - v[0]), 1.4)] * math.ceil(len(g) / ncols)
    nrows = len(ratios)
    cell_w = width_in / ncols
    # Each row: the map at the panel width and its aspect, plus title, ticks and x label.
    row_h = [cell_w * r + 0.42 for r in ratios]
    legend_h, title_h = 0.75, (0.3 if title else 0.05)
    fig = Figure(figsize=(width_in, sum(row_h) + legend_h + title_h), dpi=dpi)
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, ncols, squeeze=False, gridspec_kw={"height_ratios": row_h})
    handles: dict[str, Any] = {}
    for ax, p in zip(axes.flat, cells, strict=True):
        if p is None:
            ax.set_axis_off()
            continue
        sc = p["scenario"]
        view = views[sc.id]
        kw = {k: p.get(k) for k in ("episode", "update_index", "hypotheses", "verdicts")}
        _draw(
            ax,
            patches,
            sc,
            view,
            **kw,
            ground_truth=p.get("ground_truth"),
            show_truth=bool(p.get("show_truth", False)),
            compact=True,
        )
        draw_grid(ax, view, _nice_step(max(view[1] - view[0], view[3] - view[2]), 5))
        ax.set_xlabel("x [m]", fontsize=6, labelpad=1)
        ax.set_ylabel("y [m]", fontsize=6, labelpad=1)
        ax.tick_params(which="both", labelsize=5.5, length=2, pad=1)
        ax.set_title(p.get("title", sc.id), fontsize=6.5, pad=2)
        for h, lab in zip(*_legend_items(ax, patches, sc), strict=True):
            handles.setdefault(lab, h)
    # One key under the grid for every panel: map colours and hatching of each domain shown,
    # lane arrows, observer, truth, Γ*, observations, estimate and the verdict colours.
    fig.legend(
        list(handles.values()),
        list(handles),
        loc="lower center",
        ncol=3,
        fontsize=5.5,
        frameon=False,
        handlelength=1.8,
        columnspacing=1.2,
        borderaxespad=0.2,
    )
    if title:
        fig.suptitle(title, fontsize=7)
    H = fig.get_figheight()
    fig.tight_layout(
        pad=0.3, h_pad=0.4, w_pad=0.3, rect=(0.0, legend_h / H, 1.0, 1.0 - title_h / H + 0.005)
    )
    return _save(fig, dpi, out)
