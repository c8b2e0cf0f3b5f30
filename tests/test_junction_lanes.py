"""Junctions in imported CommonRoad maps: the lanelets that cross inside an intersection box are
junction lanes (exempt from the position-based direction rule), every other lanelet keeps its
direction, so a real left turn through the box is accepted and a wrong-way drive on a normal lane
is still rejected (docs/real-traffic.md, "Junctions")."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from trace_forecast.scenario.commonroad import load_commonroad
from trace_forecast.scenario.commonroad.reader import read_commonroad
from trace_forecast.scenario.commonroad.roadmap import junction_lanelets
from trace_forecast.world.model import WorldModel
from trace_forecast.world.traffic import judge_traffic, recorded_world_config

DATA = Path(__file__).parent / "data" / "commonroad"
LANKER = DATA / "USA_Lanker-1_1_T-1.xml"
PEACH = DATA / "USA_Peach-4_8_T-1.xml"
US101 = DATA / "USA_US101-4_1_T-1.xml"


def test_peachtree_junction_is_the_intersection_elements_box():
    """Geometry alone (centre lines crossing at >= 45 deg) finds the lanelets that the file's
    ``<intersection>`` element leads into from its straight and left successors."""
    cr = read_commonroad(PEACH)
    assert len(cr.intersections) == 1
    by_id = {ll.id: ll for ll in cr.lanelets}
    through = {
        s
        for inc in cr.intersections[0]
        for lid in (*inc.successors_straight, *inc.successors_left)
        for s in by_id[lid].successors
    }
    assert len(through) == 14
    assert junction_lanelets(cr) == through
    # The right-turn successors merge (they cross no other lanelet): not part of the box.
    rights = {lid for inc in cr.intersections[0] for lid in inc.successors_right}
    assert not rights & junction_lanelets(cr)


def test_junctions_without_intersection_elements_and_on_a_freeway():
    """2018b (no ``<intersection>``): the one box of Lankershim is found the same way; US-101
    (a freeway: lanes merge, none cross) has none."""
    lanker = read_commonroad(LANKER)
    assert not lanker.intersections
    box = junction_lanelets(lanker)
    assert len(box) == 15
    by_id = {ll.id: ll for ll in lanker.lanelets}
    # Each box lanelet connects an approach to an exit: its neighbours in the file are outside it.
    for lid in box:
        assert by_id[lid].predecessors and by_id[lid].successors
        assert not (set(by_id[lid].predecessors) | set(by_id[lid].successors)) & box
    assert junction_lanelets(read_commonroad(US101)) == frozenset()


def test_imported_lanes_are_junction_lanes_exactly_in_the_junction():
    for path in (LANKER, PEACH, US101):
        sc = load_commonroad(path)
        box = {str(i) for i in junction_lanelets(read_commonroad(path))}
        for lane in sc.lanes:
            # Still directed for routes (proposer, critic); only the wrong-way rule skips them.
            assert lane.direction == "forward", (path, lane.id)
            assert lane.junction == (lane.id in box), (path, lane.id)


def _along(sc, lane_id: str, reverse: bool, speed_mps: float, n: int) -> np.ndarray:
    """``(n, 4)`` states at ``speed_mps`` along a lane's centre line (from its middle)."""
    lane = next(ln for ln in sc.lanes if ln.id == lane_id)
    c = np.asarray(lane.centerline, dtype=float)
    if reverse:
        c = c[::-1]
    seg = np.hypot(*np.diff(c, axis=0).T)
    s_cum = np.r_[0.0, np.cumsum(seg)]
    length = speed_mps * sc.dt_s * (n - 1)
    assert s_cum[-1] > length + 2.0, "the lane is long enough for the test drive"
    s = 0.5 * (s_cum[-1] - length) + speed_mps * sc.dt_s * np.arange(n)
    xy = np.c_[np.interp(s, s_cum, c[:, 0]), np.interp(s, s_cum, c[:, 1])]
    d = np.gradient(xy, axis=0)
    h = np.arctan2(d[:, 1], d[:, 0])
    return np.c_[xy, h, np.full(n, speed_mps)]


