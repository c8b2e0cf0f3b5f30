"""Malformed scenario files give one ScenarioError naming the file, the field and the fix."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml

from trace_forecast.errors import ScenarioError
from trace_forecast.scenario.registry import make_scenario

BUILTIN = Path(__file__).parents[1] / "src/trace_forecast/scenario/builtin/T1-head-on-v1.yaml"


def _write(tmp_path: Path, data: dict, name: str = "bad.yaml") -> Path:
    p = tmp_path / name
    p.write_text(yaml.safe_dump(data))
    return p


@pytest.fixture
def base() -> dict:
    return yaml.safe_load(BUILTIN.read_text())


def test_yaml_syntax_error_names_line(tmp_path):
    p = tmp_path / "broken.yaml"
    p.write_text("id: x\nmap: [1, 2\n")
    with pytest.raises(ScenarioError) as e:
        make_scenario(p)
    assert e.value.path == str(p) and "line" in e.value.field and "not valid YAML" in e.value.reason


def test_missing_field(tmp_path, base):
    del base["observation"]
    with pytest.raises(ScenarioError) as e:
        make_scenario(_write(tmp_path, base))
    assert e.value.field == "observation" and "add it" in e.value.reason


def test_wrong_type(tmp_path, base):
    base["map"]["obstacles"][0]["radius_m"] = "big"
    with pytest.raises(ScenarioError) as e:
        make_scenario(_write(tmp_path, base))
    assert e.value.field == "map.obstacles[0].radius_m"
    assert "bad.yaml" in str(e.value)


def test_unknown_field(tmp_path, base):
    base["target"]["colour"] = "red"
    with pytest.raises(ScenarioError) as e:
        make_scenario(_write(tmp_path, base))
    assert e.value.field == "target.colour" and "spelling" in e.value.reason


def test_invalid_polygon(tmp_path, base):
    base["map"]["restricted"][2]["exterior"] = [[0, 0], [10, 10], [10, 0], [0, 10]]  # a bow tie
    with pytest.raises(ScenarioError) as e:
        make_scenario(_write(tmp_path, base))
    assert e.value.field == "map.restricted[2]" and "self-intersecting" in e.value.reason


def test_bad_geojson_layer(tmp_path, base):
    gj = {
        "type": "FeatureCollection",
        "features": [
            {
                "type": "Feature",
                "properties": {"layer": "lava"},
                "geometry": {"type": "Polygon", "coordinates": [[[0, 0], [1, 0], [1, 1], [0, 0]]]},
            }
        ],
    }
    (tmp_path / "m.geojson").write_text(json.dumps(gj))
    base["map"]["geojson"] = "m.geojson"
    with pytest.raises(ScenarioError) as e:  # at build, not at first use of the layer
        make_scenario(_write(tmp_path, base))
    assert "layer" in e.value.field and "navigable, obstacles, restricted" in e.value.reason


def test_unreadable_geojson(tmp_path, base):
    (tmp_path / "m.geojson").write_text("{not json")
    base["map"]["geojson"] = "m.geojson"
    with pytest.raises(ScenarioError) as e:
        make_scenario(_write(tmp_path, base))
    assert e.value.field == "map.geojson"


def test_unknown_policy_parameter_is_a_scenario_error(tmp_path, base):
    """Caught at load for every behaviour, not only when a seed draws the misspelt one."""
    base["target"]["behaviours"][-1]["params"]["headng"] = [[0, 0]]
    with pytest.raises(ScenarioError) as e:
        make_scenario(_write(tmp_path, base))
    n = len(base["target"]["behaviours"]) - 1
    assert e.value.field == f"target.behaviours[{n}].params.headng"
    assert "unknown policy parameter" in e.value.reason and "heading" in e.value.reason


def test_geojson_layers_are_loaded_and_used(tmp_path, base):
    """A map layer from GeoJSON: an obstacle square and a restricted zone, relative to the YAML."""
    gj = {
        "type": "FeatureCollection",
        "features": [
            {
                "type": "Feature",
                "properties": {"layer": "obstacles"},
                "geometry": {
                    "type": "Polygon",
                    "coordinates": [[[100, 60], [110, 60], [110, 70], [100, 70], [100, 60]]],
                },
            },
            {
                "type": "Feature",
                "properties": {"layer": "restricted"},
                "geometry": {
                    "type": "MultiPolygon",
                    "coordinates": [[[[20, 60], [30, 60], [30, 70], [20, 60]]]],
                },
            },
        ],
    }
    (tmp_path / "layers.geojson").write_text(json.dumps(gj))
    base["map"]["geojson"] = "layers.geojson"
    sc = make_scenario(_write(tmp_path, base, "ok.yaml"))
    assert len(sc.obstacles) == 4 and len(sc.restricted) == 4
    assert sc.obstacles[-1].area == pytest.approx(100.0)
    from trace_forecast.world.model import WorldModel

    # A target parked inside the GeoJSON obstacle collides; the same one 20 m away does not.
    inside = [[[105.0, 65.0, 0.0, 0.0], [105.0, 65.0, 0.0, 0.0]]]
    away = [[[125.0, 65.0, 0.0, 0.0], [125.0, 65.0, 0.0, 0.0]]]
    wm = WorldModel(sc)
    assert "map.collision" in wm.check(inside).reasons[0]
    assert wm.check(away).feasible[0]
