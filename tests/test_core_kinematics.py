"""The kinematic model against closed-form answers, and the light core import."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from trace_forecast.scenario.scenario import Limits
from trace_forecast.sim.kinematics import derive_states, rollout, rollout_compiled, wrap_angle

CAR = Limits(
    max_speed_mps=30.0,
    min_speed_mps=0.0,
    max_accel_mps2=3.0,
    max_decel_mps2=3.0,
    min_turn_radius_m=5.0,
    max_yaw_rate_radps=10.0,
)


def test_straight_line_constant_speed():
    # 2 s at 20 m/s -> 40 m.
    s0 = np.array([[0.0, 0.0, 0.0, 20.0]])
    out = rollout(s0, np.zeros((1, 4, 2)), 0.5, CAR)
    assert out.shape == (1, 5, 4)
    np.testing.assert_allclose(out[0, -1], [40.0, 0.0, 0.0, 20.0], atol=1e-12)


def test_constant_acceleration_distance():
    # From rest at 3 m/s^2 for 2 s: v = 6 m/s, s = a t^2 / 2 = 6 m.
    out = rollout(np.array([[0.0, 0.0, 0.0, 0.0]]), np.tile([3.0, 0.0], (1, 4, 1)), 0.5, CAR)
    np.testing.assert_allclose(out[0, -1, [0, 3]], [6.0, 6.0], atol=1e-12)


def test_full_circle_at_min_radius_closes():
    r, v = 5.0, 5.0
    steps = 40
    dt = 2 * math.pi * r / v / steps
    ctrl = np.tile([0.0, 1.0 / r], (1, steps, 1))
    out = rollout(np.array([[0.0, 0.0, 0.0, v]]), ctrl, dt, CAR)
    np.testing.assert_allclose(out[0, -1, :2], [0.0, 0.0], atol=1e-9)
    # Every waypoint lies on the circle centred at (0, r).
    np.testing.assert_allclose(np.hypot(out[0, :, 0], out[0, :, 1] - r), r, atol=1e-9)


def test_controls_are_clipped_to_limits():
    out = rollout(np.array([[0.0, 0.0, 0.0, 29.0]]), np.tile([10.0, 1.0], (1, 3, 1)), 1.0, CAR)
    assert out[0, :, 3].max() <= CAR.max_speed_mps + 1e-12
    dv = np.diff(out[0, :, 3])
    assert np.all(np.abs(dv) <= CAR.max_accel_mps2 + 1e-12)


def test_compiled_rollout_matches_numpy_rollout():
    # Random controls well past every limit (accel, curvature, yaw rate, speed bounds), straight
    # steps included, so each clip and the small-angle branch are exercised.
    rng = np.random.default_rng(3)
    n, steps = 400, 30
    init = np.column_stack(
        [rng.normal(0, 50, (n, 2)), rng.uniform(-np.pi, np.pi, n), rng.uniform(0, 30, n)]
    )
    ctrl = np.stack([rng.normal(0, 4, (n, steps)), rng.normal(0, 0.3, (n, steps))], axis=-1)
    ctrl[: n // 4, :, 1] = 0.0
    want = rollout(init, ctrl, 0.25, CAR)
    got = rollout_compiled(init, ctrl, 0.25, CAR)
    np.testing.assert_allclose(got, want, atol=1e-12, rtol=0)
    with pytest.raises(ValueError, match="controls must be"):
        rollout_compiled(init, ctrl[:-1], 0.25, CAR)


def test_derive_states_recovers_circle_heading_and_speed():
    r, v, dt, steps = 10.0, 4.0, 0.5, 20
    out = rollout(np.array([[0.0, 0.0, 0.3, v]]), np.tile([0.0, 1 / r], (1, steps, 1)), dt, CAR)
    d = derive_states(out[..., :2], dt)
    np.testing.assert_allclose(wrap_angle(d[0, :, 2] - out[0, :, 2]), 0.0, atol=1e-9)
    # Chord speed is slightly below arc speed: within the sagitta factor.
    chord_factor = math.sin(v * dt / (2 * r)) / (v * dt / (2 * r))
    np.testing.assert_allclose(d[0, :, 3], v * chord_factor, rtol=1e-9)


def test_rollout_rejects_bad_shapes():
    with pytest.raises(ValueError, match=r"\(B, T, 2\)"):
        rollout(np.zeros((2, 4)), np.zeros((3, 5, 2)), 0.5, CAR)


def test_core_import_stays_light():
    code = (
        "import sys, trace_forecast, trace_forecast.core, trace_forecast.scenario;"
        "heavy = [m for m in ('torch', 'matplotlib', 'openai', 'anthropic', 'ray') if m in sys.modules];"
        "print(','.join(heavy))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""
