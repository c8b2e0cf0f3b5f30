"""Re-timing: the same path driven with another speed profile (TRACE's along-track exploration).

On a road, a control-space perturbation of a fast trajectory drifts sideways by about
``v² · δκ · t²/2`` and leaves the lane (measured on T5: 10 % of the perturbations of the
generator's own forecasts stay feasible at the smallest σ, the feasible ones slower), so the
exploration filled Γ†'s along-track spread with stops. Re-timing keeps a feasible path's shape —
the heading as a function of distance travelled, which the arc model ties to its curvature — and
changes only how fast it is driven: the direction of the future a driver chooses most freely
(keep speed, speed up, brake). Beyond the end of its path a faster trajectory goes straight.
"""

from __future__ import annotations

import numpy as np

from ..kinematics import invert, limits_vector


def retime(
    base: np.ndarray,
    accel_mps2: np.ndarray,
    dt_s: float,
    limits: object,
    pick: np.ndarray | None = None,
) -> np.ndarray:
    """``base (B, T + 1, 4)`` driven with the accelerations ``accel_mps2 (M, T)`` [m/s²] along the
    same path: ``(M, T + 1, 4)`` from the same start states, through the arc model's rollout (so
    the limits clip the controls exactly as for every other trajectory; where the yaw-rate limit
    clips a turn at the higher speed, the result leaves the path and the world model judges it).
    ``pick (M,)``: the base each profile drives (default ``arange(B)``, then ``M = B``).

    The curvature of each new step is the base's heading change over the arc length that step
    covers, divided by its length (the base's heading is piecewise linear in arc length: constant
    curvature per step). The new speeds follow the profile clipped to the acceleration limits and
    the speed bounds, as the rollout clips them.
    """
    base = np.asarray(base, float)
    accel = np.asarray(accel_mps2, float)
    B, T1, _ = base.shape
    pick = np.arange(B) if pick is None else np.asarray(pick, int)
    M = len(pick)
    if M == 0:
        return np.empty((0, T1, 4))
    # Per base (B of them, usually far fewer than M): arc length and heading change along it.
    kb = invert(base, dt_s)[..., 1]  # (B, T) curvature [1/m] per base step
    vb = base[..., 3]
    sb = 0.5 * (vb[:, :-1] + vb[:, 1:]) * dt_s  # (B, T) step lengths [m]
    S = np.zeros((B, T1))
    np.cumsum(sb, axis=1, out=S[:, 1:])
    H = np.zeros((B, T1))
    np.cumsum(kb * sb, axis=1, out=H[:, 1:])
    from ._retime_kernel import retime_paths

    # The rest per sample, in one numba pass (the speeds, the base's heading at each new arc
    # length, the rollout's own step).
    return retime_paths(
        S,
        H,
        np.ascontiguousarray(base[pick, 0]),
        pick.astype(np.int64),
        np.ascontiguousarray(accel),
        float(dt_s),
        limits_vector(limits),
    )


def speed_profiles(
    rng: np.random.Generator, m: int, n_steps: int, max_accel_mps2: float
) -> np.ndarray:
    """``m`` piecewise-constant acceleration profiles ``(m, n_steps)`` [m/s²]: three pieces split at
    two uniform cut points, each piece's acceleration uniform over ``± max_accel_mps2`` (the same
    range both ways, so speeding up is as likely as braking)."""
    cuts = np.sort(rng.uniform(0, 1, (m, 2)), axis=1)
    a = rng.uniform(-1.0, 1.0, (m, 3)) * float(max_accel_mps2)
    t = (np.arange(n_steps) + 0.5) / n_steps
    piece = (t[None, :] >= cuts[:, :1]).astype(int) + (t[None, :] >= cuts[:, 1:]).astype(int)
    return np.take_along_axis(a, piece, axis=1)
