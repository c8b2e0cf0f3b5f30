"""World model, rules and observations: each rule passed and violated, with its reason code."""

from __future__ import annotations

import math

import numpy as np
import pytest

from trace_forecast.core import Observation
from trace_forecast.errors import ScenarioError
from trace_forecast.sim.kinematics import rollout
from trace_forecast.world import WorldModel
from trace_forecast.world.synthetic import base_spec, make

OPEN = [-1000.0, -1000.0, 1000.0, 1000.0]


def marine(rules, observer_wp, observer_speed=1.0, lanes=()):
    s = base_spec("marine")
    s["map"] = {"bounds": OPEN, "lanes": list(lanes)}
    s["observer"]["plan"] = {"waypoints": observer_wp, "speed_mps": observer_speed}
    s["rules"] = rules
    return WorldModel(make(s))


def run(wm, x, y, heading_deg, speed, curvature=0.0, accel=0.0, steps=30, turn_steps=None):
    """Roll out from a state; ``curvature`` [1/m] for the first ``turn_steps`` steps (all if None)."""
    n = steps if turn_steps is None else turn_steps
    ctrl = np.zeros((1, steps, 2))
    ctrl[0, :n, 1] = curvature
    ctrl[0, :, 0] = accel
    init = np.array([[x, y, math.radians(heading_deg), speed]])
    return rollout(init, ctrl, wm.scenario.dt_s, wm.scenario.limits)


def codes(wm, traj, **kw):
    return wm.check(traj, **kw).reasons[0]


# --- sep.observer ----------------------------------------------------------------------------
def test_separation_from_observer():
    wm = marine([{"id": "sep.observer", "params": {"min_sep_m": 6.0}}], [[20, -30], [20, 100]])
    # Observer goes north along x = 20 at 1 m/s; target holds station at (14, 0): 6 m at t = 30 s.
    hold = np.tile([14.0, 0.0, 0.0, 0.0], (1, 31, 1))
    v = wm.check(hold)
    assert v.reasons[0] == [] and v.feasible[0]  # exactly 6 m is allowed
    near = hold.copy()
    near[..., 0] = 14.5
    v = wm.check(near)
    assert v.reasons[0] == ["sep.observer"]
    assert v.first_violation_step[0] == 14  # 5.5² + (2k - 30)² < 36 first at k = 14


# --- colreg.r14 head-on --------------------------------------------------------------------------
R14 = {"id": "colreg.r14", "params": {"range_m": 60.0, "max_port_deg": 5.0}}
HEAD_ON_OBS = [[40, 0], [-200, 0]]  # observer at (40, 0) heading west at 1 m/s


def test_r14_alter_to_starboard_passes():
    wm = marine([R14], HEAD_ON_OBS)
    assert codes(wm, run(wm, 0, 0, 0, 1.0, curvature=-0.1, turn_steps=5)) == []


def test_r14_port_turn_is_flagged():
    wm = marine([R14], HEAD_ON_OBS)
    v = wm.check(run(wm, 0, 0, 0, 1.0, curvature=0.05, turn_steps=5))
    # 2 m per step x 0.05 1/m = 0.1 rad = 5.7° per step > 5°: flagged at the first step.
    assert v.reasons[0] == ["colreg.r14"] and v.first_violation_step[0] == 1


def test_r14_starboard_to_starboard_pass_is_flagged():
    wm = marine([R14], HEAD_ON_OBS)
    # Offset 3 m north: both within 6° of the other's bow; holding course passes starboard to
    # starboard (observer on the target's starboard side at CPA).
    v = wm.check(run(wm, 0, 3, 0, 1.0))
    assert v.reasons[0] == ["colreg.r14"]
    assert v.first_violation_step[0] == 10  # CPA at t = 20 s
    # Altering to starboard enough to pass port to port is fine... but that is a port-side pass
    # only if the observer ends up on the port side: a hard starboard turn does it.
    assert codes(wm, run(wm, 0, 3, 0, 1.0, curvature=-0.25, turn_steps=2)) == []


def test_r14_not_active_out_of_range_or_opening():
    wm = marine([R14], [[100, 0], [-200, 0]])  # 100 m > range 60 m
    assert codes(wm, run(wm, 0, 0, 0, 1.0, curvature=0.05, turn_steps=5)) == []
    wm = marine([R14], [[-10, 0], [-200, 0]])  # observer astern going away: opening
    assert codes(wm, run(wm, 0, 0, 0, 1.0, curvature=0.05, turn_steps=5)) == []


# --- colreg.r15 / r17 crossing --------------------------------------------------------------------
R15 = {"id": "colreg.r15", "params": {"range_m": 60.0, "ahead_m": 20.0}}
R17 = {"id": "colreg.r17", "params": {"range_m": 60.0, "max_port_deg": 5.0}}


