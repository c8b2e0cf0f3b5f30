"""The bench runner over fake stages: resume after a kill, exactly-once, CSV and tables, executors."""

from __future__ import annotations

import csv
import os
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest

from test_reasoning_fakes import FAKE_TOOLKIT
from trace_forecast.bench.report import table1, table2
from trace_forecast.bench.runner import BenchConfig, pending, run_bench
from trace_forecast.bench.store import ResultStore
from trace_forecast.scenario.registry import resolve_id

HERE = Path(__file__).parent


def cfg(tmp_path, **kw):
    base = dict(
        tasks=("T1", "T4"),
        methods=("cot", "trace", "cv"),
        runs=2,
        out=str(tmp_path),
        workers=1,
        toolkit=FAKE_TOOLKIT,
        figures=False,
    )
    base.update(kw)
    return BenchConfig(**base)


def keys_in_store(path):
    con = sqlite3.connect(path)
    got = con.execute("SELECT task, method, proposer, run FROM runs").fetchall()
    con.close()
    return got


def test_killed_bench_resumes_and_stores_every_run_once(tmp_path):
    c = cfg(tmp_path)
    with pytest.raises(KeyboardInterrupt):
        run_bench(c, stop_after=4, progress=False)
    store = ResultStore(tmp_path / "results.sqlite")
    n = store.count()
    assert 4 <= n < 12  # checked when a (task, run) job of 3 methods returns
    assert len(pending(c, store)) == 2 * 3 * 2 - n
    run_bench(c, progress=False)
    got = keys_in_store(tmp_path / "results.sqlite")
    assert len(got) == len(set(got)) == 12
    # Stored under the canonical ids (T1 → T1-head-on-v1: one task, one key).
    assert {(t, m, r) for t, m, _, r in got} == {
        (resolve_id(t), m, r) for t in c.tasks for m in c.methods for r in range(c.runs)
    }
    assert {p for _, m, p, _ in got if m == "cv"} == {"none"}
    with open(tmp_path / "results.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 12 * 5  # five updates each
    for col in (
        "task",
        "method",
        "proposer",
        "run",
        "update",
        "coverage",
        "oracle_coverage",
        "invalid_fraction",
        "generator_valid",
        "hit",
        "min_ade_m",
        "min_fde_m",
        "calls",
        "tokens",
        "seconds",
    ):
        assert col in rows[0]
    for r in rows:
        assert 0.0 <= float(r["coverage"]) <= 1.0 and 0.0 <= float(r["oracle_coverage"]) <= 1.0
        assert int(r["calls"]) <= 12
    # A third start has nothing to do and stores nothing twice.
    t = time.perf_counter()
    run_bench(c, progress=False, report=False)
    assert time.perf_counter() - t < 5 and ResultStore(tmp_path / "results.sqlite").count() == 12


def test_bench_killed_by_a_signal_resumes(tmp_path):
    """A real kill: a bench in a subprocess is SIGKILLed once some runs are stored."""
    code = (
        f"import sys; sys.path.insert(0, {str(HERE)!r})\n"
        "from trace_forecast.bench.runner import BenchConfig, run_bench\n"
        "run_bench(BenchConfig(tasks=('T1',), methods=('cot','tot','cv'), runs=2, "
        f"out={str(tmp_path)!r}, workers=1, toolkit={FAKE_TOOLKIT!r}, figures=False), "
        "progress=False)\n"
    )
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(HERE), os.environ.get("PYTHONPATH", "")]),
    }
    proc = subprocess.Popen([sys.executable, "-c", code], env=env)
    db = tmp_path / "results.sqlite"
    deadline = time.time() + 60
    while time.time() < deadline:
        if db.exists() and ResultStore(db).count() >= 2:
            break
        time.sleep(0.05)
    proc.kill()
    proc.wait()
    n_before = ResultStore(db).count()
    assert 2 <= n_before < 6, "the bench finished before it could be killed"
    c = BenchConfig(
        tasks=("T1",),
        methods=("cot", "tot", "cv"),
        runs=2,
        out=str(tmp_path),
        workers=1,
        toolkit=FAKE_TOOLKIT,
        figures=False,
    )
    run_bench(c, progress=False, report=False)
    got = keys_in_store(db)
    assert len(got) == len(set(got)) == 6


def test_process_pool_gives_the_same_numbers_as_inline(tmp_path):
    a = cfg(tmp_path / "a", tasks=("T1",), methods=("tot", "uniform"), runs=1)
    b = cfg(tmp_path / "b", tasks=("T1",), methods=("tot", "uniform"), runs=1, workers=2)
    run_bench(a, progress=False)
    run_bench(b, progress=False)
    ra = ResultStore(tmp_path / "a" / "results.sqlite").rows()
    rb = ResultStore(tmp_path / "b" / "results.sqlite").rows()
    strip = ("seconds", "own_seconds", "gt_seconds")
    assert [{k: v for k, v in r.items() if k not in strip} for r in ra] == [
        {k: v for k, v in r.items() if k not in strip} for r in rb
    ]


