"""Scenario round trips: a validated spec dumped to YAML and loaded back is the same scenario.

For every built-in task and for hypothesis-drawn synthetic specs (time grid, limits, footprint,
start, obstacles, rules): ``spec → model_dump → YAML file → load_scenario_file`` gives an equal
spec, and the compiled scenario (grid, limits, geometry) is the same.
"""

from __future__ import annotations

import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from trace_forecast.scenario.registry import builtin_ids, load_scenario_file, make_scenario
from trace_forecast.world.synthetic import base_spec, make


def round_trip(sc, path):
    path.write_text(yaml.safe_dump(sc.spec.model_dump(mode="json"), sort_keys=False), "utf-8")
    return load_scenario_file(path)


def assert_same(a, b):
    assert b.spec == a.spec
    assert (b.n_steps, b.dt_s, b.limits, b.footprint) == (a.n_steps, a.dt_s, a.limits, a.footprint)
    assert b.navigable.equals(a.navigable)
    assert len(b.obstacles) == len(a.obstacles)
    assert all(p.equals(q) for p, q in zip(a.obstacles, b.obstacles, strict=True))


def test_every_builtin_survives_a_round_trip(tmp_path):
    for sid in builtin_ids():
        sc = make_scenario(sid)
        assert_same(sc, round_trip(sc, tmp_path / f"{sid}.yaml"))


coord = st.floats(120.0, 190.0, allow_nan=False)  # obstacles east of the start at (50, 50)
size = st.floats(1.0, 10.0, allow_nan=False)
obstacle = st.one_of(
    st.fixed_dictionaries(
        {
            "kind": st.just("rect"),
            "center": st.tuples(coord, coord).map(list),
            "length_m": size,
            "width_m": size,
            "heading_deg": st.floats(0.0, 180.0),
        }
    ),
    st.fixed_dictionaries(
        {"kind": st.just("circle"), "center": st.tuples(coord, coord).map(list), "radius_m": size}
    ),
)


@st.composite
def specs(draw):
    domain = draw(st.sampled_from(["road", "marine"]))
    s = base_spec(domain)
    dt = draw(st.sampled_from([0.25, 0.5, 1.0, 2.0]))
    s["dt_s"] = dt
    s["horizon_s"] = dt * draw(st.integers(4, 40))
    lim = s["target"]["limits"]
    lim["max_speed_mps"] = draw(st.floats(0.5, 30.0))
    lim["max_accel_mps2"] = draw(st.floats(0.1, 5.0))
    lim["min_turn_radius_m"] = draw(st.floats(1.0, 20.0))
    s["target"]["footprint"] = {"length_m": draw(size), "width_m": draw(st.floats(0.5, 3.0))}
    s["target"]["initial"] = {
        "x": 50.0,
        "y": 50.0,
        "heading_deg": draw(st.floats(-180.0, 180.0)),
        "speed_mps": draw(st.floats(0.0, 0.5)),
    }
    s["map"] = {
        "bounds": [0.0, 0.0, 200.0, 200.0],
        "obstacles": draw(st.lists(obstacle, max_size=4)),
    }
    if draw(st.booleans()):
        s["rules"] = [{"id": "sep.observer", "params": {"min_sep_m": draw(st.floats(1.0, 10.0))}}]
    s["evaluation"] = {
        "epsilon_m": draw(st.floats(0.5, 5.0)),
        "n_hypotheses": draw(st.integers(1, 64)),
        "max_calls": draw(st.integers(1, 12)),
    }
    return s


@settings(
    max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(specs())
def test_synthetic_specs_survive_a_round_trip(tmp_path, spec):
    sc = make(spec)
    assert_same(sc, round_trip(sc, tmp_path / "s.yaml"))
