"""COLREG over the forecast horizon (docs/world.md, "COLREG encounters"), each case from the rule's
wording: risk of collision from the predicted closest approach within the look-ahead (Rule 7),
Rule 14(c) "in doubt, assume head-on", and every steering rule applied on a marine task."""

from __future__ import annotations

import math

import numpy as np
import pytest

from trace_forecast.errors import ScenarioError, TrajectoryError
from trace_forecast.scenario.registry import make_scenario
from trace_forecast.sim.kinematics import rollout
from trace_forecast.world import WorldModel
from trace_forecast.world.synthetic import base_spec, make

OPEN = [-1000.0, -1000.0, 1000.0, 1000.0]
# Observer at (120, 0) heading west at 0.9 m/s (synthetic marine: dt 2 s, horizon 60 s).
WEST = [[120.0, 0.0], [-900.0, 0.0]]


def marine(rules, observer_wp=WEST, speed=0.9, domain="marine"):
    s = base_spec(domain)
    s["map"] = {"bounds": OPEN}
    s["observer"]["plan"] = {"waypoints": observer_wp, "speed_mps": speed}
    s["rules"] = rules
    return WorldModel(make(s))


def run(wm, heading_deg, curvature=0.0, turn_steps=5, x=0.0, y=0.0, speed=0.9, steps=30):
    ctrl = np.zeros((1, steps, 2))
    ctrl[0, :turn_steps, 1] = curvature
    init = np.array([[x, y, math.radians(heading_deg), speed]])
    return rollout(init, ctrl, wm.scenario.dt_s, wm.scenario.limits)


PORT = 0.05  # 1/m for 5 steps of 1.8 m: 0.45 rad = 26° to port
R14 = {"id": "colreg.r14", "params": {"max_port_deg": 5.0}}


def test_port_turn_8_deg_off_reciprocal_at_120_m_closing_is_r14_in_doubt():
    # 8° off reciprocal: the observer bears -8° from the target's bow, outside the 6° head-on
    # sector. Rule 14(c): in doubt (sector widened by doubt_deg), assume head-on.
    doubt = {"id": "colreg.r14", "params": {"max_port_deg": 5.0, "doubt_deg": 5.0}}
    wm = marine([doubt])
    traj = run(wm, 8.0, PORT)
    assert wm.encounters(traj) == ["head_on"]
    v = wm.check(traj)
    assert v.reasons[0] == ["colreg.r14"] and v.first_violation_step[0] == 1
    assert wm.check(run(wm, 8.0, -PORT)).reasons[0] == []  # altering to starboard is right
    # Without doubt it is a crossing with the observer to starboard (the target gives way, and
    # a port turn away from it is not crossing ahead): no rule broken.
    wm0 = marine([R14])
    assert wm0.encounters(traj) == ["crossing_give_way"]
    assert wm0.check(traj).reasons[0] == []
    # The doubt may come from the caller's heading uncertainty: 2 sigma of 3° widens by 6°.
    assert wm0.encounters(traj, heading_sigma_rad=math.radians(3.0)) == ["head_on"]
    assert wm0.check(traj, heading_sigma_rad=math.radians(3.0)).reasons[0] == ["colreg.r14"]
    assert wm0.check(traj, heading_sigma_rad=math.radians(0.5)).reasons[0] == []


def test_t1_port_turn_8_deg_off_reciprocal_at_120_m_is_r14():
    sc = make_scenario("T1")
    wm = WorldModel(sc)
    t0 = 0.0
    ox, oy, oh, _ = wm.observer_states(t0, 1)[0]
    # The target 120 m ahead of the observer, heading 8° off the observer's reciprocal course.
    x, y = ox + 120.0 * math.cos(oh), oy + 120.0 * math.sin(oh)
    h = math.degrees(oh) + 180.0 + 8.0
    traj = run(wm, h, PORT, x=x, y=y)
    v = wm.check(traj, t0_s=t0)
    assert "colreg.r14" in v.reasons[0], v.reasons[0]
    assert wm.check(run(wm, h, 0.0, x=x, y=y), t0_s=t0).feasible[0]  # holding course is legal