def test_ray_executor_on_a_local_instance(tmp_path):
    pytest.importorskip("ray")
    c = cfg(tmp_path, tasks=("T1",), methods=("cot", "cv"), runs=1, executor="ray", workers=2)
    os.environ["PYTHONPATH"] = os.pathsep.join([str(HERE), os.environ.get("PYTHONPATH", "")])
    run_bench(c, progress=False)
    assert len(keys_in_store(tmp_path / "results.sqlite")) == 2


def _row(task, method, run, update, cov, inv, orc=0.5):
    return dict(
        task=task,
        method=method,
        proposer="x",
        run=run,
        update=update,
        coverage=cov,
        oracle_coverage=orc,
        coverage_over_oracle=cov / orc,
        invalid_fraction=inv,
        generator_valid=1,
    )


def test_tables_are_mean_and_sample_std():
    rows = [
        _row("T1", "trace", 0, 1, 0.2, 0.5),
        _row("T1", "trace", 1, 1, 0.4, 0.3),
        _row("T1", "cot", 0, 1, 0.01, 0.0),
    ]
    t1 = table1(rows, ("cot", "trace"))
    # mean 30 %, sample std of (20, 40) = 14.1 %; ratio mean (0.4, 0.8) = 60 %
    assert "30.0 ± 14.1 (60%)" in t1 and "1.0 ± 0.0" in t1
    assert t1.splitlines()[0] == "| task | cot | trace | oracle@N |"
    t2 = table2(rows, "trace")
    assert "| M1 | 40.0 ± 14.1 |" in t2


def test_bench_writes_figures(tmp_path):
    pytest.importorskip("matplotlib")
    c = cfg(tmp_path, tasks=("T2", "T5"), methods=("cot", "trace"), runs=1, figures=True)
    run_bench(c, progress=False)
    for name in (
        "fig3_generator_valid.png",
        "fig4_qualitative.png",
        "table1_coverage.md",
        "table2_invalid.md",
    ):
        assert (tmp_path / name).stat().st_size > 0
    assert "Proposer: `offline`" in (tmp_path / "table1_coverage.md").read_text()


def test_claims_state_what_the_numbers_say():
    from trace_forecast.bench.report import claims

    rows = [
        _row("T1", "trace", 0, 1, 0.48, 0.4, orc=0.5),
        _row("T1", "trace", 0, 5, 0.46, 0.1, orc=0.5),
        _row("T1", "tot", 0, 1, 0.2, 0.0),
        _row("T1", "cot", 0, 1, 0.6, 0.0),
    ]
    rows[1]["generator_valid"] = 3
    text = claims(rows)
    assert "NOT above all" in text  # CoT's 60 % beats TRACE's 47 %
    assert "coverage/oracle 0.94 (≥ 0.9)" in text
    assert "40.0% → 10.0% (falling)" in text and "1.0 → 3.0 (rising)" in text


def test_table2_lists_every_generator_method_trace_first(tmp_path):
    c = cfg(tmp_path, tasks=("T1",), methods=("cot", "trace", "cv"), runs=1)
    run_bench(c, progress=False)
    text = (tmp_path / "table2_invalid.md").read_text()
    assert text.index("**trace**") < text.index("**cot**") and "**cv**" not in text
    assert "| M1 |" in text and "| M5 |" in text


def test_runs_of_another_critic_checkpoint_are_other_runs(tmp_path, monkeypatch):
    """The critic's weights are part of a TRACE run's identity: a bench with other weights
    reruns TRACE (and only TRACE) and reports only its own rows; nothing is mixed."""
    from trace_forecast.bench import plan as planmod

    c = BenchConfig(tasks=("T1",), methods=("trace", "cv"), runs=1, out=str(tmp_path))
    sha = planmod.shipped_critic_sha()
    assert sha is not None and len(sha) == 64
    store = ResultStore(tmp_path / "results.sqlite")
    first = planmod.make_plan(c)
    assert first.identities[("T1-head-on-v1", "trace")]["critic_weights_sha256"] == sha
    for k in first.keys:
        row = {"task": k.task, "method": k.method, "proposer": k.proposer, "run": 0, "update": 1}
        store.add(k.task, k.method, k.proposer, k.run, [row], k.variant)
    assert pending(c, store, first) == []
    monkeypatch.setattr(planmod, "shipped_critic_sha", lambda: "0" * 64)
    second = planmod.make_plan(c)
    assert [k.method for k in pending(c, store, second)] == ["trace"]
    assert [r["method"] for r in store.rows(second.keys)] == ["cv"]
