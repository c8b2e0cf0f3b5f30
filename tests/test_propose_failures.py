"""A failed VLM must not look like success (issue 11 item 8): every fault of a real local server,
for both backends, at the backend (drop codes, messages, attempts, time) and at ``propose``
(exit code 4 and the one-line message)."""

from __future__ import annotations

import json
import math
import sys
import time

import pytest

import vlm_servers
from trace_forecast.errors import EXIT_CODES, BackendError, GeneratorFailed, InputError
from trace_forecast.propose import make_proposer
from trace_forecast.propose.retry import RetryPolicy
from trace_forecast.propose.transcript import read_transcript
from vlm_servers import Reply, anthropic_body, fault_reply, good_answer, make_request, openai_body

vlm_server = vlm_servers.vlm_server
fake_key = vlm_servers.fake_key

PROVIDERS = ("openai", "anthropic")
TIMEOUT_S = 0.5

# fault → (drop code, words the message must hold: what failed and how to fix it)
EXPECT = {
    "500": ("backend.status", ("HTTP 500", "attempts", "--retries")),
    "reset": ("backend.connection", ("connection failed or reset", "--base-url")),
    "hang": ("backend.timeout", ("timeout", f"within {TIMEOUT_S:g} s", "--timeout-s")),
    "empty": ("parse.empty", ("empty", "model is loaded")),
    "null": ("parse.empty", ("empty", "model is loaded")),
    "whitespace": ("parse.empty", ("empty", "model is loaded")),
    "garbage": ("backend.invalid", ("not a", "API response", "--base-url")),
    "huge": ("backend.invalid", ("10,000,018 characters", "output token limit")),
}


def url_of(server, provider: str) -> str:
    return server.base_url if provider == "openai" else server.anthropic_base_url


def proposer(server, provider: str, **kw):
    kw.setdefault("timeout_s", TIMEOUT_S)
    kw.setdefault("max_retries", 1)
    kw.setdefault("retry_base_delay_s", 0.01)
    kw.setdefault("image", False)  # the image is not what these tests are about; saves time
    return make_proposer(f"{provider}:m", base_url=url_of(server, provider), **kw)


def ok_reply(provider: str) -> Reply:
    text = json.dumps(good_answer(k=3))
    return Reply(200, openai_body(text) if provider == "openai" else anthropic_body(text=text))


@pytest.mark.parametrize("provider", PROVIDERS)
@pytest.mark.parametrize("fault", list(EXPECT))
def test_a_failed_call_is_counted_and_explained(vlm_server, fake_key, tmp_path, provider, fault):
    vlm_server.default = fault_reply(fault, provider)
    p = proposer(vlm_server, provider, transcript=tmp_path / "t.jsonl", cache_dir=tmp_path / "c")
    prop = p.propose(make_request(k=3))
    code, words = EXPECT[fault]
    assert len(prop.trajectories) == 0
    assert set(prop.dropped) == {code}
    assert prop.usage.calls == 1
    f = p.last_failure
    assert f is not None and f.code == code
    port = vlm_server.httpd.server_address[1]
    assert f.message.startswith(f"{provider}:m at http://127.0.0.1:{port}")
    for w in words:
        assert w in f.message, (w, f.message)
    assert "\n" not in f.message
    # Retried once (max_retries=1) unless retrying cannot help (an answer came back).
    answered = fault in ("empty", "null", "whitespace", "garbage", "huge")
    assert len(vlm_server.requests) == (1 if answered else 2)
    # Nothing is cached from a failed call: a rerun must ask again.
    assert not list((tmp_path / "c").rglob("*.json"))
    (line,) = read_transcript(tmp_path / "t.jsonl")
    assert (line.get("error") is None) == (code == "parse.empty")


@pytest.mark.parametrize("provider", PROVIDERS)
def test_a_hang_costs_at_most_timeout_times_two_plus_backoff(vlm_server, fake_key, provider):
    vlm_server.default = fault_reply("hang", provider)
    p = proposer(vlm_server, provider, max_retries=4)  # 4 retries, but a timeout gets one
    t = time.perf_counter()
    prop = p.propose(make_request(k=2))
    took = time.perf_counter() - t
    assert prop.dropped == {"backend.timeout": 2}
    assert len(vlm_server.requests) == 2
    worst = RetryPolicy(max_retries=4, base_delay_s=0.01).worst_case_s(TIMEOUT_S)
    assert worst == pytest.approx(2 * TIMEOUT_S + 0.01)
    assert 2 * TIMEOUT_S <= took < worst + 1.0  # slack for a busy machine
    assert f"costs up to {worst:g} s" in p.last_failure.message
    assert "on 2 attempts" in p.last_failure.message