def test_activation_is_the_closest_approach_within_the_lookahead():
    # 200 m apart, closing at 1.8 m/s: CPA at 111 s. With the default look-ahead (1.5 x the 60 s
    # horizon = 90 s) the closest approach within it is 38 m > cpa_m 25 m: no risk yet.
    far = [[200.0, 0.0], [-900.0, 0.0]]
    wm = marine([R14], far)
    assert wm.encounters(run(wm, 0.0)) == ["none"]
    assert wm.check(run(wm, 0.0, PORT)).reasons[0] == []
    wm = marine([{"id": "colreg.r14", "params": {"max_port_deg": 5.0, "lookahead_s": 120.0}}], far)
    assert wm.encounters(run(wm, 0.0)) == ["head_on"]
    assert wm.check(run(wm, 0.0, PORT)).reasons[0] == ["colreg.r14"]
    # At 120 m (CPA at 67 s, inside the horizon) the default look-ahead sees it; the old rule
    # (range at waypoint 0 <= 50 m) did not.
    wm = marine([R14])
    assert wm.check(run(wm, 0.0, PORT)).reasons[0] == ["colreg.r14"]
    # A passing distance beyond cpa_m is no risk of collision: 30 m abeam.
    assert wm.encounters(run(wm, 0.0, y=30.0)) == ["none"]


def test_every_steering_rule_applies_on_a_marine_task():
    # Observer from the west heading east along y = 20: on the target's port side, crossing; the
    # target stands on (Rule 17) whether or not the file lists r17.
    east = [[-30.0, 20.0], [900.0, 20.0]]
    for rules in ([], [R14], [{"id": "sep.observer"}]):
        wm = marine(rules, east, speed=1.0)
        traj = run(wm, 90.0, PORT)
        assert wm.encounters(traj) == ["crossing_stand_on"]
        assert "colreg.r17" in wm.check(traj).reasons[0], rules
    # A task may switch one off explicitly.
    wm = marine([{"id": "colreg.r17", "enabled": False}], east, speed=1.0)
    assert wm.check(run(wm, 90.0, PORT)).reasons[0] == []
    # The unlisted rules take the encounter parameters of the first listed COLREG rule: a range
    # gate of 20 m on r14 keeps r17 out of this 36 m encounter too.
    wm = marine([{"id": "colreg.r14", "params": {"range_m": 20.0}}], east, speed=1.0)
    assert wm.check(run(wm, 90.0, PORT)).reasons[0] == []
    # Road tasks get no COLREG rule.
    wm = marine([], east, speed=1.0, domain="road")
    assert wm.encounters(run(wm, 90.0, 0.0, speed=1.0)) == ["none"]


def test_encounter_classes():
    wm = marine([])
    assert wm.encounters(run(wm, 0.0)) == ["head_on"]
    # Observer 10 m ahead going east at 0.3 m/s, target from astern at 0.9 m/s: overtaking.
    wm = marine([], [[10.0, 0.0], [900.0, 0.0]], speed=0.3)
    assert wm.encounters(run(wm, 0.0)) == ["overtaking"]
    wm = marine([], [[-10.0, 0.5], [900.0, 0.5]], speed=1.0)
    assert wm.encounters(run(wm, 0.0, speed=0.3)) == ["overtaken"]
    wm = marine([], [[30.0, 20.0], [-900.0, 20.0]], speed=1.0)
    assert wm.encounters(run(wm, 90.0)) == ["crossing_give_way"]


def test_rule_switch_off_and_duplicates_are_validated():
    with pytest.raises(ScenarioError, match="enabled: false"):
        marine([{"id": "colreg.r17", "enabled": False, "params": {"max_port_deg": 3.0}}])
    with pytest.raises(ScenarioError, match="listed twice"):
        marine([R14, R14])
    with pytest.raises(ScenarioError, match="enabled"):
        marine([{"id": "colreg.r17", "enabled": "no"}])


def test_bad_heading_sigma_and_t0_are_clear_errors():
    wm = marine([R14])
    traj = run(wm, 0.0)
    for bad in (-0.1, float("nan"), [0.1, 0.2]):
        with pytest.raises(TrajectoryError, match="heading_sigma_rad"):
            wm.check(traj, heading_sigma_rad=bad)
    for bad in (float("nan"), float("inf"), "3", True):
        with pytest.raises(TrajectoryError, match="t0_s"):
            wm.check(traj, t0_s=bad)
