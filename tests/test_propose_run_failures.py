"""A failed generator in ``run`` and ``bench`` (issue 11 item 8): an update whose every call failed
is recorded as failed (no coverage, not a 0 from a working method), partial failures are counted,
and the command exits 4 at the end. Real local HTTP servers; the other stages are the fakes of
test_reasoning_fakes (with the real proposer registry), so each test takes seconds."""

from __future__ import annotations

import csv
import json
import math
from dataclasses import replace

import pytest

import vlm_servers
from test_propose_failures import cli  # noqa: F401
from test_reasoning_fakes import FakeEpisode, fake_toolkit
from trace_forecast.bench import toolkit as toolkit_mod
from trace_forecast.bench.episode import run_method_episode
from trace_forecast.bench.toolkit import _make_proposer
from trace_forecast.scenario.registry import make_scenario
from vlm_servers import Reply, anthropic_body, fault_reply, openai_body, straight

vlm_server = vlm_servers.vlm_server
fake_key = vlm_servers.fake_key


@pytest.fixture
def fast_calls(monkeypatch):
    """What ``--timeout-s 0.5 --retries 0`` sets for the bench's proposers."""
    monkeypatch.setenv("TRACE_FORECAST_VLM_TIMEOUT_S", "0.5")
    monkeypatch.setenv("TRACE_FORECAST_VLM_RETRIES", "0")


@pytest.fixture
def tk():
    return replace(fake_toolkit(), make_proposer=_make_proposer)  # real registry → real backend


def answers(provider: str = "openai"):
    """A server default answering every call with one straight trajectory from M1's estimate."""
    sc = make_scenario("T1")
    s = FakeEpisode(sc, 0).estimate(0).state
    wp = straight(s[:2], float(s[2]), float(s[3]), sc.n_steps + 1, sc.dt_s)
    text = json.dumps({"rationale": "straight on", "trajectories": [{"waypoints": wp}]})
    body = openai_body(text) if provider == "openai" else anthropic_body(text=text)
    return lambda rec: Reply(200, body)


def scripted(server, *faults: str, provider: str = "openai"):
    """The i-th request gets ``faults[i]`` ("ok" answers); later ones are answered."""
    ok = answers(provider)
    replies = [ok if f == "ok" else fault_reply(f, provider) for f in faults]
    server.default = lambda rec: (
        replies[len(server.requests) - 1] if len(server.requests) <= len(replies) else ok
    )(rec)


@pytest.mark.parametrize("provider", ["openai", "anthropic"])
def test_a_failed_update_is_recorded_as_failed(vlm_server, fake_key, fast_calls, tk, provider):
    scripted(vlm_server, "500", provider=provider)  # M1's only call fails; M2, M3 answer
    url = vlm_server.base_url if provider == "openai" else vlm_server.anthropic_base_url
    run = run_method_episode(
        "T1", "cot", 0, vlm=f"{provider}:m", base_url=url, toolkit=tk, n_updates=3
    )
    m1, m2, m3 = run.rows
    assert m1["generator_failed"] == 1 and m1["failed_calls"] == 1 and m1["calls"] == 1
    assert m1["failures"] == "backend.status=1" and "HTTP 500" in m1["generator_error"]
    assert math.isnan(m1["coverage"]) and math.isnan(m1["coverage_at_1"])
    assert math.isnan(m1["generator_valid"]) and m1["oracle_coverage"] > 0  # Γ* still scored
    for r in (m2, m3):
        assert r["generator_failed"] == 0 and r["failed_calls"] == 0 and r["failures"] == ""
        assert 0.0 <= r["coverage"] <= 1.0 and r["generator_error"] == ""


def test_once_down_the_rest_of_the_episode_is_not_tried(vlm_server, fake_key, fast_calls, tk):
    vlm_server.default = fault_reply("reset")
    run = run_method_episode(
        "T1", "cot", 0, vlm="openai:m", base_url=vlm_server.base_url, toolkit=tk
    )
    assert len(vlm_server.requests) == 3  # 3 failed calls in a row: the generator is down
    assert [r["generator_failed"] for r in run.rows] == [1] * len(run.rows) == [1] * 5
    assert [r["failed_calls"] for r in run.rows] == [1, 1, 1, 0, 0]
    assert "3 calls in a row failed" in run.rows[2]["generator_error"]
    assert run.rows[3]["generator_error"].startswith("not tried, the generator is down")
    assert all(math.isnan(r["coverage"]) for r in run.rows)


