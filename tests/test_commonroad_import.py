"""CommonRoad import: both format versions, the map, limits, dispatch, errors, show --json round trip."""

from __future__ import annotations

import json
import logging
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import shapely

from trace_forecast.errors import ScenarioError
from trace_forecast.scenario import commonroad
from trace_forecast.scenario.commonroad import load_commonroad
from trace_forecast.scenario.commonroad.reader import read_commonroad
from trace_forecast.scenario.commonroad.roadmap import MapTolerance, lanelet_polygon, navigable_road
from trace_forecast.scenario.registry import make_scenario
from trace_forecast.scenario.scenario import footprint_corners

DATA = Path(__file__).parent / "data" / "commonroad"
LANKER = DATA / "USA_Lanker-1_1_T-1.xml"  # 2018b
PEACH = DATA / "USA_Peach-4_8_T-1.xml"  # 2020a
US101 = DATA / "USA_US101-4_1_T-1.xml"  # 2020a
FILES = {"2018b": [LANKER], "2020a": [PEACH, US101]}


@pytest.mark.parametrize(
    ("path", "version", "n_lanelets", "n_vehicles", "longest"),
    [(LANKER, "2018b", 91, 24, 41), (PEACH, "2020a", 79, 9, 61), (US101, "2020a", 12, 22, 101)],
    ids=["lanker-2018b", "peach-2020a", "us101-2020a"],
)
def test_both_versions_read(path, version, n_lanelets, n_vehicles, longest):
    cr = read_commonroad(path)
    assert cr.version == version
    assert cr.dt_s == pytest.approx(0.1)
    assert len(cr.lanelets) == n_lanelets
    dyn = [o for o in cr.obstacles if o.role == "dynamic"]
    assert len(dyn) == n_vehicles
    assert max(len(o.steps) for o in dyn) == longest
    for o in dyn:
        assert o.states.shape == (len(o.steps), 4)
        assert np.all(np.diff(o.steps) == 1)


def _commonroad_io_dump(path: Path) -> dict:
    """Lanelets and obstacles as read by commonroad-io (in a subprocess: it needs the pure-Python
    protobuf backend with the protobuf installed here, see docs/real-traffic.md)."""
    code = (
        "import json,sys\n"
        "from commonroad.common.file_reader import CommonRoadFileReader\n"
        "s,_=CommonRoadFileReader(sys.argv[1]).open()\n"
        "out={'lanelets':{str(l.lanelet_id):[l.left_vertices.tolist(),l.right_vertices.tolist()]"
        " for l in s.lanelet_network.lanelets},'obstacles':{}}\n"
        "for o in s.dynamic_obstacles:\n"
        "  st=[o.initial_state]+list(o.prediction.trajectory.state_list)\n"
        "  out['obstacles'][str(o.obstacle_id)]=[[*x.position.tolist(),x.orientation,x.velocity,"
        "x.time_step] for x in st]\n"
        "print(json.dumps(out))\n"
    )
    env = {**os.environ, "PROTOCOL_BUFFERS_PYTHON_IMPLEMENTATION": "python"}
    res = subprocess.run(
        [sys.executable, "-c", code, str(path)],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )
    assert res.returncode == 0, res.stderr[-2000:]
    return json.loads(res.stdout)


@pytest.mark.parametrize("path", [LANKER, US101], ids=["2018b", "2020a"])
def test_reader_agrees_with_commonroad_io(path):
    pytest.importorskip("commonroad")
    ref = _commonroad_io_dump(path)
    cr = read_commonroad(path)
    assert {str(ll.id) for ll in cr.lanelets} == set(ref["lanelets"])
    for ll in cr.lanelets:
        left, right = ref["lanelets"][str(ll.id)]
        np.testing.assert_allclose(ll.left, left)
        np.testing.assert_allclose(ll.right, right)
    dyn = {str(o.id): o for o in cr.obstacles if o.role == "dynamic"}
    assert set(dyn) == set(ref["obstacles"])
    for oid, rows in ref["obstacles"].items():
        r = np.asarray(rows)
        np.testing.assert_allclose(dyn[oid].states, r[:, :4])
        np.testing.assert_array_equal(dyn[oid].steps, r[:, 4])


