"""In-context adaptation from ``request.memory`` only (never the world model, never Γ*).

Candidates near rejected examples are down-weighted by a kernel, near feasible examples and edge
cases up-weighted; feasible examples and edge cases are imitated (their controls replayed from
the node); reason codes temper the prior; a Beta posterior per family fades a family whose
look-alikes keep being rejected; the k answers are drawn repelling near-duplicates. The numbers
are the prior file's (``feedback:``, ``tempering:``, ``imitation:``, ``family_posterior:``,
``selection:``).
"""

from __future__ import annotations

import numpy as np

from ....core import FeedbackExample
from ....kinematics import max_waypoint_distance
from .candidates import Candidates, F
from .prior import PRIOR
from .pursuit import invert_controls
from .scene import SceneContext

_FB, _TM, _IM = PRIOR.feedback, PRIOR.tempering, PRIOR.imitation
KERNEL_FRACTION = _FB.kernel_fraction  # kernel bandwidth as a fraction of the nominal path length
REJECT_STRENGTH = _FB.reject_strength  # a candidate on top of a rejected example keeps 10 %
FEASIBLE_GAIN = _FB.feasible_gain  # ... on top of a feasible example gets x3
EDGE_GAIN = _FB.edge_gain  # ... on top of an edge case gets x4
DUPLICATE_FRACTION = _FB.duplicate_fraction  # closer than this (x path length): the same proposal
DUPLICATE_DAMPING = _FB.duplicate_damping  # weight taken off a near-copy of a good example
TRANSFER_REASONS = _FB.transfer_reasons  # lessons that transfer to other nodes (shape-based)


def _checkpoints(n: int) -> np.ndarray:
    c = _FB.checkpoints
    return np.unique(np.clip(np.round(np.linspace(n / c, n, c)).astype(int), 1, n))


def _to_start_frame(traj: np.ndarray) -> np.ndarray:
    """Positions ``(..., T, 2)`` relative to the first state, rotated so its heading is +x."""
    p = traj[..., :2] - traj[..., :1, :2]
    h = traj[..., :1, 2]
    c, s = np.cos(h), np.sin(h)
    return np.stack([c * p[..., 0] + s * p[..., 1], -s * p[..., 0] + c * p[..., 1]], axis=-1)


def kernel(
    cands: np.ndarray,
    example: np.ndarray,
    scale_m: float,
    relative: bool,
    fraction: float = KERNEL_FRACTION,
) -> np.ndarray:
    """Gaussian kernel ``(M,)`` between candidates ``(M, H+1, 4)`` and one example ``(T, 4)``.

    Distance = the largest position gap at four checkpoints of the common time prefix (the
    coverage metric's max-over-time, coarsened); ``relative`` compares shapes in each
    trajectory's own start frame, so a lesson (e.g. "a port turn here breaks Rule 14") transfers
    to other nodes, while the absolute one is about places (an obstacle, a restricted zone).
    """
    n = min(cands.shape[1], len(example)) - 1
    if n < 1:
        return np.zeros(len(cands))
    idx = _checkpoints(n)
    if relative:
        a, b = _to_start_frame(cands[:, : n + 1])[:, idx], _to_start_frame(example[: n + 1])[idx]
    else:
        a, b = cands[:, idx, :2], example[idx, :2]
    d = max_waypoint_distance(a, b[None])[:, 0]
    h = fraction * scale_m
    return np.exp(-0.5 * (d / h) ** 2)


def _usable(examples: list[FeedbackExample]) -> list[FeedbackExample]:
    """Memory examples it can read: finite ``(T >= 2, 4)`` trajectories (others are ignored)."""
    out = []
    for e in examples:
        t = np.asarray(e.trajectory, dtype=float)
        if t.ndim == 2 and t.shape[0] >= 2 and t.shape[1] == 4 and np.all(np.isfinite(t)):
            out.append(e)
    return out


def _tempering(rejected: list[FeedbackExample]) -> dict:
    """Reason codes in the memory temper the prior (global lessons, not tied to a place)."""

    def count(pred) -> int:
        return sum(any(pred(r) for r in e.reasons) for e in rejected)

    n_kin = count(lambda r: r.startswith("kin."))
    n_map = count(lambda r: r.startswith("map."))
    n_lat = count(lambda r: r in _TM.lateral_reasons)
    n_port = count(lambda r: r in _TM.port_reasons)  # "do not turn to port"
    n_left = count(lambda r: r in _TM.left_reasons)  # keep right
    return {
        # "too tight / too hard" was rejected: respect the limits
        "p_sloppy": _TM.p_sloppy * _TM.p_sloppy_decay**n_kin,
        "slop_max": 1.0 + _TM.slop_extra * _TM.slop_decay**n_kin,
        "lookahead_max": 1.0 + _TM.lookahead_extra * _TM.lookahead_decay**n_map,  # cut corners less
        "offset_scale": _TM.offset_decay**n_lat,  # shift less far sideways
        "family_scale": {
            "alter_port": _TM.port_decay**n_port,
            "shift_port": _TM.port_decay**n_port * _TM.left_decay**n_left,
        },
    }


