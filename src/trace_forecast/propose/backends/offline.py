"""The offline proposer: an embedded stand-in for a VLM that reads the structured scene.

It is NOT a VLM and its numbers must never be presented as VLM numbers (docs/offline.md). It
plays the VLM's part in the loop honestly:

* a prior over manoeuvres that favours the common ones (keep lane / course and speed, gentle
  changes, the rule-typical action), sampled as parameter vectors and rolled out with the
  project's kinematic model (:mod:`trace_forecast.propose.manoeuvres`);
* realistic imperfection: some candidates "believe" looser limits than the true ones (too tight
  turns, too hard acceleration), pure pursuit cuts corners, port alterations and shifts into the
  oncoming lane are in the prior — so some proposals break limits, the map or the rules;
* in-context adaptation from ``request.memory`` only (it never consults the world model or Γ*):
  candidates near rejected examples are down-weighted by a kernel, near feasible examples and
  edge cases up-weighted, feasible / edge examples are imitated (their controls replayed from the
  node), and reason codes temper the prior (kin.* rejections shrink the believed-limit slop,
  map / lane rejections shrink lookahead and lateral offsets).

Deterministic per (seed, request): the generator is seeded from ``seed`` and a stable hash of the
request's contents.
"""

from __future__ import annotations

import hashlib
import time
from collections import Counter

import numpy as np

from ...core import FeedbackExample, Proposal, ProposalRequest, Usage
from ..manoeuvres import (
    FAMILIES,
    Candidates,
    F,
    SceneContext,
    family_weights,
    invert_controls,
    nominal,
    read_scene,
    sample_prior,
    simulate,
)

POOL_SIZE = 320  # prior candidates per call; the proposer samples its k from these
KERNEL_FRACTION = 0.15  # kernel bandwidth as a fraction of the nominal path length
REJECT_STRENGTH = 0.9  # a candidate on top of a rejected example keeps 10 % of its weight
FEASIBLE_GAIN = 2.0  # ... on top of a feasible example gets x3
EDGE_GAIN = 3.0  # ... on top of an edge case gets x4
DUPLICATE_FRACTION = 0.03  # closer than this (x path length) counts as the same proposal
DUPLICATE_DAMPING = 0.5  # weight taken off a near-copy of a good example
TRANSFER_REASONS = (
    "kin.",
    "colreg.",
    "road.",
)  # lessons that transfer to other nodes (shape-based)


def request_digest(request: ProposalRequest) -> int:
    """A stable 64-bit hash of everything in the request that can change the answer."""
    h = hashlib.blake2b(digest_size=8)
    sc = request.scenario
    h.update(str(getattr(sc, "id", "")).encode())
    h.update(np.ascontiguousarray(np.round(np.asarray(request.node, float), 9)).tobytes())
    h.update(np.ascontiguousarray(np.round(np.asarray(request.estimate.state, float), 9)).tobytes())
    h.update(f"{request.t0_s:.9f}|{request.k}|{request.horizon_steps}|{request.strategy}".encode())
    h.update(f"{request.round_index}|{request.seed}".encode())
    for ex in request.memory.examples if request.memory is not None else []:
        h.update(ex.kind.encode() + b"|" + ",".join(ex.reasons).encode())
        h.update(np.ascontiguousarray(np.round(np.asarray(ex.trajectory, float), 6)).tobytes())
    return int.from_bytes(h.digest(), "little")


def _checkpoints(n: int) -> np.ndarray:
    return np.unique(np.clip(np.round(np.linspace(n / 4, n, 4)).astype(int), 1, n))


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
    d = np.max(np.linalg.norm(a - b[None], axis=2), axis=1)
    h = fraction * scale_m
    return np.exp(-0.5 * (d / h) ** 2)


