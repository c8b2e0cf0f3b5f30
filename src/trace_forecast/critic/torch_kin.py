"""A differentiable torch port of :func:`trace_forecast.kinematics.step` and the control
parameterisation of the critic's offsets.

The critic never moves waypoints directly: it offsets the parent's per-step controls
(acceleration, curvature) and re-integrates them with the one kinematic model, so every
counterfactual is kinematically feasible by construction and ``Ξ* − Ξ`` is the state offset δ of
the paper. Offsets are added in a squashed space (``u = c + r·tanh(atanh((u_parent − c)/r) + o)``)
so the controls stay inside the acceleration and curvature limits with non-zero gradients; the
speed-dependent clips of ``arc_step`` (speed bounds, yaw rate) are applied exactly as there.
"""

from __future__ import annotations

import math

import numpy as np

from ..kinematics import invert

_SQUASH_MAX = 0.98  # parent controls at the limit map to atanh(0.98) ≈ 2.3, not infinity


def parent_controls(states: np.ndarray, dt_s: float) -> np.ndarray:
    """Invert the arc model: states ``(B, T, 4)`` → controls ``(B, T-1, 2)`` [m/s², 1/m].

    :func:`trace_forecast.kinematics.invert` (the one inverse, one tolerance): exact for
    trajectories made by :func:`~trace_forecast.kinematics.rollout`; for others it is the control
    sequence that reproduces their speeds and headings.
    """
    return invert(states, dt_s)


def control_bounds(limits) -> tuple[np.ndarray, np.ndarray]:
    """Centre and half-range ``(2,)`` of the squashed control space [accel m/s², curvature 1/m]."""
    lo = np.array([-limits.max_decel_mps2, -limits.max_curvature_1pm])
    hi = np.array([limits.max_accel_mps2, limits.max_curvature_1pm])
    return 0.5 * (hi + lo), 0.5 * (hi - lo)


def to_latent(u: np.ndarray, centre: np.ndarray, half: np.ndarray) -> np.ndarray:
    """Controls → the unbounded latent space the offsets are added in."""
    return np.arctanh(np.clip((u - centre) / half, -_SQUASH_MAX, _SQUASH_MAX))


def from_latent(z, centre, half):
    """Latent → controls (torch or numpy)."""
    try:
        import torch

        if isinstance(z, torch.Tensor):
            return centre + half * torch.tanh(z)
    except ImportError:  # numpy path works without torch
        pass
    return centre + half * np.tanh(z)


def _st_clamp(x, lo, hi):
    """Clamp in the forward pass, identity gradient in the backward pass (straight-through).

    With a plain clamp a head that has braked to a standstill (speed bound active) or turns at the
    yaw-rate limit gets no gradient and stays there; the forward values are exactly arc_step's.
    """
    import torch

    c = torch.maximum(torch.minimum(x, hi), lo)
    return x + (c - x).detach()


def rollout_torch(initial, controls, dt_s: float, limits):
    """Differentiable :func:`~trace_forecast.kinematics.rollout`.

    Args:
        initial: ``(N, 4)`` tensor [x m, y m, heading rad, speed m/s].
        controls: ``(N, T, 2)`` tensor [accel m/s², curvature 1/m].

    Returns:
        ``(N, T + 1, 4)`` tensor, the initial state first.
    """
    import torch

    x, y, h, v = initial.unbind(-1)
    out = [initial]
    kmax = limits.max_curvature_1pm
    for k in range(controls.shape[1]):  # time only; vectorised over the batch
        a = controls[:, k, 0]
        lo = torch.clamp((limits.min_speed_mps - v) / dt_s, min=-limits.max_decel_mps2)
        hi = torch.clamp((limits.max_speed_mps - v) / dt_s, max=limits.max_accel_mps2)
        a = _st_clamp(a, lo, hi)
        v1 = v + a * dt_s
        s = 0.5 * (v + v1) * dt_s
        vmean = torch.clamp(0.5 * (v + v1), min=1e-9)
        kl = torch.clamp(limits.max_yaw_rate_radps / vmean, max=kmax)
        kap = _st_clamp(controls[:, k, 1], -kl, kl)
        dh = kap * s
        # The chord branch below 1e-6 rad (numpy's step: 1e-9 rad). Left as the shipped
        # checkpoint was trained and evaluated: the chord and the arc formula differ by
        # ~s·dh²/24 there (< 1e-12 m), but changing it moves the critic's outputs by rounding.
        small = dh.abs() < 1e-6
        ksafe = torch.where(small, torch.ones_like(kap), kap)
        dx = torch.where(
            small, s * torch.cos(h + 0.5 * dh), (torch.sin(h + dh) - torch.sin(h)) / ksafe
        )
        dy = torch.where(
            small, s * torch.sin(h + 0.5 * dh), (torch.cos(h) - torch.cos(h + dh)) / ksafe
        )
        x, y = x + dx, y + dy
        h = torch.remainder(h + dh + math.pi, 2 * math.pi) - math.pi
        v = v1
        out.append(torch.stack([x, y, h, v], dim=-1))
    return torch.stack(out, dim=1)
