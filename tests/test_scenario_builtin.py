"""The five built-in tasks: they load, resolve by short id, and are internally consistent."""

from __future__ import annotations

import numpy as np
import pytest
import shapely

from trace_forecast.scenario.registry import builtin_ids, list_scenarios, make_scenario
from trace_forecast.sim.episode import make_episode

TASKS = ["T1", "T2", "T3", "T4", "T5"]


def test_five_builtins_listed_with_ids_equal_to_file_stems():
    ids = builtin_ids()
    assert [i.split("-")[0] for i in ids] == TASKS
    infos = list_scenarios()
    assert [s.id for s in infos] == ids
    for info in infos:
        sc = make_scenario(info.id)
        assert sc.id == info.id and sc.domain == info.domain and sc.spec.summary == info.summary


@pytest.mark.parametrize("task", TASKS)
def test_grid_and_domain_numbers(task):
    sc = make_scenario(task)
    assert sc.n_steps == 30
    if sc.domain == "marine":
        assert (sc.dt_s, sc.horizon_s) == (2.0, 60.0)
        assert sc.limits.max_speed_mps == pytest.approx(1.029)
        assert sc.footprint == (1.8, 0.9)
    else:
        assert (sc.dt_s, sc.horizon_s) == (0.25, 7.5)
        assert sc.limits.max_speed_mps == 15.0 and sc.limits.max_yaw_rate_radps == 0.6
        assert sc.footprint == (4.5, 1.8)
        for lane in sc.lanes:
            assert lane.kind == "lane" and lane.direction in ("forward", "backward")
    # N and the call budget are calibrated in docs/protocol.md; they must be equal across tasks.
    assert sc.spec.evaluation.n_hypotheses == 128 and sc.spec.evaluation.max_calls == 12


EXPECTED_RULES = {
    "T1": {"colreg.r14", "sep.observer"},
    "T2": {"colreg.r9", "colreg.r13", "sep.observer"},
    "T3": {"colreg.r15", "colreg.r17", "sep.observer"},
    "T4": {"road.wrong_way", "sep.observer"},
    "T5": {"road.wrong_way", "sep.observer"},
}


@pytest.mark.parametrize("task", TASKS)
def test_rules_have_text_and_params(task):
    sc = make_scenario(task)
    assert {r.id for r in sc.rules} == EXPECTED_RULES[task]
    for r in sc.rules:
        assert len(r.text) > 30 and r.params, r.id
    if sc.domain == "road":
        assert sc.rule("road.wrong_way").params["max_contraflow_s"] == 0.0
    assert r.id in sc.describe_rules()


@pytest.mark.parametrize("task", TASKS)
def test_initial_states_and_observer_inside_the_water_or_road(task):
    sc = make_scenario(task)
    ini = sc.spec.target.initial
    assert sc.navigable.contains(shapely.Point(ini.x, ini.y))
    # The observer over the longest episode of a few seeds stays on the navigable region.
    for seed in range(5):
        ep = make_episode(sc, seed)
        assert shapely.contains_xy(sc.navigable, ep.observer[:, 0], ep.observer[:, 1]).all()
    for layer in (sc.obstacles, sc.restricted):
        for poly in layer:
            assert not poly.contains(shapely.Point(ini.x, ini.y))


def test_t1_is_head_on_and_t3_target_is_stand_on():
    t1 = make_scenario("T1")
    tgt, obs = t1.spec.target.initial, t1.observer.states(0.0)
    # Nearly reciprocal courses, each within 6 degrees of the other's bow.
    assert abs(((tgt.heading_deg - np.degrees(obs[2])) % 360) - 180) < 6
    bearing = np.degrees(np.arctan2(tgt.y - obs[1], tgt.x - obs[0]))
    assert abs(bearing - np.degrees(obs[2])) < 6
    t3 = make_scenario("T3")
    tgt, obs = t3.spec.target.initial, t3.observer.states(0.0)
    rel = (np.degrees(np.arctan2(obs[1] - tgt.y, obs[0] - tgt.x)) - tgt.heading_deg) % 360
    assert 0 < rel < 112.5  # the observer is on the target's port side: the target stands on
    rel_o = (np.degrees(np.arctan2(tgt.y - obs[1], tgt.x - obs[0]) - obs[2])) % 360
    assert 247.5 < rel_o < 360  # and the target is on the observer's starboard bow


def test_t2_channel_is_about_14m_and_two_way():
    sc = make_scenario("T2")
    (ch,) = sc.lanes
    assert ch.kind == "channel" and ch.direction == "both" and ch.width_m == 14.0


def _turn(task: str, kappa_frac: float, seed: int = 0):
    """A constant-curvature continuation of the true state at M1 (positive = to port)."""
    from trace_forecast.sim.kinematics import rollout
    from trace_forecast.world.model import WorldModel

    sc = make_scenario(task)
    ep = make_episode(sc, seed)
    s0 = ep.true_future(0)[0]
    u = np.zeros((1, sc.n_steps, 2))
    u[..., 1] = kappa_frac * sc.limits.max_curvature_1pm
    tr = rollout(s0[None], u, sc.dt_s, sc.limits)
    return WorldModel(sc).check(tr, t0_s=float(ep.update_times_s[0])).reasons[0]


@pytest.mark.parametrize(("task", "rule"), [("T1", "colreg.r14"), ("T3", "colreg.r17")])
def test_the_encounter_rule_is_active_at_m1(task, rule):
    """The geometry really sets up the encounter: a gentle port turn breaks the task's COLREG
    rule, the mirror-image starboard turn is legal."""
    assert rule in _turn(task, +0.02)
    assert _turn(task, -0.02) == []


def test_t2_port_drift_breaks_rule_9_and_t4_contraflow_is_wrong_way():
    assert "colreg.r9" in _turn("T2", +0.05)
    assert _turn("T2", +0.02) == [] and _turn("T2", -0.02) == []
    assert "road.wrong_way" in _turn("T4", +0.02)
    assert "road.wrong_way" not in _turn("T4", -0.02)