def test_r15_give_way_crossing_ahead_is_flagged():
    # Observer from the east heading west along y = 20; the target heads north from the origin:
    # the observer is on the target's starboard side. At t = 19 s (between waypoints 9 and 10)
    # the target crosses y = 20 with the observer at x = 11: 11 m ahead of it (< ahead_m).
    wm = marine([R15], [[30, 20], [-200, 20]])
    v = wm.check(run(wm, 0, 1, 90, 1.0))
    assert v.reasons[0] == ["colreg.r15"] and v.first_violation_step[0] == 10


def test_r15_give_way_slowing_or_passing_astern_passes():
    wm = marine([R15], [[30, 20], [-200, 20]])
    assert codes(wm, run(wm, 0, 0, 90, 1.0, accel=-0.15)) == []  # stops before the line
    assert codes(wm, run(wm, 0, 0, 90, 0.5)) == []  # crosses at t = 40 s, 10 m astern


def test_r15_crossing_far_ahead_passes():
    wm = marine([R15], [[60, 20], [-200, 20]])  # at t = 20 s the observer is 40 m away
    assert codes(wm, run(wm, 0, 0, 90, 1.0)) == []


def test_r17_stand_on_port_turn_is_flagged_course_kept_passes():
    # Observer from the west heading east along y = 20: on the target's port side.
    wm = marine([R17], [[-30, 20], [200, 20]])
    assert codes(wm, run(wm, 0, 0, 90, 1.0)) == []
    assert codes(wm, run(wm, 0, 0, 90, 1.0, curvature=-0.05, turn_steps=5)) == []  # starboard ok
    v = wm.check(run(wm, 0, 0, 90, 1.0, curvature=0.05, turn_steps=5))
    assert v.reasons[0] == ["colreg.r17"] and v.first_violation_step[0] == 1


def test_crossing_rules_only_for_their_side():
    # r17 does not apply with the observer on starboard; r15 not with it on port. (Every COLREG
    # steering rule applies on a marine task, so the other one is switched off here.)
    wm = marine([R17, {"id": "colreg.r15", "enabled": False}], [[30, 20], [-200, 20]])
    assert codes(wm, run(wm, 0, 0, 90, 1.0, curvature=0.05, turn_steps=5)) == []
    wm = marine([R15, {"id": "colreg.r17", "enabled": False}], [[-30, 20], [200, 20]])
    assert codes(wm, run(wm, 0, 0, 90, 1.0)) == []


# --- colreg.r13 overtaking -------------------------------------------------------------------------
R13 = {"id": "colreg.r13", "params": {"range_m": 60.0, "clear_m": 5.0}}


def test_r13_overtaking_keep_clear():
    # Observer 10 m ahead going east at 0.3 m/s; the target comes up from astern at 1 m/s.
    wm = marine([R13], [[10, 0], [500, 0]], observer_speed=0.3)
    v = wm.check(run(wm, 0, -3, 0, 1.0))  # passes 3 m abeam
    assert v.reasons[0] == ["colreg.r13"]
    assert codes(wm, run(wm, 0, -6, 0, 1.0)) == []  # passes 6 m abeam
    # Being overtaken is not the target's Rule 13 duty.
    wm = marine([R13], [[-10, -3], [500, -3]], observer_speed=1.0)
    assert codes(wm, run(wm, 0, 0, 0, 0.3)) == []


# --- colreg.r9 narrow channel ---------------------------------------------------------------------
CHANNEL = {
    "id": "ch",
    "kind": "channel",
    "direction": "both",
    "width_m": 20.0,
    "centerline": [[-500, 100], [500, 100]],
}
R9 = {"id": "colreg.r9", "params": {"port_tolerance_m": 1.0}}


def test_r9_keep_to_starboard_of_the_channel():
    wm = marine([R9], [[-900, -900], [-950, -900]], lanes=[CHANNEL])
    assert codes(wm, run(wm, 0, 97, 0, 1.0)) == []  # eastbound south of the centre line
    assert codes(wm, run(wm, 0, 100.9, 0, 1.0)) == []  # within the 1 m tolerance
    v = wm.check(run(wm, 0, 103, 0, 1.0))
    assert v.reasons[0] == ["colreg.r9"] and v.first_violation_step[0] == 0
    assert codes(wm, run(wm, 0, 103, 180, 1.0)) == []  # westbound: north is starboard
    assert codes(wm, run(wm, 0, 115, 0, 1.0)) == []  # outside the channel


# --- road.wrong_way / road.oncoming_lane / lane speed limits ---------------------------------------
def road(rules, lanes):
    s = base_spec("road")
    s["map"] = {"bounds": [0.0, 0.0, 200.0, 200.0], "lanes": lanes}
    s["rules"] = rules
    return WorldModel(make(s))


