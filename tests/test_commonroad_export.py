"""Export back to CommonRoad: the hypotheses become the target's prediction, read by commonroad-io."""

from __future__ import annotations

import json
import logging
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from trace_forecast.errors import ScenarioError, TrajectoryError
from trace_forecast.export.commonroad import export_commonroad
from trace_forecast.scenario.commonroad import load_commonroad
from trace_forecast.scenario.commonroad.reader import read_commonroad

DATA = Path(__file__).parent / "data" / "commonroad"
logging.getLogger("trace_forecast.scenario.commonroad").setLevel(logging.ERROR)

_READ_BACK = """
import json, sys
from commonroad.common.file_reader import CommonRoadFileReader
s, pp = CommonRoadFileReader(sys.argv[1]).open()
o = s.obstacle_by_id(int(sys.argv[2]))
p = o.prediction
occ = {str(k): [[r.center.x, r.center.y, r.orientation, r.length, r.width]
                for r in p.occupancies[k].occupancies]
       for k in p.occupancies} if hasattr(p, "occupancies") else {}
print(json.dumps({
    "kind": type(p).__name__, "t0": o.initial_state.time_step,
    "start": [*o.initial_state.position.tolist(), o.initial_state.orientation],
    "occ": occ, "n_dynamic": len(s.dynamic_obstacles),
    "n_lanelets": len(s.lanelet_network.lanelets), "n_problems": len(pp.planning_problem_dict),
}))
"""


def _read_back(path: Path, oid: int) -> dict:
    env = {**os.environ, "PROTOCOL_BUFFERS_PYTHON_IMPLEMENTATION": "python"}
    res = subprocess.run(
        [sys.executable, "-c", _READ_BACK, str(path), str(oid)],
        capture_output=True, text=True, env=env, timeout=300,
    )  # fmt: skip
    assert res.returncode == 0, res.stderr[-3000:]
    return json.loads(res.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize(
    "name", ["USA_Lanker-1_1_T-1.xml", "USA_US101-4_1_T-1.xml"], ids=["2018b", "2020a"]
)
def test_export_is_read_back_by_commonroad_io(tmp_path, name):
    pytest.importorskip("commonroad")
    sc = load_commonroad(DATA / name)
    v = sc.recording.vehicle(sc.target_id)
    t0_s, T = 1.0, sc.n_steps + 1
    k0 = round(t0_s / 0.1) - v.t0_step
    rng = np.random.default_rng(0)
    hyp = np.stack([v.states[k0 : k0 + T] for _ in range(5)])
    hyp[:, :, :2] += rng.normal(0, 0.5, (5, 1, 2))
    out = export_commonroad(sc, hyp, t0_s, tmp_path / "out.xml")
    back = _read_back(out, sc.target_id)
    assert back["kind"] == "SetBasedPrediction"
    assert back["t0"] == 10
    cr = read_commonroad(DATA / name)
    assert back["n_dynamic"] == sum(o.role == "dynamic" for o in cr.obstacles)
    assert back["n_lanelets"] == len(cr.lanelets) and back["n_problems"] == 1
    assert sorted(int(k) for k in back["occ"]) == list(range(11, 10 + T))
    for k, rects in back["occ"].items():
        j = int(k) - 10
        r = np.asarray(rects)
        assert r.shape == (5, 5)
        np.testing.assert_allclose(r[:, :2], hyp[:, j, :2], atol=1e-9)
        np.testing.assert_allclose(np.cos(r[:, 2]), np.cos(hyp[:, j, 2]), atol=1e-9)
        np.testing.assert_allclose(r[:, 3:], [[v.length_m, v.width_m]] * 5)
    np.testing.assert_allclose(back["start"][:2], hyp[:, 0, :2].mean(axis=0), atol=1e-9)
    # Our own reader reads the export too (the target now has no recorded trajectory).
    again = read_commonroad(out)
    tgt = next(o for o in again.obstacles if o.id == sc.target_id)
    assert tgt.steps.tolist() == [10]


def test_export_refuses_bad_input(tmp_path):
    sc = load_commonroad(DATA / "USA_Peach-4_8_T-1.xml")
    hyp = np.zeros((2, 5, 4))
    with pytest.raises(TrajectoryError, match="t0_s must be a whole number"):
        export_commonroad(sc, hyp, 0.05, tmp_path / "a.xml")
    with pytest.raises(TrajectoryError, match=r"\(B, T>=2, 4\)"):
        export_commonroad(sc, np.zeros((2, 1, 4)), 0.0, tmp_path / "a.xml")
    with pytest.raises(TrajectoryError, match="non-finite"):
        export_commonroad(sc, np.full((1, 3, 4), np.nan), 0.0, tmp_path / "a.xml")
    from trace_forecast.scenario.registry import make_scenario

    with pytest.raises(ScenarioError, match="imported from a CommonRoad file"):
        export_commonroad(make_scenario("T4"), hyp, 0.0, tmp_path / "a.xml")
