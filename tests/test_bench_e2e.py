"""End to end on the real stages: every strategy on every built-in task, one short episode each,
with the offline proposer (and the shipped critic for TRACE). Checks invariants, not numbers."""

from __future__ import annotations

import pytest

from trace_forecast.bench.episode import ground_truths, run_method_episode
from trace_forecast.bench.toolkit import default_toolkit
from trace_forecast.errors import MissingExtra
from trace_forecast.reasoning import METHODS

TASKS = ("T1", "T2", "T3", "T4", "T5")
N_UPDATES = 2  # M1 and M2: enough for the memory and the pruning to act, short enough to be fast


@pytest.fixture(scope="module")
def tk():
    return default_toolkit()


@pytest.fixture(scope="module")
def shared(tk):
    """Γ* once per task (as the bench does), shared by every method."""
    out = {}
    for t in TASKS:
        sc = tk.make_scenario(t)
        out[t] = ground_truths(sc, tk.make_episode(sc, 0), tk, n_updates=N_UPDATES)
    return out


@pytest.mark.parametrize("method", [*METHODS, "trace-nocritic", "trace-randcf"])
@pytest.mark.parametrize("task", TASKS)
def test_every_strategy_on_every_task(tk, shared, task, method):
    # Only a missing optional extra (torch, for TRACE's critic) may skip. A shipped checkpoint
    # that fails to load (CheckpointError: missing, tampered, mismatched) is a failure here.
    try:
        run = run_method_episode(
            task, method, 0, toolkit=tk, gts=shared[task], keep=True, n_updates=N_UPDATES
        )
    except MissingExtra as e:
        if method != "trace":
            raise
        pytest.skip(f"the critic extra is not installed: {e}")
    sc = tk.make_scenario(task)
    ev = sc.spec.evaluation
    assert [r["update"] for r in run.rows] == list(range(1, N_UPDATES + 1))
    for row, rec in zip(run.rows, run.records, strict=True):
        r = rec.result
        assert row["proposer"] == (
            "offline"
            if method in ("cot", "giot", "tot", "trace", "trace-nocritic", "trace-randcf")
            else "none"
        )
        assert 0.0 <= row["coverage"] <= row["oracle_coverage"] + 1e-9
        assert 0.0 <= row["oracle_coverage"] <= 1.0
        assert row["n_feasible_out"] <= row["n_out"] <= ev.n_hypotheses
        assert row["n_feasible_out"] == int(r.feasible.sum())
        assert 0 <= row["rejected"] <= row["generated"]
        assert 0.0 <= row["invalid_fraction"] <= 1.0
        assert row["calls"] <= ev.max_calls
        if method in ("cv", "ctrv", "uniform"):
            assert row["calls"] == 0 and row["tokens"] == 0
        else:
            assert row["calls"] >= 1
        assert row["generator_valid"] <= row["generated"]
        assert row["hit"] in (0, 1)
        if row["n_feasible_out"]:
            assert row["min_ade_m"] >= 0.0 and row["min_fde_m"] >= 0.0
        assert r.hypotheses.shape[1:] == (sc.n_steps + 1, 4)
        # The output's feasibility is F's, re-checked here from scratch.
        wm = tk.world_model(sc)
        if len(r.hypotheses):
            assert (wm.check(r.hypotheses, rec.context.t0_s).feasible == r.feasible).all()
        assert row["seconds"] >= row["own_seconds"] >= 0.0
