"""parse_answer: JSON found anywhere, resampled to the grid, bad waypoint sets dropped and counted."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from trace_forecast.propose.parse import parse_answer

START = np.array([262.0, 155.0, math.pi, 0.9])
BOUNDS = (0.0, 0.0, 300.0, 300.0)
DT = 2.0


def parse(text, k=3, h=30):
    return parse_answer(text, start_state=START, horizon_steps=h, dt_s=DT, bounds=BOUNDS, k=k)


def west(n, speed=0.9, start=(262.0, 155.0)):
    return [[start[0] - speed * DT * i, start[1]] for i in range(n)]


def answer(*wps, rationale="r"):
    return json.dumps(
        {
            "rationale": rationale,
            "trajectories": [{"label": f"t{i}", "waypoints": w} for i, w in enumerate(wps)],
        }
    )


def test_well_formed_answer_gives_exact_states_on_the_grid():
    p = parse(answer(west(31), west(31, speed=0.5)))
    assert p.trajectories.shape == (2, 31, 4)
    assert p.dropped == {}
    # Straight west at 0.9 m/s: x drops 1.8 m per 2 s step, heading pi, speed 0.9 (derived).
    np.testing.assert_allclose(p.trajectories[0, :, 0], 262.0 - 1.8 * np.arange(31))
    np.testing.assert_allclose(np.cos(p.trajectories[0, 1:, 2]), -1.0)
    np.testing.assert_allclose(p.trajectories[0, 1:, 3], 0.9)
    np.testing.assert_allclose(p.trajectories[1, 1:-1, 3], 0.5)
    np.testing.assert_array_equal(p.trajectories[:, 0], np.stack([START, START]))
    assert p.labels == ["t0", "t1"]
    assert p.rationale.startswith("r")


def test_horizon_steps_points_after_the_start_are_accepted():
    p = parse(answer(west(31)[1:]))  # 30 points, the start omitted
    np.testing.assert_allclose(p.trajectories[0, :, 0], 262.0 - 1.8 * np.arange(31))


def test_json_inside_prose_and_code_fence_with_trailing_text():
    body = answer(west(31))
    for text in (
        f"Sure! Here you go:\n```json\n{body}\n```\nLet me know {{if}} you need more.",
        f"I think {{this}} is right: {body} -- trailing words [1, 2",
        f"```\n{body}\n```",
    ):
        p = parse(text)
        assert p.trajectories.shape == (1, 31, 4), text[:40]
        assert p.dropped == {}


def test_other_counts_are_resampled_by_index_over_the_horizon():
    # 7 points spanning the full horizon (every 10 s): index resampling puts 6 grid steps between
    # consecutive given points, so the speed profile stays 0.9 m/s.
    coarse = [[262.0 - 0.9 * 10.0 * i, 155.0] for i in range(7)]
    p = parse(answer(coarse))
    np.testing.assert_allclose(p.trajectories[0, :, 0], 262.0 - 1.8 * np.arange(31), atol=1e-9)
    # Without the start point (6 points after it) the start is prepended first: same answer.
    p2 = parse(answer(coarse[1:]))
    np.testing.assert_allclose(p2.trajectories[0, :, :2], p.trajectories[0, :, :2], atol=1e-9)


def test_first_waypoint_is_pinned_to_the_node():
    w = west(31)
    w[0] = [262.4, 155.3]  # model copied the start sloppily
    p = parse(answer(w))
    np.testing.assert_array_equal(p.trajectories[0, 0], START)


def test_malformed_truncated_nonfinite_offmap_are_dropped_and_counted():
    nan_w = west(31)
    nan_w[5] = [float("nan"), 155.0]
    off = west(31, speed=10.0)  # runs past x = 0
    null_w = west(31)
    null_w[3] = [None, 1.0]
    text = answer(west(31), nan_w, off, null_w, [["a", "b"]] * 31, [[1.0]] * 31)
    p = parse(text, k=10)
    assert p.trajectories.shape == (1, 31, 4)
    assert p.dropped == {"parse.nonfinite": 2, "parse.offmap": 1, "parse.malformed": 2}
    assert parse("no json here at all").dropped == {"parse.malformed": 1}
    assert parse('{"rationale": "x", "trajectories": 5}').dropped == {"parse.malformed": 1}
    assert parse("").trajectories.shape == (0, 31, 4)


def test_truncated_answer_keeps_complete_trajectories_before_the_cut():
    full = answer(west(31), west(31, speed=0.5))
    cut = full[: len(full) - 200]
    p = parse(cut)
    assert p.dropped == {"parse.truncated": 1}
    assert p.trajectories.shape == (1, 31, 4)
    assert p.rationale == "r\nlabels: t0"
    assert parse('```json\n{"rationale": "unfinished').dropped == {"parse.truncated": 1}


def test_extra_trajectories_beyond_k_are_dropped():
    p = parse(answer(*(west(31) for _ in range(5))), k=2)
    assert len(p.trajectories) == 2
    assert p.dropped == {"parse.extra": 3}


def test_bare_list_and_single_trajectory_objects_are_accepted():
    assert len(parse(json.dumps([{"waypoints": west(31)}])).trajectories) == 1
    assert len(parse(json.dumps({"waypoints": west(31)})).trajectories) == 1


@settings(max_examples=150, deadline=None)
@given(st.text(max_size=300))
def test_never_raises_on_arbitrary_text(text):
    p = parse(text)
    assert p.trajectories.ndim == 3 and p.trajectories.shape[1:] == (31, 4)
    assert np.isfinite(p.trajectories).all()


@settings(max_examples=60, deadline=None)
@given(
    st.lists(
        st.lists(st.one_of(st.floats(allow_nan=True), st.none(), st.text(max_size=3)), max_size=3),
        max_size=40,
    )
)
def test_never_raises_on_arbitrary_waypoints(wps):
    p = parse(json.dumps({"trajectories": [{"waypoints": wps}]}))
    assert sum(p.dropped.values()) + len(p.trajectories) == 1
    assert np.isfinite(p.trajectories).all()


@pytest.mark.parametrize("h", [1, 5, 30])
def test_any_horizon(h):
    p = parse(answer(west(h + 1)), h=h)
    assert p.trajectories.shape == (1, h + 1, 4)