def test_partial_failures_are_counted_but_the_update_is_measured(
    vlm_server, fake_key, fast_calls, tk
):
    scripted(vlm_server, "ok", "hang")  # ToT's 2nd call of M1 times out, the rest answer
    run = run_method_episode(
        "T1", "tot", 0, vlm="openai:m", base_url=vlm_server.base_url, toolkit=tk, n_updates=1
    )
    (m1,) = run.rows
    assert m1["calls"] >= 2  # one answered, one failed
    assert m1["generator_failed"] == 0 and m1["failed_calls"] == 1
    assert m1["failures"] == "backend.timeout=1" and "--timeout-s" in m1["generator_error"]
    assert not math.isnan(m1["coverage"])


def test_model_based_methods_have_no_generator_failures(fast_calls, tk):
    (row,) = run_method_episode("T1", "cv", 0, toolkit=tk, n_updates=1).rows
    assert row["generator_failed"] == 0 and row["failed_calls"] == 0 and row["failures"] == ""


# --- the commands -------------------------------------------------------------------------------


@pytest.fixture
def fake_default_toolkit(monkeypatch, tk):
    """``run`` / ``bench`` on the command line, with the fake stages as the default toolkit."""
    monkeypatch.setitem(toolkit_mod._RESOLVED, toolkit_mod.DEFAULT_TOOLKIT, tk)


@pytest.mark.parametrize("as_json", [False, True])
def test_run_exits_4_after_writing_when_an_update_failed(
    cli,  # noqa: F811
    vlm_server,
    fake_key,
    fake_default_toolkit,
    tmp_path,
    as_json,
):
    scripted(vlm_server, "ok", "500")  # M2 fails entirely, the others answer
    code, out, err = cli(
        "run", "T1", "--method", "cot", "--vlm", "openai:m", "--base-url", vlm_server.base_url,
        "--out", tmp_path / "r", "--no-figures", "--timeout-s", "0.5", "--retries", "0",
        *(["--json"] if as_json else []),
    )  # fmt: skip
    assert code == 4, err
    (line,) = [ln for ln in err.splitlines() if ln.strip()]
    assert line.startswith("error: 1 of 5 generator updates failed: every generator call failed")
    assert "backend.status=1" in line and "HTTP 500" in line and "--retries" in line
    saved = json.loads((tmp_path / "r" / "run.json").read_text())
    flags = [u["generator_failed"] for u in saved["updates"]]
    assert flags == [0, 1, 0, 0, 0]
    assert saved["updates"][1]["coverage"] is None  # no number: not a measurement
    if as_json:
        assert json.loads(out)["updates"][1]["generator_failed"] == 1


def test_run_with_a_partial_failure_exits_0_with_a_note(
    cli,  # noqa: F811
    vlm_server,
    fake_key,
    fake_default_toolkit,
    tmp_path,
):
    scripted(vlm_server, "ok", "hang")
    code, out, err = cli(
        "run", "T1", "--method", "tot", "--vlm", "openai:m", "--base-url", vlm_server.base_url,
        "--out", tmp_path / "r", "--no-figures", "--timeout-s", "0.5", "--retries", "0",
    )  # fmt: skip
    assert code == 0, err
    assert "note: 1 generator calls failed (backend.timeout=1)" in err
    assert "M1" in out


def test_bench_exits_4_and_marks_the_failed_rows(
    cli,  # noqa: F811
    vlm_server,
    fake_key,
    fake_default_toolkit,
    tmp_path,
):
    vlm_server.default = fault_reply("empty")
    code, _, err = cli(
        "bench", "--tasks", "T1", "--methods", "cot,cv", "--runs", "1", "--workers", "1",
        "--vlm", "openai:m", "--base-url", vlm_server.base_url, "--out", tmp_path / "b",
        "--no-figures", "--timeout-s", "0.5", "--retries", "0",
    )  # fmt: skip
    assert code == 4, err
    assert "5 of 5 generator updates failed" in err and "parse.empty=3" in err  # cv: no generator
    with open(tmp_path / "b" / "results.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    cot = [r for r in rows if r["method"] == "cot"]
    cv = [r for r in rows if r["method"] == "cv"]
    assert [r["generator_failed"] for r in cot] == ["1"] * 5
    assert [r["generator_failed"] for r in cv] == ["0"] * 5
    assert all(r["coverage"] in ("", "nan") for r in cot)


def test_run_ends_at_once_on_a_refused_key(
    cli,  # noqa: F811
    vlm_server,
    fake_key,
    fake_default_toolkit,
    tmp_path,
):
    vlm_server.default = lambda rec: Reply(401, {"error": {"message": "bad key"}})
    code, _, err = cli(
        "run", "T1", "--method", "cot", "--vlm", "openai:m", "--base-url", vlm_server.base_url,
        "--out", tmp_path / "r", "--no-figures", "--retries", "3",
    )  # fmt: skip
    assert code == 4
    assert "HTTP 401, the key was refused" in err and "OPENAI_API_KEY" in err
    assert len(vlm_server.requests) == 1  # not retried, no later update tried
