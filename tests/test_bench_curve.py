"""Coverage against the output size n: the prefix order, the curve columns, the table and figure."""

from __future__ import annotations

import csv
import itertools
import math

import numpy as np
import pytest

from trace_forecast.bench.episode import (
    COLUMNS,
    CURVE_NS,
    coverage_curve,
    curve_sizes,
    prefix_order,
)
from trace_forecast.bench.report import table_coverage_vs_n
from trace_forecast.bench.runner import BenchConfig, run_bench
from trace_forecast.bench.store import ResultStore
from trace_forecast.evaluate import metrics
from trace_forecast.reasoning.selection import select_n

CURVE_COLS = [f"coverage_at_{n}" for n in CURVE_NS] + [f"oracle_at_{n}" for n in CURVE_NS]


def _lines(rng, m, t=6):
    """m straight trajectories (m, t, 4) from the origin with random headings and speeds."""
    th = rng.uniform(-np.pi, np.pi, m)
    v = rng.uniform(1.0, 5.0, m)
    k = np.arange(t)[None, :]
    out = np.zeros((m, t, 4))
    out[..., 0] = np.cos(th)[:, None] * v[:, None] * k
    out[..., 1] = np.sin(th)[:, None] * v[:, None] * k
    out[..., 2] = th[:, None]
    out[..., 3] = v[:, None]
    return out


def test_columns_keep_the_contract_and_add_the_curve_last():
    head = ("task", "method", "proposer", "run", "update", "coverage", "oracle_coverage")
    assert COLUMNS[: len(head)] == head
    assert list(COLUMNS[-len(CURVE_COLS) :]) == CURVE_COLS
    assert len(set(COLUMNS)) == len(COLUMNS)
    assert curve_sizes(10) == [1, 2, 4, 8, 10, 10, 10, 10]


def test_prefix_order_is_select_ns_order_when_it_cuts():
    rng = np.random.default_rng(3)
    cands = _lines(rng, 300)
    feas = rng.random(300) < 0.7
    idx = select_n(cands, feas, 40)  # > 40 feasible: select_n runs farthest-point sampling
    hyps, f = cands[idx], feas[idx]
    assert f.all()
    np.testing.assert_array_equal(prefix_order(hyps, f), np.arange(40))


def test_prefix_order_skips_infeasible_and_orders_by_farthest_point():
    # Along x: 0, 1, 10, 2 (feasible) and one infeasible far away. FPS from the first: 0, 10, then
    # the one farthest from both (1 and 2 are at distance 1 and 2 from 0 → 2 is 8 from 10 vs 2 from
    # 0: min 2; 1 has min 1) → 2, then 1.
    xs = [0.0, 1.0, 10.0, 2.0, 50.0]
    hyps = np.zeros((5, 3, 4))
    hyps[:, :, 0] = np.asarray(xs)[:, None]
    feas = np.array([True, True, True, True, False])
    np.testing.assert_array_equal(prefix_order(hyps, feas), [0, 2, 3, 1])
    assert prefix_order(hyps, np.zeros(5, bool)).size == 0


def test_coverage_curve_equals_coverage_of_each_prefix():
    rng = np.random.default_rng(7)
    gt = _lines(rng, 2000)
    hyps = _lines(rng, 50)
    feas = rng.random(50) < 0.8
    sizes = [1, 2, 4, 8, 16, 32, 50]
    got = coverage_curve(metrics, gt, hyps, feas, 1.5, sizes)
    order = prefix_order(hyps, feas)
    want = [metrics.coverage(gt, hyps[order[:n]], 1.5) for n in sizes]
    assert got == pytest.approx(want, abs=0)
    assert got[-1] == metrics.coverage(gt, hyps, 1.5, feas)
    assert all(a <= b for a, b in itertools.pairwise(got)) and got[0] < got[-1]


def test_table_folds_columns_past_the_budget_and_reports_mean_std():
    def row(run, c):
        r = {"task": "T1", "method": "m", "proposer": "x", "run": run, "update": 1}
        for n in CURVE_NS:
            r[f"coverage_at_{n}"] = c * min(n, 4) / 4
            r[f"oracle_at_{n}"] = min(n, 4) / 4
        return r

    text = table_coverage_vs_n([row(0, 0.2), row(1, 0.4)], ("m",), {"T1": 4})
    assert "| method | n=1 | n=2 | n=4 |" in text  # n = 8 .. 128 capped at N = 4: one column
    # n = 4: mean of (20, 40) = 30, sample std 14.1; oracle 100
    assert "| m | 7.5 ± 3.5 | 15.0 ± 7.1 | 30.0 ± 14.1 |" in text
    assert "| oracle@n | 25.0 | 50.0 | 100.0 |" in text


def test_short_bench_stores_the_curve(tmp_path):
    """Real stages: one task, two methods, one run, two updates; the curve in store and CSV."""
    cfg = BenchConfig(
        tasks=("T4",),
        methods=("tot", "cv"),
        runs=1,
        out=str(tmp_path),
        workers=1,
        updates=2,
        figures=True,
    )
    run_bench(cfg, progress=False)
    stored = ResultStore(tmp_path / "results.sqlite").rows()
    with open(tmp_path / "results.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == len(stored) == 2 * 2
    assert list(rows[0]) == [*COLUMNS, "variant"]  # the run's identity hash last
    grew = False
    for r, s in zip(rows, stored, strict=True):
        for c in CURVE_COLS:
            assert float(r[c]) == pytest.approx(s[c], abs=1e-12)
        cov = [s[f"coverage_at_{n}"] for n in CURVE_NS]
        orc = [s[f"oracle_at_{n}"] for n in CURVE_NS]
        assert all(a <= b for a, b in itertools.pairwise(cov))
        assert all(a <= b for a, b in itertools.pairwise(orc))
        assert all(c <= o + 1e-9 for c, o in zip(cov, orc, strict=True))
        # N = 128 in the built-in tasks: the last point is the row's own coverage and oracle@N.
        assert cov[-1] == s["coverage"] and orc[-1] == s["oracle_coverage"]
        grew |= cov[0] < cov[-1]
        assert not math.isnan(cov[0])
    assert grew  # some method's first output covers less than its 128
    table = (tmp_path / "table_coverage_vs_n.md").read_text()
    assert (
        "**T4-two-lane-overtaking-v1**" in table and "| tot |" in table and "| oracle@n |" in table
    )
    assert (tmp_path / "fig_coverage_vs_n.png").read_bytes()[:4] == b"\x89PNG"
    t1 = (tmp_path / "table1_coverage.md").read_text()
    assert "table_coverage_vs_n.md" in t1 and "fig_coverage_vs_n.png" in t1
