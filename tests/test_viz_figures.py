"""Printable figures: Fig. 4 as a grid at the paper's width, legends that name the map, Γ* apart
from the true path, verdict colours, and bench figures that name the proposer and the runs."""

from __future__ import annotations

import io
from types import SimpleNamespace

import numpy as np
import pytest

pytest.importorskip("matplotlib")
from matplotlib.figure import Figure
from PIL import Image

from trace_forecast.scenario.registry import make_scenario
from trace_forecast.sim.episode import make_episode
from trace_forecast.viz.layers import (
    GT_COLOUR,
    STYLE,
    TARGET_COLOUR,
    VERDICT_COLOURS,
    map_legend,
)
from trace_forecast.viz.render import render_grid, render_scene


def _img(png: bytes) -> np.ndarray:
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)


def _near(im: np.ndarray, hex_colour: str, tol: int = 40) -> int:
    """Pixels within ``tol`` (max channel difference) of a colour."""
    rgb = np.array([int(hex_colour[i : i + 2], 16) for i in (1, 3, 5)])
    return int((np.abs(im - rgb).max(axis=-1) <= tol).sum())


def _fan(sc, ep, ui: int, n: int) -> np.ndarray:
    """``n`` straight hypotheses from the estimate, fanned over ±30° (cheap, deterministic)."""
    est = ep.estimate(ui)
    x, y, h, v = np.asarray(est.state, float)
    t = np.arange(sc.n_steps + 1) * sc.dt_s
    out = np.zeros((n, len(t), 4))
    for i, dh in enumerate(np.linspace(-0.5, 0.5, n)):
        out[i, :, 0] = x + max(v, 1.0) * t * np.cos(h + dh)
        out[i, :, 1] = y + max(v, 1.0) * t * np.sin(h + dh)
        out[i, :, 2], out[i, :, 3] = h + dh, max(v, 1.0)
    return out


def test_map_legend_names_every_layer_of_the_scene():
    t2, t5, t1 = make_scenario("T2"), make_scenario("T5"), make_scenario("T1")
    from matplotlib import patches

    lab = {s.id: [x for _, x in map_legend(patches, s, STYLE[s.domain])] for s in (t1, t2, t5)}
    assert lab[t2.id][:4] == ["land", "water (navigable)", "obstacles", "restricted zone (hatched)"]
    assert any("arrow: travel direction" in x for x in lab[t2.id])
    assert lab[t5.id][:3] == ["off-road", "road (navigable)", "obstacles"]
    assert not any("restricted" in x for x in lab[t5.id])  # T5 has no restricted zone
    assert not any("lane" in x for x in lab[t1.id])  # T1 has no lanes
    # The restricted key is hatched, like the map.
    h = next(h for h, x in map_legend(patches, t2, STYLE["marine"]) if "restricted" in x)
    assert h.get_hatch() == "///"


def test_ground_truth_is_magenta_never_the_true_paths_black():
    colours = {TARGET_COLOUR, *VERDICT_COLOURS.values()}
    assert all(
        max(abs(int(GT_COLOUR[i : i + 2], 16) - int(c[i : i + 2], 16)) for i in (1, 3, 5)) > 60
        for c in colours
    )
    sc = make_scenario("T3")
    ep = make_episode(sc, 0)
    gt = _fan(sc, ep, 1, 40)
    with_gt = _img(render_scene(sc, episode=ep, update_index=1, ground_truth=gt, show_truth=True))
    without = _img(render_scene(sc, episode=ep, update_index=1, show_truth=True))

    # Where Γ* was drawn the picture lost green most (a magenta tint); a black or grey overlay on
    # the blue water would darken blue most.
    d = with_gt - without
    changed = np.abs(d).max(axis=-1) > 8
    assert changed.sum() > 2000
    dr, dg, db = (d[..., c][changed].mean() for c in range(3))
    assert dg < dr - 5 and dg < db - 5, (dr, dg, db)


def test_grid_is_the_papers_width_shares_views_and_colours_verdicts(tmp_path):
    groups = []
    for task in ("T2", "T5"):
        sc = make_scenario(task)
        ep = make_episode(sc, 0)
        hy = _fan(sc, ep, 1, 12)
        feas = np.arange(12) % 2 == 0
        groups.append(
            [
                {
                    "scenario": sc,
                    "episode": ep,
                    "update_index": 1,
                    "hypotheses": hy,
                    "verdicts": feas,
                    "show_truth": True,
                    "title": f"{task} m{i}",
                }
                for i in range(5)
            ]
        )
    out = tmp_path / "grid.png"
    png = render_grid(groups, title="proposer offline · run 0", out=out)
    im = _img(png)
    assert out.read_bytes() == png
    assert im.shape[1] == 7.0 * 200  # the paper's text width (figure*), at 200 dpi
    assert im.shape[0] < 10.0 * 200  # fits a page
    assert _near(im, VERDICT_COLOURS["rejected"]) > 100
    assert _near(im, VERDICT_COLOURS["feasible"]) > 100
    assert _near(im, VERDICT_COLOURS["unknown"], 20) < 20  # verdicts given: nothing "unknown"
    with pytest.raises(ValueError, match="at least one panel"):
        render_grid([[]])


def test_bench_figures_name_the_proposer_and_the_runs(tmp_path, monkeypatch):
    from trace_forecast.bench import report

    titles: list[str] = []
    real = Figure.suptitle

    def spy(self, t, *a, **kw):
        titles.append(t)
        return real(self, t, *a, **kw)

    monkeypatch.setattr(Figure, "suptitle", spy)
    rows = []
    for run in range(3):
        for m, prop in (("trace", "offline"), ("cv", "none")):
            for u in (1, 2):
                r = {"task": "T2", "method": m, "proposer": prop, "run": run, "update": u}
                r.update(generator_valid=5, coverage=0.5)
                r.update({f"coverage_at_{n}": 0.1 for n in report.CURVE_NS})
                r.update({f"oracle_at_{n}": 0.2 for n in report.CURVE_NS})
                rows.append(r)
    report.fig3(rows, ("trace", "cv"), tmp_path / "f3.png")
    report.fig_coverage_vs_n(rows, ("trace", "cv"), tmp_path / "fc.png")
    assert len(titles) == 2
    for t in titles:
        assert "offline" in t and "3" in t, t


@pytest.mark.slow
def test_bench_fig4_draws_outputs_with_their_verdicts(tmp_path):
    from trace_forecast.bench.report import fig4

    cfg = SimpleNamespace(
        toolkit=None, tasks=("T2",), methods=("cv",), vlm="offline", base_url=None
    )
    assert fig4(cfg, tmp_path / "f4.png", tasks=("T2",), update=1)
    im = _img((tmp_path / "f4.png").read_bytes())
    assert im.shape[1] == 1400
    assert _near(im, VERDICT_COLOURS["unknown"], 20) < 20
    assert _near(im, VERDICT_COLOURS["feasible"]) > 50
