"""The renderer returns a legible PNG and draws what it is given."""

from __future__ import annotations

import io

import numpy as np
import pytest

from trace_forecast.scenario.registry import make_scenario
from trace_forecast.sim.episode import make_episode

pytest.importorskip("matplotlib")
from PIL import Image

from trace_forecast.viz.render import _labels, _nice_step, _view, render_scene


def _img(png: bytes) -> np.ndarray:
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)


def test_png_is_1024_wide_and_written(tmp_path):
    sc = make_scenario("T3")
    ep = make_episode(sc, 0)
    out = tmp_path / "sub" / "t3.png"
    png = render_scene(sc, episode=ep, update_index=1, out=out)
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and out.read_bytes() == png
    im = _img(png)
    assert im.shape[1] == 1024 and 400 <= im.shape[0] <= 1400


def test_hypotheses_are_colour_coded_by_verdict():
    sc = make_scenario("T1")
    t = np.linspace(0, 1, 31)
    hyp = np.zeros((2, 31, 4))
    hyp[0, :, 0], hyp[0, :, 1] = 100 + 80 * t, 60.0
    hyp[1, :, 0], hyp[1, :, 1] = 100 + 80 * t, 150.0
    green, red = "g", "r"

    def count(im, c):  # strongly green / strongly red pixels (the map has neither)
        r, g, b = im[..., 0], im[..., 1], im[..., 2]
        m = (g - r > 60) & (g - b > 40) if c == "g" else (r - g > 100) & (r - b > 100)
        return int(m.sum())

    plain = _img(render_scene(sc))
    both = _img(render_scene(sc, hypotheses=hyp, verdicts=["feasible", "rejected"]))
    assert count(both, green) > count(plain, green) + 200
    assert count(both, red) > count(plain, red) + 200
    only_green = _img(render_scene(sc, hypotheses=hyp, verdicts=[True, True]))
    assert count(only_green, red) < count(both, red) - 200


def test_truth_only_when_asked():
    sc = make_scenario("T2")
    ep = make_episode(sc, 0)
    a = _img(render_scene(sc, episode=ep, update_index=0))
    b = _img(render_scene(sc, episode=ep, update_index=0, show_truth=True))
    dark = lambda im: int((im.sum(axis=2) < 90).sum())  # noqa: E731 - the true path is black
    assert dark(b) > dark(a) + 100


def test_ground_truth_and_labels_helpers():
    sc = make_scenario("T4")
    gt = np.zeros((1000, 31, 4))
    gt[:, :, 0] = np.linspace(50, 150, 31)
    gt[:, :, 1] = -1.75
    png = render_scene(sc, ground_truth=gt, grid_m=10)
    assert len(png) > 1000
    assert _labels(None, 2) == ["unknown", "unknown"]
    assert _labels(["edge_case", "feasible"], 2) == ["edge_case", "feasible"]
    with pytest.raises(ValueError, match="entries"):
        _labels([True], 2)
    assert _nice_step(300) == 20 and _nice_step(80) == 10 and _nice_step(30) == 2


def test_view_keeps_thin_maps_legible():
    sc = make_scenario("T4")
    pts = np.array([[40.0, -1.75], [200.0, -1.75]])
    x0, x1, y0, y1 = _view(sc, pts)
    assert x0 <= 40 and x1 >= 200
    # At most 2:1, unless the map itself is thinner (then its whole height is shown).
    assert (x1 - x0) <= 2.0001 * (y1 - y0) or (y0, y1) == (-40.0, 40.0)
    assert (x0, x1, y0, y1) == pytest.approx(_view(sc, pts))
    assert _view(sc, None) == (0.0, 420.0, -40.0, 40.0)


def test_missing_matplotlib_raises_missing_extra(monkeypatch):
    import builtins

    from trace_forecast.errors import MissingExtra

    real = builtins.__import__

    def fake(name, *a, **k):
        if name.startswith("matplotlib"):
            raise ImportError("no matplotlib")
        return real(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", fake)
    with pytest.raises(MissingExtra, match="viz"):
        render_scene(make_scenario("T1"))


def test_cli_scenarios_show_render(tmp_path):
    import json

    from typer.testing import CliRunner

    from trace_forecast.cli.main import app

    r = CliRunner()
    res = r.invoke(app, ["scenarios", "--json"])
    assert res.exit_code == 0
    rows = json.loads(res.stdout)
    assert [x["domain"] for x in rows] == ["marine"] * 3 + ["road"] * 2 and all(
        x["summary"] for x in rows
    )
    res = r.invoke(app, ["show", "T4", "--seed", "2", "--json"])
    assert res.exit_code == 0, res.output
    d = json.loads(res.stdout)
    for layer in ("navigable", "obstacles", "restricted", "lanes"):
        assert d["map"][layer]["type"] == "FeatureCollection"
    assert d["map"]["restricted"]["features"] == []
    lane = d["map"]["lanes"]["features"][0]
    assert lane["geometry"]["type"] == "LineString" and lane["properties"]["width_m"] == 3.5
    contract = {  # DESIGN.md's keys; the JSON may carry more (the contract is extended, not renamed)
        "max_speed_mps": 15.0,
        "max_accel_mps2": 3.0,
        "min_turn_radius_m": 5.0,
        "footprint_length_m": 4.5,
        "footprint_width_m": 1.8,
    }
    assert {k: d["limits"].get(k) for k in contract} == contract
    ep = make_episode(make_scenario("T4"), 2)
    assert d["observation_times_s"] == [o.t_s for o in ep.observations]
    np.testing.assert_allclose(d["target_initial_state"], ep.target[0])
    np.testing.assert_allclose(d["true_trajectory"]["trajectories"][0], ep.target)
    assert d["true_trajectory"]["dt_s"] == 0.25 and d["dt_s"] == 0.25 and d["horizon_s"] == 7.5
    assert d["id"] == "T4-two-lane-overtaking-v1" and d["rules"][0]["text"]
    out = tmp_path / "r.png"
    res = r.invoke(
        app, ["render", "T1", "--seed", "1", "--update", "0", "--no-ground-truth", "-o", str(out)]
    )
    assert res.exit_code == 0, res.output
    assert out.read_bytes()[:4] == b"\x89PNG"


def test_background_raster_is_drawn(tmp_path):
    import yaml

    src = make_scenario("T1").to_dict()
    Image.new("RGB", (60, 40), (250, 0, 250)).save(tmp_path / "chart.png")  # magenta "satellite"
    src["map"]["background"] = {"image": "chart.png", "extent": [0, 300, 0, 220]}
    p = tmp_path / "bg.yaml"
    p.write_text(yaml.safe_dump(src))
    im = _img(render_scene(make_scenario(p)))
    magenta = (im[..., 0] > 200) & (im[..., 1] < 120) & (im[..., 2] > 200)
    assert magenta.sum() > 2000  # visible outside the (semi-transparent) lake fill
    src["map"]["background"]["image"] = "missing.png"
    p.write_text(yaml.safe_dump(src))
    from trace_forecast.errors import ScenarioError

    with pytest.raises(ScenarioError, match=r"map\.background\.image"):
        render_scene(make_scenario(p))
