"""Forecasting recorded vehicles through the bench and the CLI: one file, cheap methods, one vehicle."""

from __future__ import annotations

import csv
import json
import logging
import os
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from trace_forecast.bench.episode import ground_truths, run_method_episode
from trace_forecast.bench.plan import resolve_tasks
from trace_forecast.bench.runner import BenchConfig, run_bench
from trace_forecast.errors import ScenarioError
from trace_forecast.evaluate import metrics
from trace_forecast.scenario import commonroad
from trace_forecast.scenario.commonroad import load_commonroad
from trace_forecast.sim.episode import make_episode
from trace_forecast.sim.recorded import eligible_ids, scenario_for_run

DATA = Path(__file__).parent / "data" / "commonroad"
LANKER = str(DATA / "USA_Lanker-1_1_T-1.xml")


@pytest.fixture(scope="module")
def lanker():
    return load_commonroad(LANKER)


def test_rows_name_the_target_and_score_against_the_recording(lanker):
    run = 1
    sc = scenario_for_run(lanker, run)
    assert sc.target_id == eligible_ids(lanker)[run]
    ep = make_episode(sc, run)
    gts = ground_truths(sc, ep, n_updates=1)
    res = run_method_episode(LANKER, "cv", run, gts=gts, n_updates=1, keep=True)
    (row,) = res.rows
    assert row["target_id"] == sc.target_id
    # The truth is the recorded track: hit / minADE recomputed from the recording itself.
    veh = sc.recording.vehicle(sc.target_id)
    k = ep.update_step(0)
    true = veh.states[k : k + sc.n_steps + 1]
    r = res.records[0].result
    good = r.hypotheses[r.feasible]
    assert row["hit"] == int(metrics.hit(true, good, row["epsilon_m"]))
    ade = np.min(np.mean(np.hypot(*(good[..., :2] - true[None, :, :2]).T), axis=0))
    assert row["min_ade_m"] == pytest.approx(ade)
    assert row["gt_size"] == len(gts[0].trajectories) > 0


def test_bench_on_a_file_writes_target_id(tmp_path, lanker, monkeypatch, caplog):
    # Run i forecasts the i-th eligible vehicle: the file's default target is not named.
    monkeypatch.setattr(commonroad, "_ANNOUNCED", set())
    caplog.set_level(logging.WARNING, logger="trace_forecast.scenario.commonroad")
    cfg = BenchConfig(
        tasks=(LANKER, "T4"),
        methods=("cv",),
        runs=2,
        out=str(tmp_path / "b"),
        workers=1,
        figures=False,
        updates=1,
    )
    out = run_bench(cfg, progress=False)
    with open(out / "results.csv") as f:
        rows = list(csv.DictReader(f))
    rec = {int(r["run"]): r["target_id"] for r in rows if r["task"] == lanker.id}
    assert rec == {0: str(eligible_ids(lanker)[0]), 1: str(eligible_ids(lanker)[1])}
    assert {r["target_id"] for r in rows if r["task"].startswith("T4")} == {""}
    assert "chosen by default" not in caplog.text


def test_bench_refuses_more_runs_than_a_file_has_vehicles(tmp_path):
    """Run i forecasts the file's i-th eligible vehicle: too many runs fail before any run does."""
    peach = str(DATA / "USA_Peach-4_8_T-1.xml")
    n = len(eligible_ids(load_commonroad(peach)))
    assert len(resolve_tasks((peach,), None, runs=n)) == 1  # exactly as many: fine
    out = tmp_path / "b"
    cfg = BenchConfig(
        tasks=("T4", peach), methods=("cv",), runs=n + 1, out=str(out), workers=1, figures=False
    )
    with pytest.raises(ScenarioError, match=f"--runs.*use --runs {n} or fewer"):
        run_bench(cfg, progress=False)
    assert not out.exists()  # refused in the driver, before anything was written


def _cli(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "NUMBA_NUM_THREADS": "1"}
    code = "from trace_forecast.cli.main import main; main()"
    return subprocess.run(
        [sys.executable, "-c", code, *args], cwd=cwd, env=env, capture_output=True, text=True
    )


def test_run_cli_target_and_export(tmp_path, lanker):
    tid = eligible_ids(lanker)[3]
    out_xml = tmp_path / "forecast.xml"
    p = _cli(
        "run", LANKER, "--method", "cv", "--target", str(tid), "--no-figures", "--json",
        "--out", str(tmp_path / "r"), "--export-commonroad", str(out_xml), cwd=tmp_path,
    )  # fmt: skip
    assert p.returncode == 0, p.stderr
    assert "chosen by default" not in p.stderr  # --target given: no default vehicle to name
    summary = json.loads(p.stdout)
    assert summary["target_id"] == tid
    assert {r["target_id"] for r in summary["updates"]} == {tid}
    # The written file carries the forecast as the target's prediction (set-based occupancy).
    root = ET.parse(out_xml).getroot()
    (target,) = [o for o in root.iter() if o.get("id") == str(tid) and o.find("type") is not None]
    assert target.find(".//occupancySet") is not None


def test_run_cli_errors(tmp_path):
    bad = _cli("run", LANKER, "--method", "cv", "--target", "999999", cwd=tmp_path)
    assert bad.returncode == 3 and "known ids" in bad.stderr and "Traceback" not in bad.stderr
    assert "chosen by default" not in bad.stderr
    short = _cli("run", LANKER, "--method", "cv", "--target", "1240", cwd=tmp_path)
    assert short.returncode == 3 and "Eligible ids" in short.stderr
    builtin = _cli("run", "T4", "--method", "cv", "--target", "3", cwd=tmp_path)
    assert builtin.returncode == 3 and "not a CommonRoad file" in builtin.stderr