@pytest.mark.parametrize("provider", PROVIDERS)
def test_retries_zero_means_one_attempt(vlm_server, fake_key, provider):
    vlm_server.default = fault_reply("500", provider)
    prop = proposer(vlm_server, provider, max_retries=0).propose(make_request(k=2))
    assert prop.dropped == {"backend.status": 2}
    assert len(vlm_server.requests) == 1


@pytest.mark.parametrize("provider", PROVIDERS)
def test_three_failed_calls_in_a_row_raise_generator_failed(vlm_server, fake_key, provider):
    # failure, success (resets the count), then three failures: the third raises.
    fail = fault_reply("empty", provider)
    replies = [fail, lambda rec: ok_reply(provider), fail, fail, fail]
    vlm_server.default = lambda rec: replies[len(vlm_server.requests) - 1](rec)
    p = proposer(vlm_server, provider)
    req = make_request(k=3)
    assert p.propose(req).dropped == {"parse.empty": 1}
    assert len(p.propose(req).trajectories) == 3
    assert p.propose(req).dropped == {"parse.empty": 1}
    assert p.propose(req).dropped == {"parse.empty": 1}
    with pytest.raises(GeneratorFailed, match="3 calls in a row failed") as e:
        p.propose(req)
    assert e.value.exit_code == 4 and "empty" in str(e.value)


def test_a_refused_key_is_a_configuration_error_at_once(vlm_server, fake_key):
    vlm_server.default = lambda rec: Reply(401, {"error": {"message": "invalid api key"}})
    with pytest.raises(BackendError, match=r"401, the key was refused.*OPENAI_API_KEY") as e:
        proposer(vlm_server, "openai", max_retries=3).propose(make_request())
    assert not isinstance(e.value, GeneratorFailed) and e.value.exit_code == 4
    assert len(vlm_server.requests) == 1


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"timeout_s": math.nan}, "timeout_s"),
        ({"timeout_s": math.inf}, "timeout_s"),
        ({"timeout_s": 0}, "timeout_s"),
        ({"timeout_s": -1.0}, "timeout_s"),
        ({"timeout_s": "soon"}, "timeout_s"),
        ({"max_retries": -1}, "max_retries"),
        ({"max_retries": 11}, "max_retries"),
        ({"max_retries": 1.5}, "max_retries"),
        ({"max_retries": True}, "max_retries"),
    ],
)
def test_call_limits_are_validated(kw, match):
    with pytest.raises(InputError, match=match) as e:
        make_proposer("openai:m", base_url="http://127.0.0.1:9/v1", **kw)
    assert e.value.exit_code == 3


def test_call_limits_from_the_environment_are_validated(monkeypatch):
    monkeypatch.setenv("TRACE_FORECAST_VLM_TIMEOUT_S", "2.5")
    monkeypatch.setenv("TRACE_FORECAST_VLM_RETRIES", "0")
    p = make_proposer("openai:m", base_url="http://127.0.0.1:9/v1")
    assert p.timeout_s == 2.5 and p.retry.max_retries == 0
    # An argument wins over the environment.
    assert make_proposer("openai:m", base_url="http://x/v1", timeout_s=7).timeout_s == 7
    monkeypatch.setenv("TRACE_FORECAST_VLM_TIMEOUT_S", "nan")
    with pytest.raises(InputError, match=r"\$TRACE_FORECAST_VLM_TIMEOUT_S"):
        make_proposer("openai:m", base_url="http://127.0.0.1:9/v1")


# --- the command line ---------------------------------------------------------------------------


@pytest.fixture
def cli(monkeypatch, capsys):
    """Run ``trace-forecast ARGS`` in this process through ``main()``: (exit code, out, err).

    The commands set ``TRACE_FORECAST_VLM_*`` in the environment for their workers; setting them
    here first makes monkeypatch restore them afterwards.
    """
    from trace_forecast.cli.main import main

    for v in ("TRANSCRIPT", "CACHE", "TIMEOUT_S", "RETRIES"):
        monkeypatch.setenv(f"TRACE_FORECAST_VLM_{v}", "")

    def run(*args: str) -> tuple[int, str, str]:
        monkeypatch.setattr(sys, "argv", ["trace-forecast", *map(str, args)])
        capsys.readouterr()
        with pytest.raises(SystemExit) as e:
            main()
        out, err = capsys.readouterr()
        code = e.value.code if isinstance(e.value.code, int) else (0 if e.value.code is None else 1)
        return code, out, err

    return run


