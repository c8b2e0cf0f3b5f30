"""Issue 11 (item 4): a killed bench leaves no worker behind and loses or doubles no row; one
bench per store (a second fails at once naming the first's pid); exit codes of bad options."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import psutil
import pytest

from test_reasoning_fakes import fake_ground_truth, fake_toolkit
from trace_forecast.bench.procs import LOCK_NAME, StoreLock
from trace_forecast.bench.runner import BenchConfig, run_bench
from trace_forecast.bench.store import ResultStore
from trace_forecast.errors import StoreLocked

HERE = Path(__file__).parent
SLOW_TOOLKIT = "test_bench_kill:slow_toolkit"
GT_SLEEP_S = 0.4  # [s] per update: a (task, run) job of 3 updates takes ≥ 1.2 s


def slow_toolkit():
    """The fakes, with a Γ* that takes a while (so a bench can be killed in the middle)."""

    def gt(sc, estimate, cache_dir=None):
        time.sleep(GT_SLEEP_S)
        return fake_ground_truth(sc, estimate, cache_dir)

    return replace(fake_toolkit(), ground_truth=gt)


def _cfg(out, **kw):
    base = dict(
        tasks=("T1",),
        methods=("cot", "cv"),
        runs=6,
        out=str(out),
        workers=2,
        toolkit=SLOW_TOOLKIT,
        figures=False,
        updates=3,
    )
    base.update(kw)
    return BenchConfig(**base)


def _env():
    return {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(HERE), os.environ.get("PYTHONPATH", "")]),
    }


def _warm():
    """Import every stage once in this process, so forked workers start at once (on a busy
    2-core machine their own imports take seconds)."""
    from trace_forecast.bench.episode import run_method_episode

    run_method_episode("T1", "cv", 0, toolkit="test_reasoning_fakes:fake_toolkit", n_updates=1)


def _start_bench(out, **kw):
    args = ", ".join(f"{k}={v!r}" for k, v in kw.items())
    code = (
        "from test_bench_kill import _cfg, _warm\n"
        "from trace_forecast.bench.runner import run_bench\n"
        "_warm()\n"
        f"run_bench(_cfg({str(out)!r}{', ' + args if args else ''}), progress=False)\n"
    )
    return subprocess.Popen([sys.executable, "-c", code], env=_env())


def _wait(pred, timeout_s, what):
    deadline = time.time() + timeout_s
    while time.time() < deadline:
        if pred():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


def _alive(procs):
    out = []
    for p in procs:
        try:
            if p.status() != psutil.STATUS_ZOMBIE:
                out.append(p.pid)
        except psutil.NoSuchProcess:
            pass
    return out


def _count(db):
    return ResultStore(db).count() if db.exists() else 0


def test_kill_9_of_a_bench_kills_its_workers_and_resume_loses_nothing(tmp_path):
    db = tmp_path / "results.sqlite"
    proc = _start_bench(tmp_path, runs=4, methods=("cv",))
    parent = psutil.Process(proc.pid)
    _wait(lambda: len(parent.children()) >= 2 and _count(db) >= 1, 60, "workers and a first row")
    workers = parent.children(recursive=True)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    # Every worker dies with its bench, within the watchdog's period (the kernel's PDEATHSIG is
    # immediate on Linux); an orphan would go on computing its 1.2 s jobs and writing the store.
    try:
        _wait(lambda: not _alive(workers), 3, "the workers to die")
    finally:
        for pid in _alive(workers):  # a failed check must not leave them behind either
            os.kill(pid, signal.SIGKILL)
    n = _count(db)
    time.sleep(1.5)
    assert _count(db) == n, "something still writes the store after the kill"
    assert 1 <= n < 4, "the bench finished before it could be killed"
    # The lock died with them: a rerun starts at once and completes every run exactly once.
    _warm()
    run_bench(_cfg(tmp_path, runs=4, methods=("cv",)), progress=False)
    con = __import__("sqlite3").connect(db)
    keys = con.execute("SELECT task, method, proposer, variant, run FROM runs").fetchall()
    con.close()
    assert len(keys) == len(set(keys)) == 4
    assert {(m, r) for _, m, _, _, r in keys} == {("cv", r) for r in range(4)}
    assert len(ResultStore(db).rows()) == 4 * 3


def test_a_second_bench_on_a_busy_store_fails_at_once_naming_the_first(tmp_path):
    proc = _start_bench(tmp_path)
    lock = StoreLock(tmp_path)
    try:
        _wait(lambda: lock.holder().get("pid") == proc.pid, 60, "the first bench's lock")
        _warm()  # imports and scenario loading are not what is timed
        t = time.perf_counter()
        with pytest.raises(StoreLocked, match=f"bench pid {proc.pid} .* is running on it") as e:
            run_bench(_cfg(tmp_path), progress=False)
        # "at once": far less than the minute the first bench's work takes (a loose bound, so a
        # loaded CI machine cannot make it flaky).
        assert time.perf_counter() - t < 15.0 and e.value.exit_code == 8
    finally:
        proc.kill()
        proc.wait()
    # Killed, its lock is gone with it (and its workers): the folder is usable again.
    _wait(lambda: _try_lock(tmp_path), 5, "the lock of the killed bench to be released")


def _try_lock(folder):
    try:
        with StoreLock(folder):
            return True
    except StoreLocked:
        return False


def test_a_lock_file_left_by_a_dead_bench_does_not_block(tmp_path):
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    (tmp_path / LOCK_NAME).write_text(f'{{"pid": {dead.pid}, "started": "yesterday"}}')
    run_bench(
        _cfg(tmp_path, runs=1, workers=1, toolkit="test_reasoning_fakes:fake_toolkit"),
        progress=False,
    )
    assert ResultStore(tmp_path / "results.sqlite").count() == 2
    assert StoreLock(tmp_path).holder() == {}  # released, the stale pid gone


def _cli(*args, timeout=120):
    code = "import sys; from trace_forecast.cli.main import main; sys.argv[0] = 'trace-forecast'; main()"
    return subprocess.run(
        [sys.executable, "-c", code, *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        env={**_env(), "COLUMNS": "80"},
    )


def test_cli_exit_8_when_the_store_is_locked(tmp_path):
    with StoreLock(tmp_path):
        res = _cli(
            "bench", "--tasks", "T1", "--methods", "cv", "--runs", "1", "--out", str(tmp_path)
        )
    assert res.returncode == 8, res.stderr
    assert f"bench pid {os.getpid()}" in res.stderr and "Traceback" not in res.stderr
    assert not (tmp_path / "results.sqlite").exists()


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (("bench", "--tasks", "T9", "--methods", "cv"), "choose one of T1-head-on-v1"),
        (("bench", "--tasks", "T1", "--methods", "bogus"), "choose one of cot, giot, tot"),
        (("bench", "--tasks", "T1", "--methods", "cv", "--runs", "0"), "--runs must be"),
        (("bench", "--tasks", "T1", "--vlm", "gpt4"), "--vlm: unknown proposer 'gpt4'"),
        (("run", "T1", "--method", "tott"), "--method: unknown method 'tott'"),
        (("run", "T1", "--method", "cv", "--seed", "-1"), "--seed must be a whole number ≥ 0"),
    ],
    ids=["bench-T9", "bench-bogus", "runs-0", "vlm-typo", "run-tott", "seed-1"],
)
def test_cli_bad_options_are_one_line_exit_3(tmp_path, args, needle):
    res = _cli(*args, "--out", str(tmp_path / "o"))
    assert res.returncode == 3, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and needle in lines[0], res.stderr
    assert res.stdout == "" and not (tmp_path / "o").exists()
