"""Sketched waypoints are followed with the arc model, so F judges the manoeuvre, not rounding."""

from __future__ import annotations

import json

import numpy as np
import pytest

from trace_forecast.propose.parse import parse_answer, parse_for_request
from trace_forecast.propose.realise import realise
from trace_forecast.sim.kinematics import rollout
from trace_forecast.world import model as world_model
from vlm_servers import make_request


@pytest.fixture(scope="module")
def setup():
    req = make_request()
    sc = req.scenario
    wm = world_model.WorldModel(sc)
    rng = np.random.default_rng(0)
    n, h, seg = 120, 30, 5
    lim = sc.limits
    acc = np.repeat(rng.uniform(-0.8, 0.8, (n, h // seg, 1)) * lim.max_accel_mps2, seg, 1)
    kap = np.repeat(rng.uniform(-0.24, 0.24, (n, h // seg, 1)) * lim.max_curvature_1pm, seg, 1)
    start = req.node[-1]
    truth = rollout(np.repeat(start[None], n, 0), np.concatenate([acc, kap], 2), sc.dt_s, lim)
    truth = truth[wm.check(truth, t0_s=req.t0_s).feasible]
    assert len(truth) >= 20
    return req, wm, truth


def _answer(points: np.ndarray) -> str:
    return json.dumps({"trajectories": [{"waypoints": p.tolist()} for p in points]})


def test_rounded_feasible_sketches_come_back_feasible(setup):
    req, wm, truth = setup
    text = _answer(np.round(truth[..., :2], 1))  # what a model writes: 0.1 m precision
    p = parse_for_request(text, make_request(k=len(truth)))
    v = wm.check(p.trajectories, t0_s=req.t0_s)
    assert p.followed.mean() == 1.0
    assert v.feasible.mean() >= 0.9, [r for r in v.reasons if r]
    dev = np.linalg.norm(p.trajectories[..., :2] - truth[..., :2], axis=-1).max(axis=1)
    assert np.median(dev) < 0.5  # half a body length is the tolerance; typical is ~0.2 m
    # The same sketches read with derive_states alone are all rejected (why realise exists).
    sc = req.scenario
    raw = parse_answer(
        text,
        start_state=req.node[-1],
        horizon_steps=30,
        dt_s=sc.dt_s,
        bounds=sc.bounds,
        k=len(truth),
    )
    assert wm.check(raw.trajectories, t0_s=req.t0_s).feasible.mean() < 0.1


def test_impossible_sketch_is_kept_as_sketched_and_rejected_for_kinematics(setup):
    req, wm, _ = setup
    s = req.node[-1]
    # Full speed west, then a reversal to east within one step: a hairpin no boat can turn.
    west = s[:2] + np.c_[-1.0 * 2.0 * np.arange(16), np.zeros(16)]
    east = west[-1] + np.c_[1.0 * 2.0 * np.arange(1, 16), np.full(15, 1.0)]
    sketch = np.vstack([west, east])[None]
    states, ok = realise(sketch, s, 2.0, req.scenario.limits, follow_tol_m=0.9)
    assert not ok[0]
    dev = np.linalg.norm(states[0, :, :2] - sketch[0], axis=1)
    assert dev[:14].max() < 0.2  # the straight part is kept exactly
    assert dev.max() < 4.0  # the lookahead cuts the hairpin's corner (3.5 m measured)
    v = wm.check(states, t0_s=req.t0_s)
    assert not v.feasible[0]
    assert {"kin.curvature", "kin.yaw_rate", "kin.accel"} & set(v.reasons[0])


def test_followed_sketches_break_no_kinematic_limit(setup):
    req, wm, truth = setup
    noisy = truth[..., :2] + np.random.default_rng(1).normal(0, 0.1, truth[..., :2].shape)
    noisy[:, 0] = truth[0, 0, :2]
    states, ok = realise(noisy, truth[0, 0], 2.0, req.scenario.limits, follow_tol_m=0.9)
    assert ok.mean() > 0.5
    v = wm.check(states[ok], t0_s=req.t0_s)
    # Followed under the true limits with the arc model: no kin.* reason, by construction.
    assert not any(r.startswith("kin.") for rs in v.reasons for r in rs)
    np.testing.assert_array_equal(states[:, 0], np.repeat(truth[:1, 0], len(truth), 0))
