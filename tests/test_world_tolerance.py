"""Tolerances in units (docs/world.md, "Tolerances"): what rounding a trajectory file must survive
(1e-4 m positions, 1e-4 rad headings, 1e-4 m/s speeds: 4 decimals, a float32 round trip), tested
at their edge: just inside passes, a real violation just outside still fails. Also the
positions-only acceleration check and the limits `show --json` reports."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from typer.testing import CliRunner

from trace_forecast.cli.main import app
from trace_forecast.evaluate.groundtruth import ground_truth
from trace_forecast.scenario.registry import make_scenario
from trace_forecast.sim.episode import make_episode
from trace_forecast.world import WorldConfig, WorldModel
from trace_forecast.world.synthetic import base_spec, make

ROAD = base_spec("road")  # 15 m/s, 3 m/s², radius 5 m, 0.6 rad/s, dt 0.25 s
ROAD["map"] = {"bounds": [-5000.0, -5000.0, 5000.0, 5000.0]}
CFG = WorldConfig()
REL = CFG.rel_tol


@pytest.fixture(scope="module")
def road():
    return WorldModel(make(ROAD))


def codes(wm, traj):
    return wm.check(np.asarray(traj, dtype=float)[None]).reasons[0]


def step(chord_m, dh_rad, v0, v1):
    """One step along +x whose chord is ``chord_m`` and whose heading turns by ``dh_rad``
    symmetrically about the chord (a consistent arc), speeds ``v0 -> v1``."""
    return [[0.0, 0.0, -0.5 * dh_rad, v0], [chord_m, 0.0, 0.5 * dh_rad, v1]]


@pytest.mark.parametrize("task", ["T1", "T4", "T5"])
def test_written_gamma_star_survives_4_decimals_and_float32(task):
    sc = make_scenario(task)
    wm = WorldModel(sc)
    ep = make_episode(sc, 0)
    gt = ground_truth(sc, ep.estimate(0), world=wm, use_cache=False)
    m = gt.trajectories[:: max(1, len(gt.trajectories) // 1500)]
    assert wm.feasible_mask(m, t0_s=gt.t0_s)[0].all()
    for name, f in (("4 decimals", lambda a: np.round(a, 4)), ("float32", np.float32)):
        ok = wm.feasible_mask(np.asarray(f(m), dtype=float), t0_s=gt.t0_s)[0]
        assert ok.all(), (name, wm.check(np.asarray(f(m), float)[~ok][:3], t0_s=gt.t0_s).reasons)
    # Without the tolerances (the old 1e-9 m), the same round trips fail: the test has teeth.
    strict = WorldModel(sc, WorldConfig(pos_tol_m=1e-9, angle_tol_rad=0.0, speed_tol_mps=0.0))
    assert not strict.feasible_mask(np.round(m, 4), t0_s=gt.t0_s)[0].all()


def test_speed_column_edge(road):
    vmax = 15.0
    edge = vmax * (1 + REL) + 1e-9 + CFG.speed_tol_mps
    for dv, ok in ((-2e-6, True), (+2e-6, False)):
        v = edge + dv
        traj = [[0.0, 0.0, 0.0, vmax], [vmax * 0.25, 0.0, 0.0, v], [2 * vmax * 0.25, 0, 0, vmax]]
        assert ("kin.speed" not in codes(road, traj)) is ok, dv


def test_step_speed_edge(road):
    # The chord may be 2 pos_tol_m longer than the speed limit allows (each end off by pos_tol_m).
    edge = 15.0 * (1 + REL) * 0.25 + 1e-9 * 0.25 + 2 * CFG.pos_tol_m
    assert "kin.speed" not in codes(road, step(edge - 1e-7, 0.0, 15.0, 15.0))
    assert "kin.speed" in codes(road, step(edge + 1e-7, 0.0, 15.0, 15.0))


def test_accel_edge(road):
    dt = 0.25
    edge = 3.0 * (1 + REL) * dt + 1e-9 * dt + 2 * CFG.speed_tol_mps
    for dv, ok in ((-1e-7, True), (+1e-7, False)):
        v1 = 5.0 + edge + dv
        assert ("kin.accel" not in codes(road, step(0.5 * (5.0 + v1) * dt, 0.0, 5.0, v1))) is ok


def test_curvature_edge(road):
    # 2 sin(|dh|/2 - atol) <= kmax (chord + 2 pos_tol): a heading change that rounding of each
    # heading by angle_tol_rad can explain passes, a hair more is a real violation.
    c = 0.5
    half = math.asin(0.5 * 0.2 * (1 + REL) * (c + 2 * CFG.pos_tol_m)) + CFG.angle_tol_rad
    for d, ok in ((-1e-7, True), (+1e-7, False)):
        dh = 2 * (half + d)
        arc = c * (0.5 * dh) / math.sin(0.5 * dh)
        v = arc / 0.25
        assert ("kin.curvature" not in codes(road, step(c, dh, v, v))) is ok, d


def test_yaw_rate_edge(road):
    edge = 0.6 * (1 + REL) * 0.25 + 1e-12 * 0.25 + 2 * CFG.angle_tol_rad
    for d, ok in ((-1e-7, True), (+1e-7, False)):
        dh = edge + d
        c = 3.0  # curvature 2 sin(dh/2) / 3 m is far below 0.2 1/m
        v = c * (0.5 * dh) / math.sin(0.5 * dh) / 0.25
        assert ("kin.yaw_rate" not in codes(road, step(c, dh, v, v))) is ok, d


def test_circle_at_min_radius_rounded_passes_tighter_fails(road):
    r, v, dt, n = 5.0, 3.0, 0.25, 40
    th = v / r * dt * np.arange(n)
    traj = np.c_[r * np.cos(th), r * np.sin(th), th + np.pi / 2, np.full(n, v)]
    assert codes(road, np.round(traj, 4)) == []
    assert codes(road, traj.astype(np.float32)) == []
    tight = traj.copy()
    tight[:, :2] *= 0.99  # radius 4.95 m: 1 % tighter than the limit
    tight[:, 3] *= 0.99
    assert "kin.curvature" in codes(road, tight)


def test_positions_only_two_step_burst_is_rejected(road):
    # Rows [x, y] only: speed is derived as the mean of the adjacent step speeds, which averaged a
    # two-step burst at 1.3x the acceleration limit down to 0.975x; the step speeds themselves
    # change by dt times the mean of two consecutive accelerations, at most the limit.
    sc = road.scenario
    lim = sc.limits
    for factor, ok in ((1.3, False), (1.0, True), (0.9, True)):
        ctrl = np.zeros((1, 12, 2))
        ctrl[0, 4:6, 0] = factor * lim.max_accel_mps2
        # Integrated by hand (rollout would clip the burst to the limit).
        v = np.r_[5.0, 5.0 + np.cumsum(ctrl[0, :, 0] * sc.dt_s)]
        s = np.r_[0.0, np.cumsum(0.5 * (v[1:] + v[:-1]) * sc.dt_s)]
        xy = np.c_[s, np.zeros_like(s)][None]
        v_ = road.check(xy)
        assert ("kin.accel" not in v_.reasons[0]) is ok, (factor, v_.reasons[0])
        if not ok:
            # The 4-column form of the same burst is rejected too, and at the same step.
            four = road.check(np.c_[xy[0], np.zeros(len(s)), v][None])
            assert "kin.accel" in four.reasons[0]


def test_show_json_limits_carry_yaw_rate_and_decel():
    res = CliRunner().invoke(app, ["show", "T4", "--seed", "0", "--json"])
    assert res.exit_code == 0, res.output
    lim = json.loads(res.output)["limits"]
    sc = make_scenario("T4")
    assert lim["max_yaw_rate_radps"] == sc.limits.max_yaw_rate_radps
    assert lim["max_decel_mps2"] == sc.limits.max_decel_mps2
    assert {"max_speed_mps", "max_accel_mps2", "min_turn_radius_m"} <= set(lim)
