"""`--transcript` records a VLM run through the CLI; `--vlm replay:FILE` repeats it without the server."""

from __future__ import annotations

import json
import os

from typer.testing import CliRunner

import vlm_servers
from trace_forecast.cli.main import app
from vlm_servers import FAKE_KEY, Reply, good_answer, openai_body

vlm_server = vlm_servers.vlm_server  # pytest fixtures, shared with the backend tests
fake_key = vlm_servers.fake_key


def test_propose_records_then_replays_without_the_server(
    vlm_server, fake_key, tmp_path, monkeypatch
):
    monkeypatch.delenv("TRACE_FORECAST_VLM_TRANSCRIPT", raising=False)
    monkeypatch.delenv("TRACE_FORECAST_VLM_CACHE", raising=False)
    vlm_server.default = lambda rec: Reply(200, openai_body(json.dumps(good_answer(k=3))))
    tr = tmp_path / "calls.jsonl"
    first = tmp_path / "first.json"
    r = CliRunner().invoke(
        app,
        [
            "propose",
            "T3",
            "--vlm",
            "openai:fake-model",
            "--base-url",
            vlm_server.base_url,
            "--k",
            "3",
            "--transcript",
            str(tr),
            "-o",
            str(first),
            "--json",
        ],
    )
    assert r.exit_code == 0, r.output
    assert len(vlm_server.requests) == 1
    lines = tr.read_text().splitlines()
    assert len(lines) == 1 and FAKE_KEY not in tr.read_text()

    again = tmp_path / "again.json"
    # --transcript travels in the command's RunContext: the environment is left as it was.
    assert "TRACE_FORECAST_VLM_TRANSCRIPT" not in os.environ
    r = CliRunner().invoke(
        app, ["propose", "T3", "--vlm", f"replay:{tr}", "--k", "3", "-o", str(again), "--json"]
    )
    assert r.exit_code == 0, r.output
    assert len(vlm_server.requests) == 1  # the server was not asked again
    a, b = json.loads(first.read_text()), json.loads(again.read_text())
    assert a["trajectories"] == b["trajectories"] and len(a["trajectories"]) == 3