def _imitations(
    feasible, edges, ctx: SceneContext, rng, H: int, dt: float, pool: int, limits, fp_width_m: float
) -> Candidates | None:
    """Replay the controls of feasible examples and edge cases from the node, jittered."""
    good = [(e, _IM.feasible_weight) for e in feasible] + [(e, _IM.edge_weight) for e in edges]
    if not good:
        return None
    mass = sum(g for _, g in good)
    share = (
        _IM.max_share * mass / (mass + _IM.half_share_mass)
    )  # the more good examples in context, the more it imitates
    n_each = _IM.copies
    ctrl, prior = [], []
    for ex, g in good:
        u = invert_controls(np.asarray(ex.trajectory, float), dt)
        # Continue past the example's end straight on at constant speed.
        u = u[:H] if len(u) >= H else np.vstack([u, np.zeros((H - len(u), 2))])
        # A coherent variation per copy (a constant control offset), the first copy exact.
        # Sized so the copies end about `lat_m` apart sideways and `lon_m` along the path.
        s_m = (
            max(float(ctx.start[3]), PRIOR.path_scale.min_speed_fraction * limits.max_speed_mps)
            * H
            * dt
        )
        hw = ctx.routes[0].lane_half_width_m
        room_m = hw - 0.5 * fp_width_m if np.isfinite(hw) else _IM.open_water_room_m
        lat_m = min(
            _IM.lat_fraction * s_m + _IM.lat_base_m,
            _IM.lat_room_fraction * max(room_m, _IM.min_room_m),
        )
        lon_m = _IM.lon_fraction * s_m + _IM.lon_base_m
        # Constant offsets that move the end by lon_m / lat_m: a t²/2 along, kappa s²/2 across.
        d_acc = rng.normal(0.0, 2.0 * lon_m / (H * dt) ** 2, n_each)
        d_kap = rng.normal(0.0, 2.0 * lat_m / s_m**2, n_each)
        ctrl.append(u[None] + np.stack([d_acc, d_kap], axis=1)[:, None, :])
        prior.append(np.full(n_each, g))
    controls = np.concatenate(ctrl)
    prior = np.concatenate(prior)
    prior = prior / prior.sum() * share / (1.0 - share) * pool  # imitation's share of the mass
    m = len(controls)
    z, one = np.zeros(m), np.ones(m)
    return Candidates(
        np.full(m, F["imitate"]), np.zeros(m, int), z, z, z, z, one, one, one, prior, controls
    )


def _family_factor(cands: Candidates, traj, rejected, good, scale_m: float) -> np.ndarray:
    """Tempering the family mixture toward the feedback: a Beta posterior of each family's
    acceptance, with every example softly assigned to the families whose candidates resemble it
    (responsibilities from a wide kernel, as in an EM step). A family whose look-alikes keep being
    rejected ("veering across the kerb") fades as a whole, not only near the examples."""
    fams = np.unique(cands.family)
    if not (rejected or good) or len(fams) < 2:
        return np.ones(len(cands))
    onehot = (cands.family[:, None] == fams[None]).astype(float)  # (M, F)
    fp = PRIOR.family_posterior

    def counts(group) -> np.ndarray:
        c = np.zeros(len(fams))
        for e in group:
            ex = np.asarray(e.trajectory, float)
            k = np.maximum(
                kernel(traj, ex, fp.bandwidth_scale * scale_m, relative=True),
                kernel(traj, ex, fp.bandwidth_scale * scale_m, relative=False),
            )
            if k.sum() > 1e-12:
                c += (k @ onehot) / k.sum()
        return c

    rej, acc = counts(rejected), counts(good)
    a0, b0 = (
        fp.prior_accept,
        fp.prior_reject,
    )  # optimistic prior: a family is assumed mostly fine until shown otherwise
    p_acc = (acc + a0) / (acc + rej + a0 + b0)
    return onehot @ (p_acc / (a0 / (a0 + b0)))


def _feedback_factor(traj, rejected, feasible, edges, scale_m: float) -> np.ndarray:
    """Kernel-weighted update: down near rejected examples, up near feasible ones and edge cases."""
    f = np.ones(len(traj))
    for e in rejected:
        ex = np.asarray(e.trajectory, float)
        k = kernel(traj, ex, scale_m, relative=False)
        if any(r.startswith(TRANSFER_REASONS) for r in e.reasons):
            k = np.maximum(k, kernel(traj, ex, scale_m, relative=True))
        f *= 1.0 - REJECT_STRENGTH * k
    for group, gain in ((feasible, FEASIBLE_GAIN), (edges, EDGE_GAIN)):
        if group:
            exs = [np.asarray(e.trajectory, float) for e in group]
            k = np.max([kernel(traj, ex, scale_m, False) for ex in exs], axis=0)
            # ... but not on top of it: what is already accepted need not be proposed again
            # (the prompt says so), so near-duplicates of a good example are damped.
            dup = np.max(
                [kernel(traj, ex, scale_m, False, DUPLICATE_FRACTION) for ex in exs], axis=0
            )
            f *= (1.0 + gain * k) * (1.0 - DUPLICATE_DAMPING * dup)
    return f


def _select(traj: np.ndarray, w: np.ndarray, k: int, rng, h_m: float) -> np.ndarray:
    """k picks ∝ weight without replacement, repelling near-duplicates (diversity, like asking a
    VLM for "k different manoeuvres")."""
    w = np.clip(w, 0.0, None).astype(float)
    if w.sum() <= 0:
        w = np.ones_like(w)
    pos = traj[:, _checkpoints(traj.shape[1] - 1), :2]
    picks: list[int] = []
    for _ in range(min(k, len(w))):
        if w.sum() <= 0:
            break
        i = int(rng.choice(len(w), p=w / w.sum()))
        picks.append(i)
        d = max_waypoint_distance(pos, pos[i][None])[:, 0]
        w = w * (1.0 - PRIOR.selection.repulsion * np.exp(-0.5 * (d / max(h_m, 1e-6)) ** 2))
        w[i] = 0.0
    return np.array(picks, dtype=int)