@pytest.mark.parametrize(
    ("path", "lane_id"),
    [
        (PEACH, "43349"),  # the southbound approach to the box
        (PEACH, "43590"),  # the left-turn pocket; a box lanelet (43634) overlaps it head-on
        (LANKER, "3606"),  # 2018b: an approach lanelet ending at the box
    ],
)
def test_wrong_way_on_a_normal_lanelet_is_still_rejected(path, lane_id):
    sc = load_commonroad(path)
    assert lane_id not in {str(i) for i in junction_lanelets(read_commonroad(path))}
    world = WorldModel(sc, recorded_world_config(sc.dt_s))
    n = 11  # 1 s at 0.1 s steps
    speed = 4.0 if lane_id == "43590" else 6.0  # 43590 is 11 m long
    fwd, back = _along(sc, lane_id, False, speed, n), _along(sc, lane_id, True, speed, n)
    v = world.check(np.stack([fwd, back]), t0_s=1000.0)  # long after every recorded vehicle
    assert "road.wrong_way" not in v.reasons[0]
    assert "road.wrong_way" in v.reasons[1]


def test_the_box_has_no_position_based_direction():
    """Inside the junction, a drive against one box lanelet is not judged by the position rule:
    the direction there comes from the route (as in T5, whose intersection box has no lanes)."""
    sc = load_commonroad(PEACH)
    world = WorldModel(sc, recorded_world_config(sc.dt_s))
    back = _along(sc, "43624", True, 3.0, 6)
    assert "road.wrong_way" not in world.check(back[None], t0_s=1000.0).reasons[0]


def test_the_peachtree_left_turn_is_accepted():
    """Vehicle 605 turns left on a tighter arc than the map's turning lanelet 43648: from step 45
    on it lies only in box lanelets of other directions (43630 -93 deg, 43624 0 deg, 43654)."""
    res = judge_traffic(PEACH)
    row = next(r for r in res["vehicles"] if r["id"] == 605)
    assert row["feasible"] is True and row["steps"] == 61
    sc = load_commonroad(PEACH, target_id=605)
    v = sc.recording.vehicle(605)
    heading = math.degrees(float(v.states[50, 2]))
    assert 100.0 < heading < 125.0  # turning left through the box, far from 0 and -93 deg
    assert res["accepted_share"] == 1.0


def _lanelet(lid: int, center: list[list[float]], width: float = 3.0, **links):
    from trace_forecast.scenario.commonroad.reader import CRLanelet

    c = np.asarray(center, dtype=float)
    d = np.gradient(c, axis=0)
    n = np.c_[-d[:, 1], d[:, 0]] / np.hypot(*d.T)[:, None]
    return CRLanelet(id=lid, left=c + 0.5 * width * n, right=c - 0.5 * width * n, **links)


def _file(*lanelets):
    from trace_forecast.scenario.commonroad.reader import CRFile

    return CRFile(path="x.xml", version="2020a", benchmark_id="X", dt_s=0.1,
                  lanelets=tuple(lanelets), obstacles=())  # fmt: skip


def test_crossing_merging_and_joints():
    """A crossing at 50 deg is a junction; a merge at 20 deg is not, nor is a successor joint with
    a 60 deg kink (where one lanelet ends and the next starts)."""
    a = _lanelet(1, [[0, 0], [20, 0], [40, 0]])
    cross = _lanelet(2, [[10, -11.92], [20, 0], [30, 11.92]])  # through a's middle at 50 deg
    steep = _lanelet(3, [[20, -15], [25, 0], [30, 15]])  # 72 deg
    merge = _lanelet(4, [[0, -7], [19, 0]])  # 20 deg, meets a inside
    kink = _lanelet(5, [[40, 0], [45, 8.66]], predecessors=(1,))  # 60 deg at a's end
    assert junction_lanelets(_file(a, cross)) == {1, 2}
    assert junction_lanelets(_file(a, steep)) == {1, 3}
    assert junction_lanelets(_file(a, steep), min_crossing_deg=80.0) == frozenset()
    assert junction_lanelets(_file(a, merge)) == frozenset()
    assert junction_lanelets(_file(a, kink)) == frozenset()