def test_import_builds_a_road_scenario(caplog):
    commonroad._ANNOUNCED.clear()  # the choice is named once per file and process
    with caplog.at_level(logging.WARNING, logger="trace_forecast.scenario.commonroad"):
        sc = make_scenario(str(US101))  # dispatch on the suffix
    assert sc.domain == "road"
    assert sc.recording is not None and len(sc.recording.vehicles) == 22
    # The default target is the longest track, and the choice is named.
    assert sc.target_id == 427
    assert "target 427" in caplog.text and "longest" in caplog.text
    # Freeway limits come from the vehicle type, not from T4/T5 (15 m/s).
    v = sc.recording.vehicle(427)
    fastest = max(u.states[:, 3].max() for u in sc.recording.vehicles)
    assert sc.limits.max_speed_mps == pytest.approx(50.8)
    assert sc.limits.max_speed_mps > fastest > 15.0
    assert sc.footprint == (v.length_m, v.width_m)
    assert len(sc.lanes) == 12 and all(ln.direction == "forward" for ln in sc.lanes)
    assert sc.dt_s == pytest.approx(0.1)
    # The observer is the planning problem's ego, heading for the goal region's centre.
    np.testing.assert_allclose(sc.observer.waypoints, [[0.0, 0.0], [17.836, -17.2178]])


def test_the_default_choice_is_named_once(caplog):
    """The bench and the CLI load one file several times: the default target is named once."""
    commonroad._ANNOUNCED.clear()
    with caplog.at_level(logging.WARNING, logger="trace_forecast.scenario.commonroad"):
        for _ in range(3):
            assert load_commonroad(US101).target_id == 427
        load_commonroad(US101, target_id=381)  # no default taken: nothing to say
    assert caplog.text.count("chosen by default") == 1


def test_a_caller_that_picks_the_target_is_not_told_the_default(caplog):
    """Inside ``target_chosen_elsewhere`` (run --target, the bench's run-i vehicle) the default is
    not named, and the one announcement is kept for a later load that does use it."""
    commonroad._ANNOUNCED.clear()
    with caplog.at_level(logging.WARNING, logger="trace_forecast.scenario.commonroad"):
        with commonroad.target_chosen_elsewhere():
            assert load_commonroad(US101).target_id == 427
        assert "chosen by default" not in caplog.text
        load_commonroad(US101)
    assert caplog.text.count("chosen by default") == 1


def test_target_and_observer_options():
    sc = load_commonroad(US101, target_id=381, observer_id=389)
    assert sc.target_id == 381
    assert sc.observer.vehicle.id == 389
    v = sc.recording.vehicle(389)
    t = (v.t0_step + np.arange(v.n_steps)) * 0.1
    np.testing.assert_allclose(sc.observer.states(t), v.states, atol=1e-9)


def test_unknown_target_is_one_clear_error():
    with pytest.raises(
        ScenarioError, match=r"no recorded dynamic obstacle with id 999; known ids: 373"
    ):
        load_commonroad(US101, target_id=999)
    with pytest.raises(ScenarioError, match="only to a CommonRoad"):
        make_scenario("T4", target_id=3)


def test_map_closes_slivers_and_extends_open_ends():
    cr = read_commonroad(LANKER)
    raw = shapely.union_all([lanelet_polygon(ll) for ll in cr.lanelets])
    holes_raw = sum(len(p.interiors) for p in getattr(raw, "geoms", [raw]))
    tol = MapTolerance(sliver_m=0.05, tolerance_m=0.0, open_end_m=15.0)
    road = shapely.union_all(navigable_road(cr, tol))
    holes = sum(len(p.interiors) for p in getattr(road, "geoms", [road]))
    assert holes < holes_raw  # slivers between lanelets are gone
    # Vehicle 1257 drives off the mapped road at an open lanelet end: outside the raw union,
    # inside once the open ends are extended.
    sc = load_commonroad(LANKER, target_id=1257)
    v = sc.recording.vehicle(1257)
    fp = [shapely.Polygon(c) for c in footprint_corners(v.states, v.length_m, v.width_m)]
    assert max(raw.distance(shapely.Point(c)) for p in fp for c in p.exterior.coords) > 2.0
    assert all(road.buffer(1e-6).covers(p) for p in fp)
    # The default tolerance grows the road by 0.5 m (NGSIM).
    assert sc.navigable.area == pytest.approx(road.buffer(0.5, join_style="mitre").area, rel=2e-3)


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-c", "from trace_forecast.cli.main import main; main()", *args],
        capture_output=True,
        text=True,
        timeout=600,
    )


