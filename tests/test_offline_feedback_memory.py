"""FeedbackExample holds an ndarray: compared by identity (no elementwise ``==`` that raises), and
FeedbackMemory's bound drops the oldest example of a kind by position."""

from __future__ import annotations

import numpy as np
import pytest

from trace_forecast.core import FeedbackExample, FeedbackMemory


def _ex(kind: str, value: float, reasons: tuple[str, ...] = ()) -> FeedbackExample:
    return FeedbackExample(kind, np.full((5, 4), value), reasons)


def test_examples_compare_by_identity_without_raising():
    a, b = _ex("feasible", 1.0), _ex("feasible", 1.0)
    assert a == a and a != b  # no "truth value of an array is ambiguous"
    assert a.same_content(b)
    assert not a.same_content(_ex("feasible", 2.0))
    assert not a.same_content(_ex("rejected", 1.0))
    assert not a.same_content(FeedbackExample("feasible", np.full((6, 4), 1.0)))
    assert len({a, b}) == 2  # hashable by identity


def test_bound_drops_the_oldest_of_the_same_kind_only():
    mem = FeedbackMemory(max_per_kind=2)
    rej = _ex("rejected", -1.0, ("map.offroad",))
    mem.add(rej)
    feas = [_ex("feasible", float(i)) for i in range(4)]
    for e in feas:
        mem.add(e)
    kept = mem.of_kind("feasible")
    assert [e.trajectory[0, 0] for e in kept] == [2.0, 3.0]
    assert kept[0] is feas[2] and kept[1] is feas[3]
    assert mem.of_kind("rejected") == [rej]  # another kind is never evicted
    assert len(mem.examples) == 3


def test_bound_with_equal_content_examples_evicts_the_oldest_object():
    """Two examples with the same content: the one added first goes (by position, not by a
    content match that would pick whichever compares equal first)."""
    mem = FeedbackMemory(max_per_kind=1)
    first, second = _ex("edge_case", 0.0), _ex("edge_case", 0.0)
    mem.add(first)
    mem.add(second)
    assert len(mem.examples) == 1 and mem.examples[0] is second


def test_an_example_from_elsewhere_in_the_list_is_not_removed_by_content():
    """An older example of another kind with the same trajectory array must survive."""
    shared = np.zeros((5, 4))
    other = FeedbackExample("rejected", shared, ("kin.speed",))
    mem = FeedbackMemory([other], max_per_kind=1)
    mem.add(FeedbackExample("feasible", shared))
    mem.add(FeedbackExample("feasible", shared))
    assert mem.examples[0] is other
    assert len(mem.of_kind("feasible")) == 1


@pytest.mark.parametrize("n", [0, 1, 3])
def test_max_per_kind_bounds_every_kind(n):
    mem = FeedbackMemory(max_per_kind=n)
    for i in range(5):
        for kind in ("feasible", "rejected", "edge_case"):
            mem.add(_ex(kind, float(i)))
    for kind in ("feasible", "rejected", "edge_case"):
        assert len(mem.of_kind(kind)) == n
