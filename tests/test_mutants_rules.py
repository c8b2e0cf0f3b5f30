"""world.rules by value: defaults, derived defaults, COLREG completion and the kernel arrays."""

from __future__ import annotations

import math

import numpy as np
import pytest

from trace_forecast.errors import ScenarioError
from trace_forecast.world import rules as R
from trace_forecast.world.synthetic import base_spec, make


def scenario(domain, rules, horizon_s=None):
    s = base_spec(domain)
    s["rules"] = rules
    if horizon_s is not None:
        s["horizon_s"] = horizon_s
    return make(s)


def test_listed_rule_gets_its_defaults_and_derived_values():
    sc = scenario("marine", [{"id": "colreg.r14", "params": {"max_port_deg": 7.0}}])
    p = R.rule_params(sc)
    assert list(p) == ["colreg.r14"]
    q = p["colreg.r14"]
    assert q["max_port_deg"] == 7.0
    assert q["range_m"] == math.inf and q["cpa_m"] == 25.0  # no range gate: the fixed default
    assert q["lookahead_s"] == pytest.approx(1.5 * 60.0)  # 1.5 horizons
    assert (q["head_on_sector_deg"], q["doubt_deg"], q["doubt_sigmas"], q["overtaking_deg"]) == (
        6.0,
        0.0,
        2.0,
        112.5,
    )
    assert all(type(v) is float for v in q.values())


def test_cpa_follows_a_finite_range_unless_given():
    sc = scenario("marine", [{"id": "colreg.r15", "params": {"range_m": 80.0}}])
    assert R.rule_params(sc)["colreg.r15"]["cpa_m"] == 40.0
    sc = scenario(
        "marine",
        [{"id": "colreg.r15", "params": {"range_m": 80.0, "cpa_m": 10.0, "lookahead_s": 5.0}}],
    )
    q = R.rule_params(sc)["colreg.r15"]
    assert (q["cpa_m"], q["lookahead_s"], q["ahead_m"]) == (10.0, 5.0, 20.0)


def test_unknown_parameter_and_repeated_rule_are_errors():
    sc = scenario("marine", [{"id": "colreg.r14", "params": {"max_port_degs": 5.0}}])
    with pytest.raises(
        ScenarioError, match=r"unknown parameter\(s\) max_port_degs.*known: .*max_port_deg"
    ):
        R.rule_params(sc)
    with pytest.raises(ScenarioError, match=r"rules\[0\]\.params"):
        R.rule_params(sc)
    sc = scenario(
        "road", [{"id": "sep.observer"}, {"id": "sep.observer", "params": {"min_sep_m": 2}}]
    )
    with pytest.raises(ScenarioError, match=r"listed twice") as e:
        R.rule_params(sc)
    assert "rules[1].id" in str(e.value)


def test_switched_off_rules_are_left_out_everywhere():
    sc = scenario("marine", [{"id": "colreg.r15", "enabled": False}, {"id": "sep.observer"}])
    assert list(R.rule_params(sc)) == ["sep.observer"]
    applied = R.applied_rules(sc)
    assert "colreg.r15" not in applied
    assert {"colreg.r13", "colreg.r14", "colreg.r17"} <= set(applied)
    arr = R.compile_rules(sc)
    assert arr.colreg[R.COLREG_ROWS.index("colreg.r15")].tolist() == [0.0] * R.N_COLREG


def test_road_tasks_get_no_colreg_and_marine_tasks_get_all_four():
    assert R.applied_rules(scenario("road", [{"id": "sep.observer"}])) == {
        "sep.observer": {"min_sep_m": 5.0}
    }
    applied = R.applied_rules(scenario("marine", []))
    assert sorted(applied) == sorted(R.COLREG_ROWS)
    assert applied["colreg.r13"]["clear_m"] == 5.0 and applied["colreg.r15"]["ahead_m"] == 20.0


def test_unlisted_colreg_rules_share_the_first_listed_encounter():
    sc = scenario(
        "marine",
        [
            {"id": "sep.observer"},
            {
                "id": "colreg.r14",
                "params": {"range_m": 50.0, "head_on_sector_deg": 8.0, "max_port_deg": 9.0},
            },
            {"id": "colreg.r13", "params": {"range_m": 70.0, "clear_m": 3.0}},
        ],
    )
    p = R.applied_rules(sc)
    for rid in ("colreg.r15", "colreg.r17"):
        assert p[rid]["range_m"] == 50.0 and p[rid]["head_on_sector_deg"] == 8.0  # from r14
        assert p[rid]["cpa_m"] == 25.0  # derived from the shared range
    assert p["colreg.r17"]["max_port_deg"] == 5.0  # its own value: the default, not r14's
    assert p["colreg.r13"]["range_m"] == 70.0 and p["colreg.r13"]["clear_m"] == 3.0


