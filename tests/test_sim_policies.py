"""Behaviour policies: each does what its name says, and the world model accepts every one."""

from __future__ import annotations

import collections

import numpy as np
import pytest

from trace_forecast.scenario.registry import make_scenario
from trace_forecast.sim.episode import make_episode
from trace_forecast.sim.kinematics import wrap_angle
from trace_forecast.sim.policies import behaviour_by_name, simulate

TASKS = ["T1", "T2", "T3", "T4", "T5"]


def _lateral(sc, lane_id, xy):
    """Signed distance to the left (+) of a lane's centre line in its travel direction [m]."""
    import shapely

    lane = next(ln for ln in sc.lanes if ln.id == lane_id)
    line = shapely.LineString(lane.centerline)
    d = shapely.distance(shapely.points(xy), line)
    s = line.project(shapely.points(xy))
    p = np.array([line.interpolate(si).coords[0] for si in s])
    q = np.array([line.interpolate(si + 0.1).coords[0] for si in s])
    t = q - p
    cross = t[:, 0] * (xy[:, 1] - p[:, 1]) - t[:, 1] * (xy[:, 0] - p[:, 0])
    return np.sign(cross) * d


def test_heading_policy_turns_to_the_commanded_course():
    sc = make_scenario("T1")
    b = behaviour_by_name(sc, "alter_starboard")  # 25 deg to starboard at ~32 s
    ini = np.array([[230.0, 103.0, np.pi, 0.9]])
    tr = simulate(sc, b, ini, 40)[0]
    assert abs(wrap_angle(tr[10, 2] - np.pi)) < 1e-9  # course held before the turn
    assert np.degrees(wrap_angle(tr[-1, 2] - np.pi)) == pytest.approx(-25.0, abs=0.5)
    assert np.allclose(tr[:, 3], 0.9)


def test_path_policy_settles_on_the_lateral_offset():
    sc = make_scenario("T2")
    keep = simulate(
        sc, behaviour_by_name(sc, "keep_course"), np.array([[30.0, 96.0, 0.1, 0.5]]), 40
    )[0]
    lat = _lateral(sc, "channel", keep[:, :2])
    assert abs(lat[0] + 4.0) < 0.01 and np.abs(lat[-10:] + 3.0).max() < 0.1  # converges to -3 m
    yld = simulate(
        sc, behaviour_by_name(sc, "yield_starboard"), np.array([[30.0, 97.0, 0.0, 0.5]]), 50
    )[0]
    assert np.abs(_lateral(sc, "channel", yld[-5:, :2]) + 5.3).max() < 0.15
    assert yld[-1, 3] == pytest.approx(0.4, abs=1e-6)


def test_road_behaviours_do_what_they_say():
    sc = make_scenario("T4")
    ini = np.array([[40.0, -1.75, 0.0, 11.0]])
    n = 50
    run = {b.name: simulate(sc, b, ini, n)[0] for b in sc.spec.target.behaviours}
    assert run["keep_lane_and_speed"][-1, 3] == pytest.approx(11.0)
    assert run["slow_down"][-1, 3] == pytest.approx(6.5, abs=1e-6)
    assert run["accelerate"][-1, 3] == pytest.approx(13.0, abs=1e-6)
    assert run["move_right_in_lane"][-1, 1] == pytest.approx(-2.55, abs=0.1)
    assert run["slow_and_move_to_shoulder"][-1, 1] == pytest.approx(-4.75, abs=0.1)


def test_behaviour_weights_are_sampled_in_proportion():
    sc = make_scenario("T5")
    counts = collections.Counter(make_episode(sc, s).behaviour for s in range(300))
    w = {b.name: b.weight for b in sc.spec.target.behaviours}
    total = sum(w.values())
    for name, wi in w.items():
        assert counts[name] / 300 == pytest.approx(wi / total, abs=0.07)


@pytest.mark.parametrize("task", TASKS)
def test_world_model_accepts_every_true_future(task):
    """Every behaviour of every task, over several seeds, gives a true future the world model
    accepts at every update (observations included)."""
    from trace_forecast.world.model import WorldModel

    sc = make_scenario(task)
    wm = WorldModel(sc)
    bad = collections.Counter()
    for b in sc.spec.target.behaviours:
        for seed in range(6):
            ep = make_episode(sc, seed, behaviour=b.name)
            fut = np.stack([ep.true_future(i) for i in range(ep.n_updates)])
            for i in range(ep.n_updates):
                v = wm.check(
                    fut[i], t0_s=float(ep.update_times_s[i]), observations=ep.observations_until(i)
                )
                if not v.feasible[0]:
                    bad[(b.name, tuple(v.reasons[0]))] += 1
    assert not bad, dict(bad)