@pytest.mark.parametrize("provider", PROVIDERS)
@pytest.mark.parametrize("fault", ["500", "reset", "hang", "empty", "null", "garbage", "huge"])
def test_propose_exits_4_with_one_line(cli, vlm_server, fake_key, tmp_path, provider, fault):
    vlm_server.default = fault_reply(fault, provider)
    out = tmp_path / "p.json"
    code, stdout, err = cli(
        "propose", "T3", "--vlm", f"{provider}:m", "--base-url", url_of(vlm_server, provider),
        "--k", "2", "-o", out, "--timeout-s", TIMEOUT_S, "--retries", "1",
    )  # fmt: skip
    assert code == 4 == GeneratorFailed.exit_code and "generator failed" in EXIT_CODES[4]
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    port = vlm_server.httpd.server_address[1]
    assert f"{provider}:m at http://127.0.0.1:{port}" in lines[0]
    for w in EXPECT[fault][1]:
        assert w in lines[0], (w, lines[0])
    assert "accepted" not in stdout and not out.exists()  # nothing that looks like a result


def test_propose_exits_4_when_nothing_usable_came_back(cli, vlm_server, fake_key, tmp_path):
    vlm_server.default = lambda rec: Reply(200, openai_body("I cannot help with that {sorry}"))
    code, _, err = cli(
        "propose", "T3", "--vlm", "openai:m", "--base-url", vlm_server.base_url, "-o",
        tmp_path / "p.json",
    )  # fmt: skip
    assert code == 4
    assert "no usable trajectory" in err and "parse.malformed=1" in err and "--transcript" in err


def test_propose_partial_answer_exits_0_and_reports_drops(cli, vlm_server, fake_key, tmp_path):
    a = good_answer(k=3)
    a["trajectories"][1]["waypoints"][5] = [1e6, 1e6]  # off the map: dropped, counted
    vlm_server.default = lambda rec: Reply(200, openai_body(json.dumps(a)))
    out = tmp_path / "p.json"
    args = ["propose", "T3", "--vlm", "openai:m", "--base-url", vlm_server.base_url, "--k", "3"]
    code, stdout, _ = cli(*args, "-o", out)
    assert code == 0
    assert "accepted" in stdout and "dropped from the answer: parse.offmap=1" in stdout
    assert json.loads(out.read_text())["dropped"] == {"parse.offmap": 1}


@pytest.mark.parametrize("cmd", ["propose", "run", "bench"])
@pytest.mark.parametrize(
    ("opt", "value", "match"),
    [("--timeout-s", "nan", "--timeout-s"), ("--timeout-s", "0", "--timeout-s"),
     ("--retries", "-1", "--retries"), ("--retries", "11", "--retries")],
)  # fmt: skip
def test_bad_call_limits_exit_3_before_anything_runs(cli, tmp_path, cmd, opt, value, match):
    task = ["T3"] if cmd != "bench" else ["--tasks", "T3", "--runs", "1"]
    code, _, err = cli(cmd, *task, "--out", tmp_path / "o", opt, value)
    assert code == 3, err
    assert match in err and "must be" in err
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize(
    "text",
    [
        "\x00garbage{[" * 1_000_000,  # 10 MB; each failed decode used to rescan from the start
        "[" * 200_000,  # deeper than Python's stack: RecursionError used to escape the parser
        '{"a": ' * 100_000,
        '{"trajectories": [' + "[1, " * 500_000,
        "```json\n{x}\n```" * 10_000,  # many fences
    ],
    ids=["garbage", "brackets", "braces", "numbers", "fences"],
)
def test_hostile_answer_text_is_parsed_quickly_and_never_raises(text):
    from trace_forecast.propose.parse import parse_for_request

    t = time.perf_counter()
    parsed = parse_for_request(text, make_request(k=3))
    # A hang guard, not a performance claim: before the bounds this took hours (garbage) or
    # raised RecursionError (brackets).
    assert time.perf_counter() - t < 20.0
    assert len(parsed.trajectories) == 0
    assert set(parsed.dropped) <= {"parse.malformed", "parse.truncated"} and parsed.dropped