def test_compile_rules_columns():
    sc = scenario(
        "marine",
        [
            {"id": "sep.observer", "params": {"min_sep_m": 7.0}},
            {"id": "colreg.r9", "params": {"port_tolerance_m": 1.5}},
            {
                "id": "colreg.r13",
                "params": {"range_m": 90.0, "clear_m": 4.0, "doubt_deg": 3.0, "doubt_sigmas": 1.5},
            },
        ],
    )
    a = R.compile_rules(sc)
    assert a.sep_enabled and a.min_sep_m == 7.0
    assert a.r9_enabled and a.port_tolerance_m == 1.5
    assert not a.contraflow_enabled and a.max_contraflow_s == 0.0
    assert a.colreg.shape == (4, R.N_COLREG)
    r13 = a.colreg[0]
    assert r13[R.C_ON] == 1.0 and r13[R.C_RANGE] == 90.0 and r13[R.C_CPA] == 45.0
    assert r13[R.C_HEAD_ON] == pytest.approx(math.radians(6.0))
    assert r13[R.C_OVERTAKING] == pytest.approx(math.radians(112.5))
    assert r13[R.C_VALUE] == 4.0
    assert r13[R.C_LOOKAHEAD] == pytest.approx(90.0)
    assert r13[R.C_DOUBT] == pytest.approx(math.radians(3.0)) and r13[R.C_DOUBT_SIGMAS] == 1.5
    values = a.colreg[:, R.C_VALUE]
    assert values[1] == pytest.approx(math.radians(5.0))  # r14: max_port_deg in radians
    assert values[2] == 20.0  # r15: ahead_m
    assert values[3] == pytest.approx(math.radians(5.0))  # r17
    assert (a.colreg[:, R.C_ON] == 1.0).all()
    # The encounter of r14 / r15 / r17 is r13's (the first listed COLREG rule).
    np.testing.assert_allclose(a.colreg[1:, R.C_DOUBT], math.radians(3.0))
    np.testing.assert_allclose(a.colreg[1:, R.C_RANGE], 90.0)


def test_compile_rules_without_rules_and_contraflow():
    a = R.compile_rules(scenario("road", []))
    assert not a.sep_enabled and a.min_sep_m == 0.0
    assert not a.r9_enabled and a.port_tolerance_m == 0.0
    assert not a.contraflow_enabled and a.max_contraflow_s == 0.0
    assert not a.colreg.any()
    a = R.compile_rules(
        scenario("road", [{"id": "road.wrong_way", "params": {"max_contraflow_s": 2.0}}])
    )
    assert a.contraflow_enabled and a.max_contraflow_s == 2.0
    a = R.compile_rules(
        scenario(
            "road",
            [
                {"id": "road.wrong_way", "params": {"max_contraflow_s": 2.0}},
                {"id": "road.oncoming_lane", "params": {"max_contraflow_s": 3.0}},
            ],
        )
    )
    assert a.max_contraflow_s == 3.0  # the oncoming-lane rule wins when both are listed
    a = R.compile_rules(scenario("road", [{"id": "road.oncoming_lane"}]))
    assert a.contraflow_enabled and a.max_contraflow_s == 0.0


def test_errors_name_the_file_they_come_from(tmp_path):
    import yaml

    from trace_forecast.scenario.registry import load_scenario_file

    s = base_spec("marine")
    s["rules"] = [{"id": "colreg.r14", "params": {"zeta": 1.0, "alpha": 2.0}}]
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(s), "utf-8")
    sc = load_scenario_file(path)
    assert sc.source != sc.id
    with pytest.raises(ScenarioError) as e:
        R.rule_params(sc)
    msg = str(e.value)
    assert msg.startswith(str(sc.source))
    assert "unknown parameter(s) alpha, zeta for rule colreg.r14; known: cpa_m, doubt_deg," in msg
    s["rules"] = [{"id": "sep.observer"}, {"id": "sep.observer"}]
    path.write_text(yaml.safe_dump(s), "utf-8")
    with pytest.raises(ScenarioError) as e:
        R.rule_params(load_scenario_file(path))
    assert str(e.value).startswith(str(sc.source))


def test_a_switched_off_rule_leaves_the_later_rows_in_place():
    sc = scenario("marine", [{"id": "colreg.r13", "enabled": False}])
    on = R.compile_rules(sc).colreg[:, R.C_ON]
    assert on.tolist() == [0.0, 1.0, 1.0, 1.0]