@pytest.mark.parametrize(
    ("content", "needle"),
    [
        (
            "<commonRoad commonRoadVersion='2020a' timeStepSize='0.1'><lanelet id='1'>",
            "malformed XML",
        ),
        (
            "<commonRoad commonRoadVersion='2031z' timeStepSize='0.1'/>",
            "unknown CommonRoad version",
        ),
        (
            "<?xml version='1.0'?><!DOCTYPE r [<!ENTITY a 'x'>]><commonRoad>&a;</commonRoad>",
            "document type",
        ),
    ],
    ids=["malformed", "unknown-version", "dtd"],
)
def test_bad_files_get_one_clear_error(tmp_path, content, needle):
    f = tmp_path / "bad.xml"
    f.write_text(content)
    res = _cli("show", str(f), "--json")
    assert res.returncode == 3
    assert "Traceback" not in res.stderr
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: ") and str(f) in lines[0]
    assert needle in lines[0]


def test_unknown_target_on_the_cli():
    res = _cli("show", str(PEACH), "--target", "12345", "--json")
    assert res.returncode == 3 and "Traceback" not in res.stderr
    assert "known ids: 507, 512" in res.stderr


def test_show_json_round_trips_the_layers(tmp_path):
    res = _cli("show", str(PEACH), "--json", "--target", "564")
    assert res.returncode == 0, res.stderr
    d = json.loads(res.stdout)
    assert d["target_initial_state"] is not None
    feats = [
        f for layer in ("navigable", "obstacles", "restricted") for f in d["map"][layer]["features"]
    ]
    (tmp_path / "layers.geojson").write_text(
        json.dumps({"type": "FeatureCollection", "features": feats})
    )
    spec = dict(d["map_spec"])
    spec.update({"navigable": [], "obstacles": [], "restricted": [], "geojson": "layers.geojson"})
    lanes = [
        {"id": f["properties"]["id"], "centerline": f["geometry"]["coordinates"],
         "width_m": f["properties"]["width_m"], "direction": f["properties"]["direction"]}
        for f in d["map"]["lanes"]["features"]
    ]  # fmt: skip
    spec["lanes"] = lanes
    keys = ("id", "domain", "summary", "dt_s", "horizon_s", "target", "observer", "rules",
            "observation", "evaluation")  # fmt: skip
    import yaml

    (tmp_path / "s.yaml").write_text(yaml.safe_dump({**{k: d[k] for k in keys}, "map": spec}))
    back = make_scenario(str(tmp_path / "s.yaml"))
    orig = load_commonroad(PEACH, target_id=564)
    assert back.navigable.symmetric_difference(orig.navigable).area < 1e-9
    assert len(back.lanes) == len(orig.lanes) == 79
    for a, b in zip(back.lanes, orig.lanes, strict=True):
        assert a.id == b.id and a.width_m == b.width_m and a.direction == b.direction
        np.testing.assert_array_equal(a.centerline, b.centerline)


def _state(x: float, y: float, h: float, v: float, t: int, tag: str = "state") -> str:
    return (
        f"<{tag}><position><point><x>{x}</x><y>{y}</y></point></position>"
        f"<orientation><exact>{h}</exact></orientation><time><exact>{t}</exact></time>"
        f"<velocity><exact>{v}</exact></velocity></{tag}>"
    )


def _bound(tag: str, y: float) -> str:
    pts = "".join(f"<point><x>{x}</x><y>{y}</y></point>" for x in (0.0, 50.0, 100.0))
    return f"<{tag}>{pts}</{tag}>"


def _mini_file(tmp_path: Path) -> Path:
    """A 2020a file: two parallel lanelets (0..100 m, 3.5 m each), a parked car (static
    obstacle) at x = 60 m in the right lane, and two cars driving east."""
    lanes = (
        f"<lanelet id='1'>{_bound('leftBound', 3.5)}{_bound('rightBound', 0.0)}"
        "<adjacentLeft ref='2' drivingDir='same'/></lanelet>"
        f"<lanelet id='2'>{_bound('leftBound', 7.0)}{_bound('rightBound', 3.5)}"
        "<adjacentRight ref='1' drivingDir='same'/></lanelet>"
    )
    static = (
        "<staticObstacle id='10'><type>parkedVehicle</type><shape><rectangle><length>4.0"
        "</length><width>2.0</width></rectangle></shape>"
        f"{_state(60.0, 1.75, 0.0, 0.0, 0, 'initialState')}</staticObstacle>"
    )

    def car(oid: int, y: float) -> str:
        traj = "".join(_state(10.0 + 1.0 * k, y, 0.0, 10.0, k) for k in range(1, 30))
        return (
            f"<dynamicObstacle id='{oid}'><type>car</type><shape><rectangle><length>4.5"
            "</length><width>1.8</width></rectangle></shape>"
            f"{_state(10.0, y, 0.0, 10.0, 0, 'initialState')}<trajectory>{traj}</trajectory>"
            "</dynamicObstacle>"
        )

    xml = (
        "<?xml version='1.0'?><commonRoad commonRoadVersion='2020a' timeStepSize='0.1' "
        f"benchmarkID='MINI-1' source='handmade'>{lanes}{static}{car(20, 5.25)}{car(21, 1.75)}"
        "</commonRoad>"
    )
    p = tmp_path / "mini.xml"
    p.write_text(xml)
    return p


