"""`trace-forecast groundtruth`: the JSON contract and the -o FILE format."""

from __future__ import annotations

import json

import numpy as np
from typer.testing import CliRunner

from trace_forecast.cli.main import app
from trace_forecast.world.model import WorldModel


def test_groundtruth_json_and_file(tmp_path, monkeypatch):
    monkeypatch.setenv("TRACE_FORECAST_CACHE", str(tmp_path / "cache"))
    out = tmp_path / "gt.json"
    r = CliRunner().invoke(
        app, ["groundtruth", "T4", "--update", "1", "--seed", "0", "--json", "-o", str(out)]
    )
    assert r.exit_code == 0, r.output
    res = json.loads(r.stdout)
    assert {"size", "epsilon_m", "seconds"} <= set(res) and res["size"] > 0 and not res["cached"]
    doc = json.loads(out.read_text())
    traj = np.asarray(doc["trajectories"])
    assert traj.shape[0] == res["size"] and doc["dt_s"] == 0.25 and doc["t0_s"] == res["t0_s"]
    # The written file is what `trace-forecast check` reads: every member passes the world model.
    from trace_forecast import make_scenario

    assert WorldModel(make_scenario("T4")).check(traj, doc["t0_s"]).feasible.all()
    again = json.loads(CliRunner().invoke(app, ["groundtruth", "T4", "-u", "1", "--json"]).stdout)
    assert again["cached"] and again["size"] == res["size"]


def test_groundtruth_bad_update_is_a_clear_error():
    r = CliRunner().invoke(app, ["groundtruth", "T4", "--update", "7", "--json"])
    assert r.exit_code != 0
    assert "out of range" in str(r.exception)
