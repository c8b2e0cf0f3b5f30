"""`trace-forecast check TASK FILE.json`: the public --json contract and its errors."""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from trace_forecast.cli.check_cmds import check_file
from trace_forecast.cli.main import app
from trace_forecast.errors import TrajectoryError
from trace_forecast.world.synthetic import base_spec

runner = CliRunner()


@pytest.fixture()
def task(tmp_path):
    s = base_spec("road")
    s["map"] = {
        "bounds": [0.0, 0.0, 200.0, 200.0],
        "obstacles": [{"kind": "rect", "center": [150, 100], "length_m": 10, "width_m": 10}],
    }
    p = tmp_path / "task.yaml"
    p.write_text(yaml.safe_dump(s))
    return str(p)


def line(x0, speed, n=9, dt=0.25):
    xs = x0 + speed * dt * np.arange(n)
    return np.c_[xs, np.full(n, 100.0), np.zeros(n), np.full(n, speed)]


def write(tmp_path, trajectories, dt=0.25, t0=0.0):
    p = tmp_path / "traj.json"
    p.write_text(json.dumps({"t0_s": t0, "dt_s": dt, "trajectories": trajectories}))
    return str(p)


def test_check_json_contract(task, tmp_path):
    good = line(20.0, 10.0)
    crash = line(130.0, 10.0)  # reaches the obstacle's west face (x = 145) at x + 2.25 >= 145
    f = write(tmp_path, [good.tolist(), crash.tolist(), good[:, :2].tolist(), good[:3].tolist()])
    res = runner.invoke(app, ["check", task, f, "--json"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.output)
    assert [set(d) for d in out] == [{"feasible", "reasons", "first_violation_step"}] * 4
    assert [d["feasible"] for d in out] == [True, False, True, True]
    assert out[1]["reasons"] == ["map.collision"]
    assert out[1]["first_violation_step"] == 6  # x = 130 + 2.5 k; front x + 2.25 >= 145 from k = 6
    assert out[0]["first_violation_step"] == -1 and out[0]["reasons"] == []


def test_check_table_and_t0(task, tmp_path):
    f = write(tmp_path, [line(20.0, 10.0).tolist()])
    res = runner.invoke(app, ["check", task, f, "--t0", "3.0"])
    assert res.exit_code == 0, res.output
    assert "1/1 feasible" in res.output


def test_dt_mismatch_and_bad_rows_are_clear_errors(task, tmp_path):
    f = write(tmp_path, [line(20.0, 10.0).tolist()], dt=0.5)
    with pytest.raises(TrajectoryError, match=r"dt_s = 0.5 does not match .*dt_s = 0.25"):
        check_file(task, f)
    f = write(tmp_path, [[[1.0, 2.0, 3.0]] * 4])
    with pytest.raises(TrajectoryError, match=r"'trajectories\[0\]\[0\]': must be a row of 2 or 4"):
        check_file(task, f)