EAST = {"id": "east", "centerline": [[0, 98], [200, 98]], "width_m": 4.0, "direction": "forward"}
WEST = {"id": "west", "centerline": [[0, 102], [200, 102]], "width_m": 4.0, "direction": "backward"}


def drive(x, y, heading_deg, speed, steps=20, dt=0.25, lateral_mps=0.0):
    h = math.radians(heading_deg)
    k = np.arange(steps + 1)
    return np.c_[
        x + speed * math.cos(h) * dt * k,
        y + speed * math.sin(h) * dt * k,
        np.full(steps + 1, h),
        np.full(steps + 1, speed),
    ][None]


def test_wrong_way():
    wm = road([{"id": "road.wrong_way", "params": {"max_contraflow_s": 0.0}}], [EAST, WEST])
    assert codes(wm, drive(20, 98, 0, 10)) == []
    assert codes(wm, drive(180, 102, 180, 10)) == []  # westbound in the backward lane
    v = wm.check(drive(180, 98, 180, 10))
    assert v.reasons[0] == ["road.wrong_way"] and v.first_violation_step[0] == 0
    assert codes(wm, drive(180, 150, 180, 10)) == []  # off the lanes


def test_oncoming_lane_time_limit():
    wm = road([{"id": "road.wrong_way", "params": {"max_contraflow_s": 1.0}}], [EAST, WEST])
    # Eastbound in the westbound lane: 1.0 s = 4 waypoints allowed, the 5th (index 4) is not.
    v = wm.check(drive(20, 102, 0, 10))
    assert v.reasons[0] == ["road.oncoming_lane"] and v.first_violation_step[0] == 4
    # In the oncoming lane for 4 waypoints, then back in its own lane: allowed.
    t = drive(20, 102, 0, 10)
    t[0, 4:, 1] = 98.0
    t[0, :, 2] = 0.0
    wm_geo = road([{"id": "road.wrong_way", "params": {"max_contraflow_s": 1.0}}], [EAST, WEST])
    assert "road.oncoming_lane" not in codes(wm_geo, t)


def test_lane_speed_limit():
    slow = {**EAST, "speed_limit_mps": 8.0}
    wm = road([], [slow])
    assert codes(wm, drive(20, 98, 0, 8.0)) == []
    v = wm.check(drive(20, 98, 0, 9.0))
    assert v.reasons[0] == ["kin.speed"] and v.first_violation_step[0] == 0
    assert codes(wm, drive(20, 150, 0, 9.0)) == []  # the limit is the lane's


def test_unknown_rule_parameter_is_a_clear_error():
    with pytest.raises(ScenarioError, match=r"unknown parameter.*max_port_degs"):
        marine([{"id": "colreg.r14", "params": {"max_port_degs": 5.0}}], HEAD_ON_OBS)


# --- obs.inconsistent ---------------------------------------------------------------------------
def test_observation_gate():
    wm = marine([], [[-900, -900], [-950, -900]])
    traj = run(wm, 0, 0, 0, 1.0, curvature=0.2, accel=-0.02, steps=10)
    sigma = 0.5  # gate = 3 sigma = 1.5 m (+ 1 mm floor)
    on = [Observation(t_s=2.0 * k, xy=tuple(traj[0, k, :2]), sigma_m=sigma) for k in (0, 4, 9)]
    assert wm.check(traj, observations=on).feasible[0]
    # Between waypoints: the arc of the kinematic model, exactly (t = 5 s, half way through step 2).
    mid = rollout(traj[:, 2], np.array([[[-0.02, 0.2]]]), 1.0, wm.scenario.limits)[0, 1, :2]
    assert wm.check(traj, observations=[Observation(5.0, tuple(mid), 0.0)]).feasible[0]
    off = [Observation(t_s=8.0, xy=(traj[0, 4, 0] + 1.6, traj[0, 4, 1]), sigma_m=sigma)]
    v = wm.check(traj, observations=off)
    assert v.reasons[0] == ["obs.inconsistent"] and v.first_violation_step[0] == 4
    # Observations outside the batch's time span are not this batch's business.
    far = [Observation(t_s=100.0, xy=(500.0, 500.0), sigma_m=sigma)]
    assert wm.check(traj, observations=far).feasible[0]
    # A chunk starting later: t0 shifts both the observation times and the observer.
    v = wm.check(traj[:, 4:], t0_s=8.0, observations=off)
    assert v.reasons[0] == ["obs.inconsistent"] and v.first_violation_step[0] == 0
    ok, first = wm.feasible_mask(traj, observations=off)
    assert not ok[0] and first[0] == 4
