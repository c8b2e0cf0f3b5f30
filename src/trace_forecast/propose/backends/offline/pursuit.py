"""Rolling candidates out: one closed-loop integrator over the project's one kinematic model.

Pure pursuit along each candidate's route at its lateral offset, speed toward its reference
profile, or open-loop course alterations / replayed controls; every step is
:func:`trace_forecast.kinematics.step` under the candidate's *believed* limits (``slop``).
Vectorised over the candidates; the only Python loop is over time steps.
"""

from __future__ import annotations

import numpy as np

from ....kinematics import arc_step, invert, wrap_angle
from ....scenario.scenario import Limits
from .candidates import Candidates, F
from .prior import PRIOR
from .scene import SceneContext

_PU = PRIOR.pursuit


def smoothstep(u: np.ndarray) -> np.ndarray:
    u = np.clip(u, 0.0, 1.0)
    return u * u * (3.0 - 2.0 * u)


def believed_limits(limits: Limits, slop: np.ndarray) -> Limits:
    """The limits a candidate "believes", per candidate ``(M,)`` arrays (slop 1 = the true ones).

    ``arc_step`` only uses elementwise numpy on the Limits fields, so (M,) arrays broadcast over
    the batch; this keeps the proposer on the project's one kinematic model.
    """
    return Limits(
        max_speed_mps=limits.max_speed_mps * (1.0 + _PU.believed_speed_slop * (slop - 1.0)),
        min_speed_mps=np.full_like(slop, limits.min_speed_mps),
        max_accel_mps2=limits.max_accel_mps2 * slop,
        max_decel_mps2=limits.max_decel_mps2 * slop,
        min_turn_radius_m=limits.min_turn_radius_m / slop,
        max_yaw_rate_radps=limits.max_yaw_rate_radps * slop,
    )  # type: ignore[arg-type]


def simulate(
    ctx: SceneContext, cand: Candidates, horizon: int, dt_s: float, limits: Limits
) -> np.ndarray:
    """Roll the candidates out from ``ctx.start``: ``(M, horizon + 1, 4)`` states."""
    M = len(cand)
    R = len(ctx.routes)
    # Routes padded to a common length (repeating the last point gives zero-length segments).
    P = max(len(r.points) for r in ctx.routes)
    pts = np.stack(
        [np.vstack([r.points, np.repeat(r.points[-1:], P - len(r.points), 0)]) for r in ctx.routes]
    )
    seg_a, seg_b = pts[:, :-1], pts[:, 1:]
    seg_d = seg_b - seg_a
    seg_len = np.linalg.norm(seg_d, axis=2)
    cum = np.concatenate([np.zeros((R, 1)), np.cumsum(seg_len, axis=1)], axis=1)
    ri = cand.route
    A, D, L2, C = seg_a[ri], seg_d[ri], np.maximum(seg_len[ri] ** 2, 1e-12), cum[ri]
    PT = pts[ri]

    def project(xy: np.ndarray):
        u = np.clip(np.einsum("msk,msk->ms", xy[:, None] - A, D) / L2, 0.0, 1.0)
        q = A + u[..., None] * D
        d2 = np.sum((xy[:, None] - q) ** 2, axis=2)
        j = np.argmin(d2, axis=1)
        m = np.arange(M)
        s = C[m, j] + u[m, j] * np.sqrt(L2[m, j])
        tang = D[m, j] / np.sqrt(L2[m, j])[:, None]
        cross = tang[:, 0] * (xy[:, 1] - q[m, j, 1]) - tang[:, 1] * (xy[:, 0] - q[m, j, 0])
        return s, cross

    def point_at(s: np.ndarray):
        j = np.clip(np.sum(C <= s[:, None], axis=1) - 1, 0, P - 2)
        m = np.arange(M)
        u = np.clip((s - C[m, j]) / np.sqrt(L2[m, j]), 0.0, 1.0)
        tang = D[m, j] / np.sqrt(L2[m, j])[:, None]
        return PT[m, j] + u[:, None] * D[m, j], tang

    x0 = np.repeat(ctx.start[None], M, axis=0)
    v0 = float(ctx.start[3])
    _, off0 = project(x0[:, :2])
    bl = believed_limits(limits, cand.slop)
    nominal_la = np.maximum(
        limits.min_turn_radius_m * _PU.lookahead_turn_radii,
        _PU.lookahead_speed_s * np.maximum(v0, _PU.min_speed_fraction * limits.max_speed_mps),
    )
    la_m = nominal_la * cand.lookahead
    tf = np.arange(horizon + 1) / horizon  # time fraction of each waypoint
    prog = smoothstep(
        (tf[None] - cand.t_on[:, None]) / np.maximum(cand.ramp[:, None], 1e-3)
    )  # (M, H+1)
    v_start = v0 + (cand.dv0_mps if cand.dv0_mps is not None else 0.0)
    v_ref = np.clip(np.reshape(v_start, (-1, 1)) + cand.dv_mps[:, None] * prog, 0.0, None)
    off_ref = off0[:, None] + (cand.offset_m - off0)[:, None] * prog
    # Open-loop alterations: heading rate spread over the ramp (curvature from it below).
    dprog = np.diff(prog, axis=1)  # (M, H)
    route_mode = ~np.isin(cand.family, [F["alter_starboard"], F["alter_port"], F["imitate"]])
    imitate = cand.family == F["imitate"]

    out = np.empty((M, horizon + 1, 4))
    out[:, 0] = x0
    for k in range(horizon):  # time only; vectorised over candidates
        st = out[:, k]
        accel = (v_ref[:, k + 1] - st[:, 3]) / dt_s
        s, _ = project(st[:, :2])
        la_k = np.maximum(la_m, 1e-3)
        tgt, tang = point_at(s + la_k)
        normal = np.stack([-tang[:, 1], tang[:, 0]], axis=1)
        tgt = tgt + off_ref[:, k + 1, None] * normal
        vec = tgt - st[:, :2]
        alpha = wrap_angle(np.arctan2(vec[:, 1], vec[:, 0]) - st[:, 2])
        kappa_pp = 2.0 * np.sin(alpha) / np.maximum(np.hypot(vec[:, 0], vec[:, 1]), 1e-3)
        arc = np.maximum(0.5 * (st[:, 3] + np.clip(v_ref[:, k + 1], 0, None)) * dt_s, 1e-6)
        kappa_open = cand.turn_rad * dprog[:, k] / arc
        kappa = np.where(route_mode, kappa_pp, kappa_open)
        if imitate.any():
            accel = np.where(imitate, cand.controls[:, k, 0], accel)
            kappa = np.where(imitate, cand.controls[:, k, 1], kappa)
        out[:, k + 1] = arc_step(st, accel, kappa, dt_s, bl)
    return out


def invert_controls(traj: np.ndarray, dt_s: float) -> np.ndarray:
    """Per-step (accel m/s², curvature 1/m) of a trajectory ``(T, 4)``: the arc model's inverse
    (:func:`trace_forecast.kinematics.invert`)."""
    return invert(traj, dt_s)
