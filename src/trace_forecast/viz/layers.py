"""Drawing the layers of a scene onto matplotlib axes: map, agents, observations, estimate.

Used by :func:`trace_forecast.viz.render.render_scene`; every function takes the axes and the
``matplotlib.patches`` module so that matplotlib is imported only when a picture is made.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ScenarioError

STYLE = {
    "marine": {
        "land": "#d9d2b6",
        "nav": "#bcdcf0",
        "nav_edge": "#6b8fa8",
        "obst": "#4a5661",
        "lane": "#1f4e79",
    },
    "road": {
        "land": "#e4e8dc",
        "nav": "#8f8f8f",
        "nav_edge": "#555555",
        "obst": "#b8a48c",
        "lane": "#ffffff",
    },
}
VERDICT_COLOURS = {
    "feasible": "#1a9e3f",
    "rejected": "#d62728",
    "edge_case": "#ff8c00",
    "unknown": "#7b4fb0",
}
OBSERVER_COLOUR = "#1565c0"
TARGET_COLOUR = "#111111"
# Γ* is magenta and thin: never the black of the true path, nor a verdict colour (purple: unknown).
GT_COLOUR = "#cc33cc"
RESTRICTED_FACE, RESTRICTED_EDGE = "#f4b6b6", "#c0392b"
NAV_NAME = {"marine": "water", "road": "road"}
LAND_NAME = {"marine": "land", "road": "off-road"}


def map_legend(patches, scenario: Any, style: dict) -> list[tuple[Any, str]]:
    """(handle, label) for every map layer the scene has: what each colour and hatching means."""
    from matplotlib.lines import Line2D

    dom = scenario.domain
    out = [
        (
            patches.Patch(facecolor=style["land"], edgecolor="#999999", lw=0.6),
            LAND_NAME.get(dom, "outside"),
        ),
        (
            patches.Patch(facecolor=style["nav"], edgecolor=style["nav_edge"], lw=0.8),
            f"{NAV_NAME.get(dom, 'navigable')} (navigable)",
        ),
    ]
    if len(scenario.obstacles):
        out.append(
            (patches.Patch(facecolor=style["obst"], edgecolor="#333333", lw=0.6), "obstacles")
        )
    if len(scenario.restricted):
        out.append(
            (
                patches.Patch(
                    facecolor=RESTRICTED_FACE, edgecolor=RESTRICTED_EDGE, hatch="///", lw=0.8
                ),
                "restricted zone (hatched)",
            )
        )
    if len(scenario.lanes):
        # White road lane marks would vanish on the legend's white: draw the key in grey.
        c = style["lane"] if dom != "road" else "#777777"
        out.append(
            (
                Line2D([], [], color=c, lw=1.0, ls=(0, (4, 3)), marker=">", ms=5, markevery=[1]),
                "lane centre (dashed), arrow: travel direction",
            )
        )
    return out


def _poly_patches(patches, geom, **kw) -> list:
    """Matplotlib patches for a shapely (Multi)Polygon, holes drawn as holes."""
    from matplotlib.path import Path as MPath

    out = []
    for g in getattr(geom, "geoms", [geom]):
        if g.is_empty:
            continue
        rings = [np.asarray(g.exterior.coords)] + [np.asarray(r.coords) for r in g.interiors]
        verts = np.concatenate(rings)
        codes = np.concatenate(
            [[MPath.MOVETO] + [MPath.LINETO] * (len(r) - 2) + [MPath.CLOSEPOLY] for r in rings]
        )
        out.append(patches.PathPatch(MPath(verts, codes), **kw))
    return out


def draw_map(ax, patches, scenario: Any, style: dict) -> None:
    bg = scenario.spec.map.background
    if bg is not None:
        from matplotlib.image import imread

        p = Path(bg.image)
        if not p.is_absolute() and scenario.source and Path(scenario.source).exists():
            p = Path(scenario.source).parent / p
        try:
            img = imread(p)
        except OSError as e:
            raise ScenarioError(
                scenario.source, "map.background.image", f"cannot read {p}: {e}"
            ) from e
        ax.imshow(img, extent=bg.extent, origin="upper", zorder=0, alpha=0.9)
    nav_alpha = 0.55 if bg is not None else 1.0
    for pp in _poly_patches(
        patches,
        scenario.navigable,
        facecolor=style["nav"],
        alpha=nav_alpha,
        edgecolor=style["nav_edge"],
        linewidth=1.2,
        zorder=1,
    ):
        ax.add_patch(pp)
    for poly in scenario.restricted:
        for pp in _poly_patches(
            patches,
            poly,
            facecolor=RESTRICTED_FACE,
            alpha=0.45,
            edgecolor=RESTRICTED_EDGE,
            hatch="///",
            linewidth=1.0,
            zorder=2,
        ):
            ax.add_patch(pp)
    for poly in scenario.obstacles:
        for pp in _poly_patches(
            patches, poly, facecolor=style["obst"], edgecolor="#333333", linewidth=0.8, zorder=3
        ):
            ax.add_patch(pp)
    for lane in scenario.lanes:
        c = lane.centerline
        ax.plot(
            c[:, 0], c[:, 1], color=style["lane"], lw=1.0, ls=(0, (6, 5)), alpha=0.85, zorder=2.5
        )
        if scenario.domain == "road":
            for pp in _poly_patches(
                patches,
                lane.polygon,
                facecolor="none",
                edgecolor="#dddddd",
                linewidth=0.6,
                zorder=2.4,
            ):
                ax.add_patch(pp)
        _lane_arrows(ax, lane, style["lane"])


def _lane_arrows(ax, lane: Any, colour: str) -> None:
    """Direction arrows along a lane centre line, about every quarter of its length."""
    c = lane.centerline
    seg = np.linalg.norm(np.diff(c, axis=0), axis=1)
    cum = np.r_[0.0, np.cumsum(seg)]
    total = cum[-1]
    n = max(1, min(4, int(total // 25)))
    size = min(0.6 * lane.width_m, 6.0)
    for s in (np.arange(n) + 0.5) * total / n:
        j = min(np.searchsorted(cum, s, side="right") - 1, len(seg) - 1)
        u = (c[j + 1] - c[j]) / max(seg[j], 1e-9)
        p = c[j] + (s - cum[j]) * u
        dirs = {"forward": [u], "backward": [-u], "both": [u, -u]}[lane.direction]
        for d in dirs:
            start = p - 0.5 * size * d if len(dirs) == 1 else p
            ax.annotate(
                "",
                xy=start + size * d,
                xytext=start,
                zorder=2.6,
                arrowprops={"arrowstyle": "-|>", "color": colour, "lw": 1.4, "mutation_scale": 12},
            )


def draw_footprint(
    ax,
    patches,
    state: np.ndarray,
    length_m: float,
    width_m: float,
    colour: str,
    label: str,
    scale: float,
) -> None:
    from ..scenario.scenario import footprint_corners

    # Tiny boats vanish at map scale: draw at least ~1 % of the view so the agent stays visible.
    L, W = max(length_m, scale), max(width_m, 0.5 * scale)
    corners = footprint_corners(state[None], L, W)[0]
    ax.add_patch(
        patches.Polygon(
            corners, closed=True, facecolor=colour, edgecolor="white", linewidth=0.8, zorder=8
        )
    )
    if not label:
        return
    ax.annotate(
        label,
        xy=state[:2],
        xytext=(6, 6),
        textcoords="offset points",
        fontsize=9,
        color=colour,
        weight="bold",
        zorder=9,
        bbox={"boxstyle": "round,pad=0.15", "fc": "white", "ec": "none", "alpha": 0.75},
    )


def draw_grid(ax, view, major: float) -> None:
    from matplotlib.ticker import MultipleLocator

    x0, x1, y0, y1 = view
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal")
    for axis in (ax.xaxis, ax.yaxis):
        axis.set_major_locator(MultipleLocator(major))
        axis.set_minor_locator(MultipleLocator(major / 5 if major % 5 == 0 else major / 4))
    ax.grid(which="major", color="#333333", lw=0.5, alpha=0.35, zorder=0.5)
    ax.grid(which="minor", color="#333333", lw=0.3, alpha=0.15, zorder=0.5)
    ax.set_axisbelow(False)
    ax.tick_params(labelsize=8)
    ax.tick_params(axis="x", labelrotation=0)
    ax.set_xlabel("x [m] (east)", fontsize=9)
    ax.set_ylabel("y [m] (north)", fontsize=9)


def draw_episode(
    ax, patches, scenario, episode, ui, k_now, t_now, show_truth, scale, compact: bool = False
) -> None:
    """Target truth, observations (1σ circles), estimate. ``compact``: no text on the map (small
    panels of a grid, whose legend names everything)."""
    from matplotlib.patches import Circle, Wedge

    n = scenario.n_steps
    L, W = scenario.footprint
    if show_truth:
        past = episode.target[: k_now + 1]
        fut = episode.target[k_now : k_now + n + 1]
        ax.plot(
            past[:, 0],
            past[:, 1],
            color=TARGET_COLOUR,
            lw=1.2,
            alpha=0.7,
            zorder=7,
            label="target true path",
        )
        ax.plot(
            fut[:, 0],
            fut[:, 1],
            color=TARGET_COLOUR,
            lw=1.8,
            ls=(0, (4, 2)),
            zorder=7,
            label="target true future (black dashes)"
            if compact
            else f"target true future ({scenario.horizon_s:g} s, black dashes)",
        )
        draw_footprint(
            ax,
            patches,
            episode.target[k_now],
            L,
            W,
            TARGET_COLOUR,
            "" if compact else "target",
            scale,
        )
    obs = [o for o in episode.observations if o.t_s <= t_now + 1e-9]
    for i, o in enumerate(obs):
        ax.add_patch(
            Circle(
                o.xy,
                max(o.sigma_m, 0.3 * scale),
                facecolor="#ffd54f",
                edgecolor="#b8860b",
                alpha=0.6,
                lw=0.8,
                zorder=7.5,
            )
        )
        ax.plot(
            *o.xy,
            "x",
            color="#8b5a00",
            ms=5,
            mew=1.4,
            zorder=7.6,
            label="observations (1σ circles)" if i == 0 else None,
        )
        if compact:
            continue
        ax.annotate(
            f"{o.t_s:g}s",
            xy=o.xy,
            xytext=(4, -10),
            textcoords="offset points",
            fontsize=7,
            color="#5d3a00",
            zorder=7.7,
        )
    est = episode.estimate(ui)
    x, y, h, v = est.state
    # Heading wedge: +-2 sigma, radius = the distance covered in a tenth of the horizon (>= visible).
    r = max(v * scenario.horizon_s / 6, 3 * scale)
    sd = math.degrees(min(2 * est.heading_sigma_rad, math.pi))
    ax.add_patch(
        Wedge(
            (x, y),
            r,
            math.degrees(h) - sd,
            math.degrees(h) + sd,
            facecolor="#ff7043",
            alpha=0.3,
            edgecolor="#e64a19",
            lw=0.8,
            zorder=7.8,
            label="estimate: heading ±2σ",
        )
    )
    ax.add_patch(
        Circle(
            (x, y),
            max(2 * est.position_sigma_m, 0.3 * scale),
            facecolor="none",
            edgecolor="#e64a19",
            lw=1.2,
            zorder=7.9,
        )
    )
    ax.annotate(
        "",
        xy=(x + r * math.cos(h), y + r * math.sin(h)),
        xytext=(x, y),
        zorder=8,
        arrowprops={"arrowstyle": "-|>", "color": "#e64a19", "lw": 1.6},
    )
    if compact:
        return
    ax.annotate(
        f"target est. {v:.2f} m/s",
        xy=(x, y),
        xytext=(8, -16),
        textcoords="offset points",
        fontsize=8.5,
        color="#bf360c",
        weight="bold",
        zorder=9,
        bbox={"boxstyle": "round,pad=0.15", "fc": "white", "ec": "none", "alpha": 0.75},
    )