def test_static_obstacles_lanes_and_a_file_without_planning_problem(tmp_path):
    from trace_forecast.world.model import WorldModel
    from trace_forecast.world.traffic import recorded_world_config

    sc = make_scenario(str(_mini_file(tmp_path)), target_id=21)
    assert sc.observer.vehicle.id == 20  # no planning problem: another recorded vehicle
    (obst,) = sc.obstacles
    np.testing.assert_allclose(obst.bounds, (58.0, 0.75, 62.0, 2.75))
    assert [ln.id for ln in sc.lanes] == ["1", "2"]
    np.testing.assert_allclose(sc.lanes[0].centerline[:, 1], 1.75)
    assert sc.lanes[0].width_m == pytest.approx(3.5)
    # The road (default tolerance 0.5 m, open ends + 15 m) covers both lanes; cars are limited as cars.
    assert sc.navigable.covers(shapely.box(-15.0, -0.5, 115.0, 7.5))
    assert not sc.navigable.covers(shapely.box(-15.0, -0.6, 115.0, 7.5))
    wm = WorldModel(sc, recorded_world_config())
    v = sc.recording.vehicle(21)
    assert wm.check(v.states[None], t0_s=0.0).feasible[0]
    # Driving on through the parked car is a collision, at the waypoint where it touches.
    x = 50.0 + np.arange(12.0)  # front at x + 2.25 m reaches the car's rear (58 m) at x = 55.75
    through = np.c_[x, np.full(12, 1.75), np.zeros(12), np.full(12, 10.0)][None]
    verdict = wm.check(through, t0_s=0.0)
    assert "map.collision" in verdict.reasons[0]
    assert verdict.first_violation_step[0] == 6


def test_recording_interpolates_between_steps_and_across_pi():
    from trace_forecast.scenario.recording import RecordedVehicle, Recording, interp_states

    st = np.array([[0.0, 0.0, 3.1, 1.0], [-0.1, 0.0, -3.1, 1.0], [-0.2, 0.0, -3.0, 1.2]])
    v = RecordedVehicle(7, "car", 4.0, 2.0, t0_step=5, raw=st, states=st)
    w = RecordedVehicle(8, "car", 4.0, 2.0, t0_step=0, raw=st[:2], states=st[:2])
    rec = Recording("x.xml", 0.1, (v, w))
    t = np.array([0.45, 0.55, 0.6, 0.65, 0.75])
    every = rec.all_states_at(t)
    assert np.isnan(every[0, 0]).all() and np.isnan(every[0, -1]).all()  # before / after track

    def same(a, b):
        np.testing.assert_allclose(a[..., [0, 1, 3]], b[..., [0, 1, 3]], atol=1e-12)
        np.testing.assert_allclose(np.angle(np.exp(1j * (a[..., 2] - b[..., 2]))), 0, atol=1e-12)

    same(every[0, 1], np.array([-0.05, 0.0, np.pi, 1.0]))  # halfway across pi: pi, not 0
    same(every[0, 3], np.array([-0.15, 0.0, -3.05, 1.1]))
    for i, veh in enumerate(rec.vehicles):
        ref = interp_states(veh.states, veh.t0_step, 0.1, t)
        np.testing.assert_array_equal(np.isnan(every[i]), np.isnan(ref))
        ok = ~np.isnan(ref[:, 0])
        same(every[i][ok], ref[ok])
    states, lengths, widths = rec.states_at(t, exclude=7)
    assert widths.tolist() == [2.0]
    assert states.shape == (1, 5, 4) and lengths.tolist() == [4.0]
