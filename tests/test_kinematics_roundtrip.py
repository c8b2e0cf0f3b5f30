"""The one kinematic model's inverse: ``invert(rollout(x0, u)) == clip(u)`` (hypothesis properties).

``clip(u)`` is what :func:`trace_forecast.kinematics.step` actually applies from each state
(:func:`~trace_forecast.kinematics.clip_controls`); steps shorter than ``MIN_ARC_M`` carry no
measurable turn and invert to curvature 0.
"""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from trace_forecast import kinematics as kin
from trace_forecast.scenario.scenario import Limits


@st.composite
def limits_st(draw) -> Limits:
    vmax = draw(st.floats(1.0, 30.0))
    return Limits(
        max_speed_mps=vmax,
        min_speed_mps=draw(st.sampled_from([0.0, 0.0, 0.2 * vmax])),
        max_accel_mps2=draw(st.floats(0.2, 5.0)),
        max_decel_mps2=draw(st.floats(0.2, 8.0)),
        min_turn_radius_m=draw(st.floats(1.0, 80.0)),
        # |dh| per step <= max yaw rate * dt < pi: the wrapped heading difference is unambiguous.
        max_yaw_rate_radps=draw(st.floats(0.05, 2.0)),
    )


@st.composite
def case(draw):
    lim = draw(limits_st())
    dt = draw(st.sampled_from([0.1, 0.25, 0.5]))
    T = draw(st.integers(1, 12))
    B = draw(st.integers(1, 4))
    x0 = np.stack(
        [
            draw(arrays(float, B, elements=st.floats(-500, 500))),
            draw(arrays(float, B, elements=st.floats(-500, 500))),
            draw(arrays(float, B, elements=st.floats(-math.pi, math.pi, exclude_max=True))),
            draw(arrays(float, B, elements=st.floats(lim.min_speed_mps, lim.max_speed_mps))),
        ],
        axis=1,
    )
    # Controls up to twice the limits, so the clips (accel, speed bounds, turn, yaw rate) bind.
    acc = draw(
        arrays(float, (B, T), elements=st.floats(-2 * lim.max_decel_mps2, 2 * lim.max_accel_mps2))
    )
    kap = draw(
        arrays(
            float,
            (B, T),
            elements=st.floats(-2 * lim.max_curvature_1pm, 2 * lim.max_curvature_1pm),
        )
    )
    return x0, np.stack([acc, kap], axis=-1), dt, lim


def _clipped(states: np.ndarray, u: np.ndarray, dt: float, lim: Limits) -> np.ndarray:
    """The controls the model applied at each step, from the speed it started that step with."""
    out = np.empty_like(u)
    for k in range(u.shape[1]):
        a, c = kin.clip_controls(states[:, k, 3], u[:, k, 0], u[:, k, 1], dt, lim)
        out[:, k, 0], out[:, k, 1] = a, c
    return out


@settings(max_examples=200, deadline=None)
@given(case())
def test_invert_of_rollout_is_the_clipped_controls(c):
    x0, u, dt, lim = c
    states = kin.rollout(x0, u, dt, lim)
    back = kin.invert(states, dt)
    want = _clipped(states, u, dt, lim)
    assert back.shape == u.shape
    # Acceleration: exact up to the rounding of v1 = v0 + a dt (speeds <= 30 m/s).
    np.testing.assert_allclose(back[..., 0], want[..., 0], rtol=0, atol=1e-10)
    s = 0.5 * (states[:, :-1, 3] + states[:, 1:, 3]) * dt  # each step's arc length [m]
    # Curvature: where the step moves, dh / s; the heading's rounding (~1e-15 rad) over s.
    moving = s > 1e-3
    np.testing.assert_allclose(back[..., 1][moving], want[..., 1][moving], rtol=1e-9, atol=1e-10)
    # Below MIN_ARC_M there is no measurable turn: curvature 0, not noise / s.
    still = s <= kin.MIN_ARC_M
    assert np.all(back[..., 1][still] == 0.0)


