"""Keys never reach a file or the terminal (issue 11 item 8): a local server that echoes the key it
got, in an error body and inside a 200 answer, for both backends; and the redaction function."""

from __future__ import annotations

import logging
import os
from pathlib import Path

import pytest

import vlm_servers
from test_propose_failures import PROVIDERS, cli, url_of  # noqa: F401
from trace_forecast.propose import make_proposer
from trace_forecast.propose.redact import REDACTED, redact, redact_obj, register_secret
from vlm_servers import FAKE_KEY, Reply, echo_key_reply, make_request, sent_key

vlm_server = vlm_servers.vlm_server
fake_key = vlm_servers.fake_key


def files_holding(root: Path, secret: str) -> list[str]:
    """Every file under ``root`` whose bytes contain ``secret``."""
    return [str(p) for p in root.rglob("*") if p.is_file() and secret.encode() in p.read_bytes()]


@pytest.mark.parametrize("provider", PROVIDERS)
@pytest.mark.parametrize("status", [200, 500, 401])
def test_an_echoed_key_is_in_no_file_and_not_printed(
    cli,  # noqa: F811
    vlm_server,
    fake_key,
    tmp_path,
    caplog,
    provider,
    status,
):
    vlm_server.default = echo_key_reply(provider, status)
    caplog.set_level(logging.DEBUG)
    code, out, err = cli(
        "propose", "T3", "--vlm", f"{provider}:m", "--base-url", url_of(vlm_server, provider),
        "--k", "3", "-o", tmp_path / "out" / "p.json", "--transcript", tmp_path / "out" / "t.jsonl",
        "--vlm-cache", tmp_path / "out" / "cache", "--timeout-s", "5", "--retries", "0",
    )  # fmt: skip
    # The server really got the key and sent it back: the test is not vacuous.
    assert vlm_server.requests and sent_key(vlm_server.requests[0]) == FAKE_KEY
    assert code == (0 if status == 200 else 4), err
    assert FAKE_KEY not in out and FAKE_KEY not in err
    assert FAKE_KEY not in caplog.text
    assert files_holding(tmp_path, FAKE_KEY) == []
    transcript = (tmp_path / "out" / "t.jsonl").read_text()
    assert REDACTED in transcript  # the echo was recorded, redacted
    if status == 200:
        saved = (tmp_path / "out" / "p.json").read_text()
        assert "your key is [REDACTED]" in saved  # the rationale is kept, the key is not
        assert list((tmp_path / "out" / "cache").rglob("*.json"))  # the answer was cached
    else:
        assert REDACTED in err  # the server's message is shown, without the key


def test_a_custom_key_variable_is_redacted_too(vlm_server, monkeypatch, tmp_path):
    key = "local-secret-9f8e7d6c5b4a"  # not sk-shaped: only the variable name marks it
    monkeypatch.setenv("MY_VLM_KEY", key)
    vlm_server.default = echo_key_reply("openai", 200)
    p = make_proposer(
        "openai:m",
        base_url=vlm_server.base_url,
        api_key_env="MY_VLM_KEY",
        transcript=tmp_path / "t.jsonl",
        image=False,
    )
    prop = p.propose(make_request(k=3))
    assert sent_key(vlm_server.requests[0]) == key
    assert key not in prop.rationale and REDACTED in prop.rationale
    assert files_holding(tmp_path, key) == []


@pytest.mark.parametrize(
    "text",
    [
        "Incorrect API key provided: sk-proj-AbCdEf0123456789xyz.",
        "anthropic said: x-api-key: sk-ant-api03-abcdefghijkl header rejected",
        '{"headers": {"Authorization": "Bearer tok_0123456789abcdef"}}',
        "{'authorization': 'Basic dXNlcjpwYXNzd29yZA=='}",
        "GET http://user:hunter2hunter2@proxy.local:8080/v1?api_key=abc123def456&x=1",
    ],
)
def test_redact_patterns(text):
    out = redact(text)
    assert REDACTED in out
    for secret in (
        "sk-proj-AbCdEf0123456789xyz",
        "sk-ant-api03-abcdefghijkl",
        "tok_0123456789abcdef",
        "dXNlcjpwYXNzd29yZA==",
        "hunter2hunter2",
        "abc123def456",
    ):
        assert secret not in out


def test_redact_keeps_ordinary_text_and_numbers(monkeypatch):
    monkeypatch.setenv("OPENAI_API_KEY", "abc")  # too short to be told from text: left alone
    text = '{"rationale": "task-ahead keeps course", "waypoints": [[262.0, 155.0]], "abc": 1}'
    assert redact(text) == text


def test_redact_reads_keys_set_after_start_and_registered_values(monkeypatch):
    monkeypatch.setenv("ANTHROPIC_API_KEY", "late-key-0000111122223333")
    assert redact("echo late-key-0000111122223333!") == f"echo {REDACTED}!"
    register_secret("registered-secret-value")
    assert redact_obj({"a": ["registered-secret-value", 1.5]}) == {"a": [REDACTED, 1.5]}
    assert os.environ["ANTHROPIC_API_KEY"] == "late-key-0000111122223333"  # not mutated


def test_every_sink_redacts_on_its_own(fake_key, tmp_path, capsys):
    """The sinks redact even what did not pass through the backend (defence in depth)."""
    from trace_forecast.cli.main import print_error
    from trace_forecast.propose.cache import CachedAnswer, ResponseCache
    from trace_forecast.propose.transcript import Transcript

    Transcript(tmp_path / "t.jsonl").write({"response_text": f"got {FAKE_KEY}", FAKE_KEY: 1})
    ResponseCache(tmp_path / "c").put(
        "ab" * 32, CachedAnswer(f"a {FAKE_KEY}", 1, 2), {"m": FAKE_KEY}
    )
    print_error(f"server said: Authorization: Bearer {FAKE_KEY}")
    out, err = capsys.readouterr()
    assert files_holding(tmp_path, FAKE_KEY) == [] and FAKE_KEY not in out + err
    assert REDACTED in (tmp_path / "t.jsonl").read_text() and REDACTED in err
    cached = ResponseCache(tmp_path / "c").get("ab" * 32)
    assert cached.text == f"a {REDACTED}" and cached.output_tokens == 2


def test_a_key_cut_by_the_message_limit_leaves_no_half_behind(vlm_server, monkeypatch, tmp_path):
    key = "local-secret-" + "9f8e7d6c5b4a3210" * 2  # 45 characters, not sk-shaped
    monkeypatch.setenv("MY_VLM_KEY", key)
    pad = "x" * 280  # the 300-character message cut falls inside the key
    vlm_server.default = lambda rec: Reply(500, {"error": {"message": pad + sent_key(rec)}})
    p = make_proposer(
        "openai:m",
        base_url=vlm_server.base_url,
        api_key_env="MY_VLM_KEY",
        transcript=tmp_path / "t.jsonl",
        max_retries=0,
        image=False,
    )
    p.propose(make_request(k=2))
    assert sent_key(vlm_server.requests[0]) == key
    assert key[:16] not in p.last_failure.message
    assert files_holding(tmp_path, key[:16]) == []
