"""The small contracts of core.py, each pinned by value (they survived mutation testing untested)."""

from __future__ import annotations

import numpy as np
import pytest

from test_loop_strategies import arc
from trace_forecast.core import (
    REASONS,
    FeedbackExample,
    FeedbackMemory,
    Proposal,
    Usage,
    Verdict,
    as_batch,
)
from trace_forecast.errors import TrajectoryError


def test_verdict_json_and_length():
    v = Verdict(np.array([True, False]), np.array([-1, 3]), [[], ["kin.speed", "map.offroad"]])
    assert len(v) == 2
    assert v.to_json() == [
        {"feasible": True, "reasons": [], "first_violation_step": -1},
        {"feasible": False, "reasons": ["kin.speed", "map.offroad"], "first_violation_step": 3},
    ]
    out = v.to_json()
    assert type(out[0]["feasible"]) is bool and type(out[1]["first_violation_step"]) is int
    out[1]["reasons"].append("x")  # a copy: the verdict is not changed through its JSON
    assert v.reasons[1] == ["kin.speed", "map.offroad"]
    with pytest.raises(ValueError):  # lengths must agree (zip strict)
        Verdict(np.array([True]), np.array([-1, 2]), [[]]).to_json()


def test_usage_adds_every_field_and_counts_tokens():
    a = Usage(1, 10, 5, 0.5, 0.01, 0)
    b = Usage(2, 100, 50, 1.25, 0.02, 1)
    s = a + b
    assert (s.calls, s.input_tokens, s.output_tokens, s.cache_hits) == (3, 110, 55, 1)
    assert s.latency_s == pytest.approx(1.75) and s.cost_usd == pytest.approx(0.03)
    assert a.tokens == 15 and s.tokens == 165
    assert Usage() + Usage() == Usage()


def _ex(kind: str, i: int) -> FeedbackExample:
    return FeedbackExample(kind, np.full((3, 4), float(i)), note=str(i))


def test_memory_keeps_the_newest_per_kind_and_leaves_other_kinds():
    mem = FeedbackMemory(max_per_kind=2)
    for i in range(4):
        mem.add(_ex("feasible", i))
        if i == 0:
            mem.add(_ex("rejected", 100))
    assert [e.note for e in mem.of_kind("feasible")] == ["2", "3"]
    assert [e.note for e in mem.of_kind("rejected")] == ["100"]
    assert len(mem.examples) == 3
    assert mem.of_kind("edge_case") == []
    mem.add(_ex("rejected", 101))
    mem.add(_ex("rejected", 102))
    assert [e.note for e in mem.of_kind("rejected")] == ["101", "102"]
    assert [e.note for e in mem.of_kind("feasible")] == ["2", "3"]


def test_memory_default_bound_and_exact_bound():
    mem = FeedbackMemory()
    assert mem.max_per_kind == 8 and mem.examples == []
    for i in range(8):
        mem.add(_ex("feasible", i))
    assert len(mem.examples) == 8  # exactly the bound is kept
    mem.add(_ex("feasible", 8))
    assert [e.note for e in mem.examples] == [str(i) for i in range(1, 9)]


def test_memory_add_never_compares_arrays():
    # Two examples with equal kind and arrays of different shapes: removal must not use ==.
    mem = FeedbackMemory(max_per_kind=1)
    mem.add(FeedbackExample("rejected", np.zeros((3, 4)), ("kin.speed",)))
    mem.add(FeedbackExample("rejected", np.zeros((5, 4)), ("kin.speed",)))
    assert [e.trajectory.shape for e in mem.examples] == [(5, 4)]


def test_as_batch_shapes():
    one = np.zeros((5, 4), dtype=np.float32)
    b = as_batch(one)
    assert b.shape == (1, 5, 4) and b.dtype == np.float64
    assert as_batch(np.zeros((2, 2, 4))).shape == (2, 2, 4)
    for bad in (np.zeros((2, 5, 3)), np.zeros((2, 1, 4)), np.zeros(4), np.zeros((1, 2, 3, 4))):
        with pytest.raises(TrajectoryError, match=r"\(B, T>=2, 4\)"):
            as_batch(bad)


def test_reason_codes_are_documented():
    assert all(k.count(".") == 1 and v for k, v in REASONS.items())
    for code in ("kin.speed", "map.offroad", "obs.inconsistent", "colreg.r14", "parse.invalid"):
        assert code in REASONS


def _arc(kappa: float, steps: int, dt: float, v: float) -> np.ndarray:
    # The loop tests' exact arc, from the origin heading east.
    return arc(np.array([0.0, 0.0, 0.0, v]), kappa, steps, dt)


def test_proposal_controls_given_or_inverted():
    dt = 0.5
    traj = np.stack([_arc(0.0, 4, dt, 2.0), _arc(0.1, 4, dt, 2.0)])
    p = Proposal(traj, "", Usage(), "test")
    u = p.controls_or_inverted(dt)
    assert u.shape == (2, 4, 2)
    np.testing.assert_allclose(u[..., 0], 0.0, atol=1e-9)  # constant speed: no acceleration
    np.testing.assert_allclose(u[0, :, 1], 0.0, atol=1e-9)
    np.testing.assert_allclose(u[1, :, 1], 0.1, rtol=1e-6)
    given = np.ones((2, 4, 2))
    q = Proposal(traj, "", Usage(), "test", controls=given)
    assert q.controls_or_inverted(dt) is given


def test_proposal_with_no_trajectories_has_no_controls():
    p = Proposal(np.zeros((0,)), "", Usage(), "test")
    assert p.controls_or_inverted(0.5).shape == (0, 0, 2)


def test_feedback_examples_compare_by_content_only_on_request():
    a = FeedbackExample("rejected", np.zeros((3, 4)), ("kin.speed",), "n")
    same = FeedbackExample("rejected", np.zeros((3, 4)), ("kin.speed",), "n")
    assert a.same_content(same) and same.same_content(a)
    assert a != same  # identity, not an elementwise array comparison
    moved = np.zeros((3, 4))
    moved[2, 0] = 1.0
    for other in (
        FeedbackExample("feasible", np.zeros((3, 4)), ("kin.speed",), "n"),
        FeedbackExample("rejected", np.zeros((3, 4)), ("kin.accel",), "n"),
        FeedbackExample("rejected", np.zeros((3, 4)), ("kin.speed",), "m"),
        FeedbackExample("rejected", np.zeros((4, 4)), ("kin.speed",), "n"),
        FeedbackExample("rejected", moved, ("kin.speed",), "n"),
    ):
        assert not a.same_content(other) and not other.same_content(a)
    # Reasons given as a list mean the same as the tuple.
    assert a.same_content(FeedbackExample("rejected", np.zeros((3, 4)), ["kin.speed"], "n"))
