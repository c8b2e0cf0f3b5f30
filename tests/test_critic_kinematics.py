"""The critic's torch port of the kinematic model and its control parameterisation."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from trace_forecast.critic.torch_kin import (  # noqa: E402
    control_bounds,
    from_latent,
    parent_controls,
    rollout_torch,
    to_latent,
)
from trace_forecast.critic.toy import toy_scenario  # noqa: E402
from trace_forecast.sim.kinematics import rollout  # noqa: E402


@pytest.mark.parametrize("kind", ["marine", "road"])
def test_torch_rollout_matches_numpy(kind):
    sc = toy_scenario(kind)
    lim = sc.limits
    rng = np.random.default_rng(0)
    n, T = 64, 30
    init = np.c_[
        rng.uniform(20, 40, n),
        rng.uniform(-1, 1, n),
        rng.uniform(-3, 3, n),
        rng.uniform(0, lim.max_speed_mps, n),
    ]
    # Beyond the limits on purpose: both must clip the same way (accel, speed, curvature, yaw rate).
    u = np.stack(
        [
            rng.uniform(-2, 2, (n, T)) * lim.max_accel_mps2,
            rng.uniform(-2, 2, (n, T)) * lim.max_curvature_1pm,
        ],
        axis=-1,
    )
    ref = rollout(init, u, sc.dt_s, lim)
    got = rollout_torch(torch.tensor(init), torch.tensor(u), sc.dt_s, lim).numpy()
    assert got.shape == ref.shape
    np.testing.assert_allclose(got[..., :2], ref[..., :2], atol=1e-6)
    np.testing.assert_allclose(np.cos(got[..., 2] - ref[..., 2]), 1.0, atol=1e-9)
    np.testing.assert_allclose(got[..., 3], ref[..., 3], atol=1e-9)


def test_torch_rollout_has_gradients():
    sc = toy_scenario("marine")
    u = torch.zeros(2, 10, 2, dtype=torch.float64, requires_grad=True)
    init = torch.tensor([[0.0, 0.0, 0.0, 0.5], [0.0, 0.0, 1.0, 0.5]], dtype=torch.float64)
    rollout_torch(init, u, sc.dt_s, sc.limits)[:, -1, 1].sum().backward()
    assert torch.isfinite(u.grad).all() and u.grad[..., 1].abs().sum() > 0


def test_parent_controls_invert_rollout_and_latent_roundtrip():
    sc = toy_scenario("marine")
    lim = sc.limits
    rng = np.random.default_rng(1)
    u = np.stack(
        [
            rng.uniform(-0.5, 0.5, (8, 30)) * lim.max_accel_mps2,
            rng.uniform(-0.5, 0.5, (8, 30)) * lim.max_curvature_1pm,
        ],
        axis=-1,
    )
    init = np.tile([10.0, 10.0, 0.3, 0.6], (8, 1))
    tr = rollout(init, u, sc.dt_s, lim)
    u_back = parent_controls(tr, sc.dt_s)
    np.testing.assert_allclose(rollout(init, u_back, sc.dt_s, lim), tr, atol=1e-9)
    c, h = control_bounds(lim)
    np.testing.assert_allclose(from_latent(to_latent(u_back, c, h), c, h), u_back, atol=1e-9)
    # Any latent maps inside the limits.
    z = rng.normal(0, 10, (100, 2))
    v = from_latent(z, c, h)
    assert (v[:, 0] <= lim.max_accel_mps2).all() and (v[:, 0] >= -lim.max_decel_mps2).all()
    assert (np.abs(v[:, 1]) <= lim.max_curvature_1pm).all()
