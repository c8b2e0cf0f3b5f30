"""Episodes from recorded traffic (sim/recorded.py): the truth is the recording, no simulator."""

from __future__ import annotations

import dataclasses
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from trace_forecast.errors import ScenarioError
from trace_forecast.scenario.commonroad import load_commonroad
from trace_forecast.scenario.recording import Recording
from trace_forecast.sim.episode import make_episode
from trace_forecast.sim.recorded import (
    eligible_ids,
    is_eligible,
    needed_duration_s,
    scenario_for_run,
    target_for_run,
)

DATA = Path(__file__).parent / "data" / "commonroad"
LANKER = DATA / "USA_Lanker-1_1_T-1.xml"  # 2018b
US101 = DATA / "USA_US101-4_1_T-1.xml"  # 2020a


@pytest.fixture(scope="module")
def lanker():
    return load_commonroad(LANKER)


def _states_in_file(path: Path) -> dict[int, int]:
    """Recorded states per dynamic obstacle, counted straight from the XML (initial + trajectory)."""
    root = ET.parse(path).getroot()
    obs = root.findall("dynamicObstacle") + [
        o for o in root.findall("obstacle") if o.findtext("role") == "dynamic"
    ]
    return {int(o.get("id")): 1 + len(o.findall("./trajectory/state")) for o in obs}


@pytest.mark.parametrize("path", [LANKER, US101], ids=["2018b", "2020a"])
def test_episode_is_the_recorded_track(path):
    sc = load_commonroad(path)
    veh = sc.recording.vehicle(sc.target_id)
    ep = make_episode(sc, 3)
    assert ep.behaviour == "recorded" and not ep.rare
    assert sc.dt_s == pytest.approx(sc.recording.dt_s)  # grid = the recording's step
    n = len(ep.times_s)
    np.testing.assert_array_equal(ep.target, veh.states[:n])  # t0_step = 0 in these files
    o = sc.spec.observation
    t = np.array([ob.t_s for ob in ep.observations])
    assert len(t) == o.n_updates + 1
    np.testing.assert_allclose(ep.update_times_s, t[1:])
    gaps = np.diff(t)
    assert gaps.min() >= o.min_interval_s - sc.dt_s / 2 - 1e-9
    assert gaps.max() <= o.max_interval_s + sc.dt_s / 2 + 1e-9
    # Sparse noisy samples of the recorded positions, inside the gate.
    idx = np.round(t / sc.dt_s).astype(int)
    err = np.hypot(*(np.array([ob.xy for ob in ep.observations]) - veh.states[idx, :2]).T)
    assert 0 < err.max() <= o.gate_sigmas * o.position_sigma_m + 1e-9
    # The truth of every update is the recording, a full horizon inside the track.
    for u in range(ep.n_updates):
        k = ep.update_step(u)
        np.testing.assert_array_equal(ep.true_future(u), veh.states[k : k + sc.n_steps + 1])
        assert ep.true_future(u).shape == (sc.n_steps + 1, 4)
    # Deterministic per seed; another seed draws another schedule or noise.
    again = make_episode(sc, 3)
    assert [ob.xy for ob in again.observations] == [ob.xy for ob in ep.observations]
    other = make_episode(sc, 4)
    assert [ob.xy for ob in other.observations] != [ob.xy for ob in ep.observations]


def test_eligible_vehicles_are_those_with_a_long_enough_track(lanker):
    counts = _states_in_file(LANKER)
    need = round(needed_duration_s(lanker) / lanker.recording.dt_s) + 1
    assert need == 41  # 2.0 s of observations + 2.0 s horizon at 0.1 s
    expected = [vid for vid, n in counts.items() if n >= need]
    assert eligible_ids(lanker) == expected
    assert len(expected) == 22  # measured on the file (README: tracks of up to 40 steps)
    assert [target_for_run(lanker, i) for i in range(3)] == expected[:3]
    with pytest.raises(ScenarioError, match="--runs 22 or fewer"):
        target_for_run(lanker, 22)


def test_run_i_forecasts_the_ith_eligible_vehicle(lanker):
    sc = scenario_for_run(lanker, 2)
    assert sc.target_id == eligible_ids(lanker)[2]
    veh = sc.recording.vehicle(sc.target_id)
    assert sc.footprint == (veh.length_m, veh.width_m)  # the target's own shape
    ep = make_episode(sc, 2)
    np.testing.assert_array_equal(ep.target, veh.states[: len(ep.times_s)])
    assert scenario_for_run(lanker, 0, target_id=lanker.target_id) is lanker


def test_short_or_unknown_target_is_refused(lanker):
    counts = _states_in_file(LANKER)
    short = min(counts, key=counts.get)  # a 9-state track
    sc = load_commonroad(LANKER, target_id=short)
    assert not is_eligible(sc, sc.recording.vehicle(short))
    with pytest.raises(ScenarioError, match="Eligible ids: 1213"):
        make_episode(sc, 0)
    with pytest.raises(ScenarioError, match="known ids"):
        scenario_for_run(lanker, 0, target_id=999999)


def _shifted(sc, t0_step: int, dt_s: float):
    """The scenario on another grid with its target starting later in the recording."""
    veh = sc.recording.vehicle(sc.target_id)
    moved = dataclasses.replace(veh, t0_step=t0_step)
    rec = Recording(
        sc.recording.source,
        sc.recording.dt_s,
        tuple(moved if v.id == veh.id else v for v in sc.recording.vehicles),
    )
    spec = sc.spec.model_copy(update={"dt_s": dt_s})
    return dataclasses.replace(sc, spec=spec, recording=rec), moved


def test_a_coarser_grid_takes_every_kth_state_from_the_track_start(lanker):
    long_ = max(lanker.recording.vehicles, key=lambda v: v.n_steps)
    sc = scenario_for_run(lanker, 0, target_id=long_.id)
    # dt 0.2 s = every 2nd recorded state; a track starting at step 3 (0.3 s) starts on the grid
    # at 0.4 s = recording step 4 = its states[1]. Its 41 states end at 4.3 s: 0.4 + 2.0 s of
    # observations + a 2.0 s horizon do not fit, a 1.6 s horizon does.
    sc2, veh = _shifted(sc, 3, 0.2)
    assert not is_eligible(sc2, veh)
    with pytest.raises(ScenarioError, match="a forecast needs"):
        make_episode(sc2, 0)
    sc2 = dataclasses.replace(sc2, spec=sc2.spec.model_copy(update={"horizon_s": 1.6}))
    assert is_eligible(sc2, veh)
    ep = make_episode(sc2, 0)
    steps = np.round(ep.times_s / 0.1).astype(int)
    live = steps >= 4
    assert steps[live][0] == 4 and np.all(np.diff(steps) == 2)
    np.testing.assert_array_equal(ep.target[live], veh.states[steps[live] - 3])
    np.testing.assert_array_equal(ep.target[~live], np.repeat(veh.states[1:2], (~live).sum(), 0))
    assert ep.observations[0].t_s == pytest.approx(0.4)
    assert ep.update_times_s[-1] + sc2.horizon_s <= 4.3 + 1e-9
    with pytest.raises(ScenarioError, match="whole multiple"):
        make_episode(_shifted(sc, 0, 0.15)[0], 0)