class OfflineProposer:
    """The embedded default generator (``--vlm offline``): a stand-in for a VLM, honestly named.

    Args:
        seed: base seed; combined with a hash of each request.
        pool_size: prior candidates drawn per call.
    """

    name = "offline"

    def __init__(self, seed: int = 0, pool_size: int = POOL_SIZE) -> None:
        self.seed = int(seed)
        self.pool_size = int(pool_size)
        self.last_families: list[str] = []

    # --- public -------------------------------------------------------------------------------
    def propose(self, request: ProposalRequest) -> Proposal:
        """Continue ``request.node`` with ``request.k`` trajectories (1 for ``cot``)."""
        t_start = time.perf_counter()
        sc = request.scenario
        node = np.asarray(request.node, dtype=float).reshape(-1, 4)
        start = node[-1]
        H = int(request.horizon_steps)
        dt = float(sc.dt_s)
        start_t = float(request.t0_s) + (len(node) - 1) * dt
        ctx = read_scene(request, start, start_t, H * dt)
        rng = np.random.default_rng([self.seed, request_digest(request)])
        mem = request.memory
        rejected, feasible, edges = (
            _usable(mem.of_kind(kind) if mem is not None else [])
            for kind in ("rejected", "feasible", "edge_case")
        )
        lessons = _tempering(rejected)
        limits = sc.limits
        fp_w = sc.footprint[1]
        scale_m = max(
            max(float(start[3]), 0.3 * limits.max_speed_mps) * H * dt, 2.0 * sc.footprint[0]
        )

        if request.strategy == "cot":
            cands = _cot_candidates(ctx)
        else:
            temperature = (
                1.0 + 0.05 * min(request.round_index, 10) if request.strategy == "giot" else 1.0
            )
            # The pool grows with k so that sampling k without replacement stays close to the prior.
            pool = max(self.pool_size, 16 * int(request.k))
            cands = sample_prior(ctx, rng, pool, limits, fp_w, temperature=temperature, **lessons)
            imit = _imitations(feasible, edges, ctx, rng, H, dt, pool, limits, fp_w)
            if imit is not None:
                cands = Candidates.concat([cands, imit], H)
        traj = simulate(ctx, cands, H, dt, limits)
        w = cands.prior * _feedback_factor(traj, rejected, feasible, edges, scale_m)
        w = w * _family_factor(cands, traj, rejected, feasible + edges, scale_m)

        if request.strategy == "cot":
            pick = np.array([int(np.argmax(w))])
        else:
            pick = _select(traj, w, int(request.k), rng, 0.5 * DUPLICATE_FRACTION * scale_m)
        out = traj[pick]
        ok = np.all(np.isfinite(out), axis=(1, 2))
        dropped = {"parse.invalid": int((~ok).sum())} if not ok.all() else {}
        out = out[ok]
        out[:, 0] = start  # continue the node exactly
        # Diagnostics only (benchmarks read it; it never feeds back into a proposal).
        self.last_families = [FAMILIES[cands.family[i]] for i in pick[ok]]
        rationale = _rationale(
            ctx, cands, pick[ok], rejected, feasible, edges, lessons, request.strategy
        )
        return Proposal(
            trajectories=out,
            rationale=rationale,
            usage=Usage(calls=1, latency_s=time.perf_counter() - t_start),
            proposer=self.name,
            dropped=dropped,
        )


def _usable(examples: list[FeedbackExample]) -> list[FeedbackExample]:
    """Memory examples it can read: finite ``(T >= 2, 4)`` trajectories (others are ignored)."""
    out = []
    for e in examples:
        t = np.asarray(e.trajectory, dtype=float)
        if t.ndim == 2 and t.shape[0] >= 2 and t.shape[1] == 4 and np.all(np.isfinite(t)):
            out.append(e)
    return out


# --- adaptation -----------------------------------------------------------------------------------


def _tempering(rejected: list[FeedbackExample]) -> dict:
    """Reason codes in the memory temper the prior (global lessons, not tied to a place)."""

    def count(pred) -> int:
        return sum(any(pred(r) for r in e.reasons) for e in rejected)

    n_kin = count(lambda r: r.startswith("kin."))
    n_map = count(lambda r: r.startswith("map."))
    n_lat = count(
        lambda r: r in ("colreg.r9", "road.wrong_way", "road.oncoming_lane", "map.offroad")
    )
    n_port = count(lambda r: r in ("colreg.r14", "colreg.r17"))  # "do not turn to port"
    n_left = count(
        lambda r: r in ("colreg.r9", "road.wrong_way", "road.oncoming_lane")
    )  # keep right
    return {
        "p_sloppy": 0.25 * 0.6**n_kin,  # "too tight / too hard" was rejected: respect the limits
        "slop_max": 1.0 + 1.5 * 0.7**n_kin,
        "lookahead_max": 1.0 + 0.6 * 0.8**n_map,  # cut corners less
        "offset_scale": 0.85**n_lat,  # shift less far sideways
        "family_scale": {
            "alter_port": 0.5**n_port,
            "shift_port": 0.5**n_port * 0.6**n_left,
        },
    }