@settings(max_examples=100, deadline=None)
@given(case())
def test_rollout_of_inverted_controls_reproduces_the_trajectory(c):
    x0, u, dt, lim = c
    states = kin.rollout(x0, u, dt, lim)
    again = kin.rollout(states[:, 0], kin.invert(states, dt), dt, lim)
    np.testing.assert_allclose(again[..., :2], states[..., :2], rtol=0, atol=1e-6)
    np.testing.assert_allclose(again[..., 3], states[..., 3], rtol=0, atol=1e-9)
    dh = kin.wrap(again[..., 2] - states[..., 2])
    np.testing.assert_allclose(dh, 0.0, atol=1e-8)


def test_invert_is_local_so_joined_pieces_invert_like_the_whole():
    """Each control depends on its own two states: inverting a node + continuation joined at a
    shared state equals joining the two inversions, bit for bit (what Proposal.controls relies
    on when a tree concatenates segments)."""
    rng = np.random.default_rng(3)
    lim = Limits(15.0, 0.0, 3.0, 6.0, 5.0, 1.0)
    x0 = np.array([[0.0, 0.0, 0.3, 8.0]])
    tr = kin.rollout(x0, rng.normal(0, [2.0, 0.1], (1, 20, 2)), 0.25, lim)[0]
    whole = kin.invert(tr, 0.25)
    head, tail = tr[:8], tr[7:]
    joined = np.concatenate([kin.invert(head, 0.25), kin.invert(tail, 0.25)])
    assert joined.tobytes() == whole.tobytes()


def test_one_tolerance_everywhere():
    """Every stage's state → control conversion is the one inverse (same tolerance, same values)."""
    from trace_forecast.critic.torch_kin import parent_controls
    from trace_forecast.propose.manoeuvres import invert_controls
    from trace_forecast.reasoning.base import controls_of

    rng = np.random.default_rng(0)
    tr = np.cumsum(rng.normal(0, 0.3, (3, 9, 4)), axis=1)
    tr[0, 3:5, 3] = 0.0  # standing still
    tr[1, 2:4, 3] = 5e-7 / 0.25  # a step of ~0.5 µm: below MIN_ARC_M → curvature 0
    want = kin.invert(tr, 0.25)
    assert np.all(want[1, 2:3, 1] == 0.0)
    for got in (controls_of(tr, 0.25), parent_controls(tr, 0.25)):
        assert got.tobytes() == want.tobytes()
    assert np.stack([invert_controls(t, 0.25) for t in tr]).tobytes() == want.tobytes()


@settings(max_examples=300, deadline=None)
@given(st.floats(-1e4, 1e4, allow_nan=False))
def test_numba_wrap_is_numpy_wrap_bit_for_bit(a):
    from trace_forecast.sim._kernels import wrap as wrap_nb

    assert float(kin.wrap(a)) == wrap_nb(a)
    w = float(kin.wrap(a))
    assert -math.pi <= w < math.pi


def test_wrap_edges():
    assert float(kin.wrap(math.pi)) == -math.pi  # [-pi, pi): +pi maps to -pi
    assert float(kin.wrap(-math.pi)) == -math.pi
    assert float(kin.wrap(3 * math.pi / 2)) == -math.pi / 2
    np.testing.assert_allclose(kin.wrap(np.array([7.0, -7.0])), [7 - 2 * math.pi, 2 * math.pi - 7])


def test_sim_kinematics_reexports_the_one_model():
    from trace_forecast.sim import kinematics as old

    assert old.rollout is kin.rollout and old.arc_step is kin.step
    assert old.wrap_angle is kin.wrap and old.derive_states is kin.derive_states


def test_max_waypoint_distance_equals_max_of_norms_bitwise():
    rng = np.random.default_rng(1)
    a, b = rng.normal(0, 50, (5, 7, 4)), rng.normal(0, 50, (3, 7, 4))
    want = np.max(np.linalg.norm(a[:, None, :, :2] - b[None, :, :, :2], axis=-1), axis=-1)
    assert kin.max_waypoint_distance(a, b).tobytes() == want.tobytes()
