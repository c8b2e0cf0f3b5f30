"""`trace-forecast propose TASK --vlm offline`: out of the box, JSON in the FILE format + extras."""

from __future__ import annotations

import json

from typer.testing import CliRunner

from trace_forecast.cli.main import app


def test_propose_t3_offline_writes_json_and_picture(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    res = CliRunner().invoke(app, ["propose", "T3", "--vlm", "offline", "--k", "5", "--seed", "2"])
    assert res.exit_code == 0, res.output
    out = tmp_path / "propose-T3.json"  # the default output name
    data = json.loads(out.read_text())
    assert data["proposer"] == "offline"
    assert data["dt_s"] == 2.0 and isinstance(data["t0_s"], float)
    assert len(data["trajectories"]) == 5
    assert all(len(t) == 31 and all(len(row) == 4 for row in t) for t in data["trajectories"])
    assert len(data["verdicts"]) == 5
    assert set(data["verdicts"][0]) == {"feasible", "reasons", "first_violation_step"}
    assert data["usage"]["calls"] == 1 and data["usage"]["tokens"] == 0
    assert "Proposed" in data["rationale"]
    try:
        import trace_forecast.viz.render  # noqa: F401
    except ImportError:
        return
    png = tmp_path / "propose-T3.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_propose_json_output_and_update_range(tmp_path):
    out = tmp_path / "p.json"
    res = CliRunner().invoke(
        app, ["propose", "T4", "--k", "3", "--update", "2", "-o", str(out), "--json"]
    )
    assert res.exit_code == 0, res.output
    printed = json.loads(res.output)
    assert printed["update"] == 2 and len(printed["verdicts"]) == 3
    assert json.loads(out.read_text())["trajectories"]
    bad = CliRunner().invoke(app, ["propose", "T4", "--update", "9", "-o", str(out)])
    assert bad.exit_code != 0
    assert "out of range" in str(bad.exception) + bad.output