def _imitations(
    feasible, edges, ctx: SceneContext, rng, H: int, dt: float, pool: int, limits, fp_width_m: float
) -> Candidates | None:
    """Replay the controls of feasible examples and edge cases from the node, jittered."""
    good = [(e, 1.0) for e in feasible] + [(e, 2.0) for e in edges]
    if not good:
        return None
    mass = sum(g for _, g in good)
    share = 0.6 * mass / (mass + 4.0)  # the more good examples in context, the more it imitates
    n_each = 4
    ctrl, prior = [], []
    for ex, g in good:
        u = invert_controls(np.asarray(ex.trajectory, float), dt)
        # Continue past the example's end straight on at constant speed.
        u = u[:H] if len(u) >= H else np.vstack([u, np.zeros((H - len(u), 2))])
        # A coherent variation per copy (a constant control offset), the first copy exact.
        # Sized so the copies end about `lat_m` apart sideways and `lon_m` along the path.
        s_m = max(float(ctx.start[3]), 0.3 * limits.max_speed_mps) * H * dt
        hw = ctx.routes[0].lane_half_width_m
        room_m = hw - 0.5 * fp_width_m if np.isfinite(hw) else 10.0
        lat_m = min(0.02 * s_m + 0.3, 0.3 * max(room_m, 0.2))
        lon_m = 0.03 * s_m + 0.3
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

    def counts(group) -> np.ndarray:
        c = np.zeros(len(fams))
        for e in group:
            ex = np.asarray(e.trajectory, float)
            k = np.maximum(
                kernel(traj, ex, 2.0 * scale_m, relative=True),
                kernel(traj, ex, 2.0 * scale_m, relative=False),
            )
            if k.sum() > 1e-12:
                c += (k @ onehot) / k.sum()
        return c

    rej, acc = counts(rejected), counts(good)
    a0, b0 = 2.0, 1.0  # optimistic prior: a family is assumed mostly fine until shown otherwise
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
        d = np.max(np.linalg.norm(pos - pos[i][None], axis=2), axis=1)
        w = w * (1.0 - 0.5 * np.exp(-0.5 * (d / max(h_m, 1e-6)) ** 2))
        w[i] = 0.0
    return np.array(picks, dtype=int)


def _cot_candidates(ctx: SceneContext) -> Candidates:
    """The nominal member of each family, weighted by the family prior (CoT returns the argmax)."""
    fw = family_weights(ctx)
    parts = []
    for name, wt in fw.items():
        if wt <= 0:
            continue
        c = nominal(ctx, name)
        c.prior[:] = wt
        parts.append(c)
    return Candidates.concat(parts, 1)


# --- rationale ------------------------------------------------------------------------------------


def _rationale(ctx, cands, pick, rejected, feasible, edges, lessons, strategy: str) -> str:
    fam_names = Counter(FAMILIES[cands.family[i]] for i in pick)
    lines = []
    where = f"in {ctx.routes[0].name.removeprefix('follow ')}" if ctx.lane_id else "in open water"
    lines.append(
        f"Target {where}, speed {ctx.start[3]:.2f} m/s; observer at {ctx.observer_range_m:.0f} m, "
        f"bearing {np.degrees(ctx.observer_bearing_rad):+.0f} deg from the bow."
    )
    if ctx.head_on and "colreg.r14" in ctx.rule_ids:
        lines.append(
            "Head-on encounter: Rule 14 says alter course to starboard and pass port to port."
        )
    elif ctx.give_way and "colreg.r15" in ctx.rule_ids:
        lines.append(
            "Observer on the starboard side: the target should give way (slow or pass astern)."
        )
    elif "colreg.r17" in ctx.rule_ids:
        lines.append("Target is stand-on: the typical action is to maintain course and speed.")
    turns = [r.name for r in ctx.routes if r.side != 0]
    if turns:
        lines.append("Reachable branches: " + "; ".join(turns) + ".")
    label = {
        "keep": "keep lane/course and speed",
        "slow": "slow down",
        "speed_up": "speed up",
        "stop": "stop",
        "shift_starboard": "shift to starboard/right",
        "shift_port": "shift to port/left",
        "alter_starboard": "alter course to starboard",
        "alter_port": "alter course to port",
        "branch": "take a branch",
        "imitate": "follow a pattern from the feedback examples",
    }
    what = ", ".join(f"{n}x {label[f]}" for f, n in fam_names.most_common())
    lines.append(f"Proposed ({strategy}): {what}.")
    for i in pick:
        if cands.family[i] == F["branch"]:
            lines.append(f"- branch: {ctx.routes[cands.route[i]].name}")
    if rejected or feasible or edges:
        codes = Counter(r for e in rejected for r in e.reasons)
        lines.append(
            f"Feedback used: {len(feasible)} feasible, {len(rejected)} rejected"
            + (f" ({', '.join(f'{c} x{n}' for c, n in codes.most_common())})" if codes else "")
            + f", {len(edges)} edge cases; avoided proposals near rejected ones"
            + (
                ", kept turns and accelerations within the stated limits"
                if lessons["p_sloppy"] < 0.2
                else ""
            )
            + "."
        )
    return "\n".join(lines)
