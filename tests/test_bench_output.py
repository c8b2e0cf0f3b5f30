"""Issue 11 (item 10): wide tables are never cut; ``critic train --json`` keeps stdout pure JSON
and reports progress on stderr (plain lines where stderr is not a terminal)."""

from __future__ import annotations

import json

from typer.testing import CliRunner

from trace_forecast.cli.main import app


def _summary():
    row = dict(
        update=1,
        coverage=0.123456,
        oracle_coverage=0.987654,
        coverage_over_oracle=0.125,
        invalid_fraction=0.5,
        generator_valid=123456,
        hit=1,
        min_ade_m=12345.6,
        min_fde_m=23456.7,
        calls=12,
        tokens=9876543210,
        own_seconds=123.456,
        gt_size=1234567,
    )
    return dict(
        task="T5-a-very-long-scenario-id-for-a-very-wide-title-v12",
        method="trace-nocritic",
        proposer="openai:some-very-long-model-name-2026-12-16",
        seed=123456,
        updates=[row, {**row, "update": 2, "min_ade_m": None}],
        figures=False,
    )


def test_run_summary_table_is_whole_on_an_80_column_pipe(tmp_path, monkeypatch, capsys):
    from trace_forecast.cli.run_cmds import _print_summary

    monkeypatch.setenv("COLUMNS", "80")
    _print_summary(_summary(), tmp_path)
    out = capsys.readouterr().out
    assert "…" not in out
    lines = out.splitlines()
    head = next(ln for ln in lines if "oracle@N" in ln)
    for col in (
        "cov",
        "oracle@N",
        "invalid",
        "gen ok",
        "ADE m",
        "FDE m",
        "tokens",
        "own ms",
        "|Γ*|",
    ):
        assert col in head
    row = next(ln for ln in lines if ln.strip().startswith("M1"))
    for cell in (
        "12.3%",
        "98.8%",
        "123456",
        "12345.6",
        "23456.7",
        "9876543210",
        "123456",
        "1234567",
    ):
        assert cell in row, (cell, row)
    assert max(len(ln) for ln in lines) > 80  # wider than the pipe: printed whole, not folded


def test_print_wide_keeps_a_narrow_table_at_the_console_width(monkeypatch, capsys):
    from rich.table import Table

    from trace_forecast.cli.console import print_wide

    monkeypatch.setenv("COLUMNS", "80")
    t = Table("a", "b")
    t.add_row("1", "2")
    print_wide(t)
    assert max(len(ln) for ln in capsys.readouterr().out.splitlines()) <= 80


def test_critic_train_json_keeps_stdout_pure_and_reports_progress_on_stderr(monkeypatch):
    import trace_forecast.critic.train as train

    def fake_train(*, steps, out_dir, progress, **_):
        bar = train._progress(progress, steps, 0)
        print("a stray print during training")
        for _ in range(steps):
            bar[0].update(bar[1], advance=1, description="loss +0.100")
        bar[0].stop()
        return {"out_dir": str(out_dir), "seconds": 1.0, "device": "cpu", "history": []}

    monkeypatch.setattr(train, "train_critic", fake_train)
    res = CliRunner().invoke(app, ["critic", "train", "--steps", "40", "--json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)  # nothing but the summary on stdout
    assert doc["steps"] == 40 and doc["final_loss"] is None  # no history: null, not NaN
    err = res.stderr
    assert "building the training data" in err and "a stray print during training" in err
    steps = [ln for ln in err.splitlines() if ln.startswith("training step ")]
    assert 2 <= len(steps) <= 21 and steps[-1].startswith("training step 40/40")


def test_critic_options_are_checked_first():
    res = CliRunner().invoke(app, ["critic", "train", "--seed", "-1", "--json"])
    assert res.exit_code != 0 and "--seed must be at least 0, got -1" in str(res.exception)
