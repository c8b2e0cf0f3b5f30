"""The `run` and `bench` commands on the real stages (cheap methods, one task)."""

from __future__ import annotations

import csv
import json

from typer.testing import CliRunner

from trace_forecast.cli.main import app


def test_run_writes_json_and_figures(tmp_path):
    out = tmp_path / "r"
    res = CliRunner().invoke(
        app, ["run", "T2", "--method", "ctrv", "--seed", "1", "--out", str(out)]
    )
    assert res.exit_code == 0, res.output
    assert "T2-channel-overtaking-v1" in res.output and "oracle@N" in res.output
    doc = json.loads((out / "run.json").read_text())
    assert doc["method"] == "ctrv" and doc["proposer"] == "none" and doc["seed"] == 1
    assert [u["update"] for u in doc["updates"]] == [1, 2, 3, 4, 5]
    assert len(doc["hypotheses"]) == 5
    h = doc["hypotheses"][0]
    assert len(h["trajectories"]) == len(h["feasible"]) <= doc["n_hypotheses"]
    for i in range(1, 6):
        assert (out / f"update_M{i}.png").read_bytes()[:4] == b"\x89PNG"


def test_bench_command_writes_the_csv_contract(tmp_path):
    out = tmp_path / "b"
    res = CliRunner().invoke(
        app,
        [
            "bench",
            "--tasks",
            "T2",
            "--methods",
            "cv,ctrv",
            "--runs",
            "2",
            "--workers",
            "1",
            "--out",
            str(out),
            "--no-figures",
        ],
    )
    assert res.exit_code == 0, res.output
    with open(out / "results.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 2 * 2 * 5
    assert {r["method"] for r in rows} == {"cv", "ctrv"} and {r["run"] for r in rows} == {"0", "1"}
    assert "| T2-channel-overtaking-v1 |" in (out / "table1_coverage.md").read_text()
