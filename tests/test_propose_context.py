"""The scene as text and image, and the prompts as versioned data."""

from __future__ import annotations

import math

import numpy as np
import pytest

from trace_forecast.core import REASONS
from trace_forecast.errors import ParseError
from trace_forecast.propose.context import describe_request, downsample, prompt_fields
from trace_forecast.propose.image import cached_request_png, image_fingerprint, render_request_png
from trace_forecast.propose.prompts import STRATEGIES, load_prompt
from vlm_servers import make_request, memory_with_examples


def test_text_has_rules_limits_map_estimate_observer_grid():
    req = make_request(k=4, horizon_steps=30)
    sc = req.scenario
    text = describe_request(req)
    assert sc.describe_rules() in text
    lim = sc.limits
    assert f"speed {lim.min_speed_mps:.2f}..{lim.max_speed_mps:.2f} m/s" in text
    assert f"turn radius >= {lim.min_turn_radius_m:.1f} m" in text
    assert "Map bounds: x in [0.0, 300.0] m, y in [0.0, 300.0] m." in text
    for lane in sc.lanes:
        assert f"'{lane.id}': width {lane.width_m:.1f} m" in text
    for shape in sc.spec.map.obstacles:
        assert shape.name in text
    assert "heading 180 deg, speed 0.90 m/s; 1-sigma: position 1.50 m" in text
    x, y = sc.observer.states(10.0)[:2]
    assert f"Observer (us) at t = 10.0 s: position ({x:.1f}, {y:.1f}) m" in text
    assert "t=4.0 s at (267.4, 155.2) (sigma 1.50 m)" in text
    assert "30 steps (31 waypoints including the start); 4 continuation(s) wanted" in text
    assert "Feedback from earlier rounds: none yet." in text


def test_memory_is_listed_with_reason_meanings_and_downsampled():
    text = describe_request(make_request(memory=memory_with_examples()))
    assert "Feasible hypotheses (accepted):" in text
    assert f"map.collision ({REASONS['map.collision']})" in text
    assert f"colreg.r15 ({REASONS['colreg.r15']})" in text
    assert "slows down to yield" in text and "speed 0.50 -> 0.50 m/s" in text
    rejected_line = next(line for line in text.splitlines() if "rejected for" in line)
    assert rejected_line.count("(") - 2 == 7  # 7 waypoints shown (31 downsampled) + 2 reasons


def test_deeper_node_starts_later():
    node = np.array(
        [[270.0, 155, math.pi, 0.9], [268.2, 155, math.pi, 0.9], [266.4, 155, math.pi, 0.9]]
    )
    req = make_request(node=node)
    f = prompt_fields(req)
    assert f["t_start_s"] == "14.00" and f["start_xy"] == "(266.40, 155.00)"
    assert "a partial trajectory from t = 10.0 s to t = 14.0 s" in f["context"]


def test_downsample_keeps_ends():
    p = np.arange(31)
    d = downsample(p, 7)
    assert d[0] == 0 and d[-1] == 30 and len(d) == 7
    assert len(downsample(p[:5], 7)) == 5


@pytest.mark.parametrize("name", STRATEGIES)
def test_prompts_are_versioned_and_render(name):
    p = load_prompt(name)
    assert p.name == name and p.version
    system, user = p.render(**prompt_fields(make_request(memory=memory_with_examples())))
    assert "$" not in system + user  # every placeholder filled
    assert '"trajectories"' in user and "31 waypoints" in user
    assert "Scenario T3" in user


def test_prompt_errors_are_clear():
    with pytest.raises(ParseError, match="choose one of cot, giot, tot, trace"):
        load_prompt("nope")
    with pytest.raises(ParseError, match="needs the field 'context'"):
        load_prompt("tot").render(k=1)


def test_image_is_a_png_and_deterministic():
    req = make_request(memory=memory_with_examples())
    a = render_request_png(req)
    assert a[:8] == b"\x89PNG\r\n\x1a\n"
    assert render_request_png(req) == a
    assert cached_request_png(req) == a


def test_image_fingerprint_ignores_seed_and_k_but_not_the_scene():
    base = image_fingerprint(make_request())
    assert image_fingerprint(make_request(seed=3, k=7)) == base
    assert image_fingerprint(make_request(memory=memory_with_examples())) != base
