"""The offline proposer itself: one call = read the scene, draw, roll out, weigh by memory, pick.

See the package docstring (:mod:`trace_forecast.propose.backends.offline`) and docs/offline.md.
Deterministic per (seed, request): the generator is seeded from ``seed`` and a stable hash of the
request's contents.
"""

from __future__ import annotations

import hashlib
import time
from collections import Counter

import numpy as np

from ....core import Proposal, ProposalRequest, Usage
from ....kinematics import invert
from .adaptation import (
    DUPLICATE_FRACTION,
    _family_factor,
    _feedback_factor,
    _imitations,
    _select,
    _tempering,
    _usable,
)
from .candidates import FAMILIES, Candidates, F
from .prior import PRIOR
from .pursuit import simulate
from .sampling import family_weights, nominal, sample_prior
from .scene import SceneContext, read_scene

POOL_SIZE = PRIOR.pool.size  # prior candidates per call; the proposer samples its k from these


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
        ps = PRIOR.path_scale
        scale_m = max(
            max(float(start[3]), ps.min_speed_fraction * limits.max_speed_mps) * H * dt,
            ps.min_body_lengths * sc.footprint[0],
        )

        if request.strategy == "cot":
            cands = _cot_candidates(ctx)
        else:
            temperature = (
                1.0
                + PRIOR.pool.giot_temperature_per_round
                * min(request.round_index, PRIOR.pool.giot_max_rounds)
                if request.strategy == "giot"
                else 1.0
            )
            # The pool grows with k so that sampling k without replacement stays close to the prior.
            pool = max(self.pool_size, PRIOR.pool.per_k * int(request.k))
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
            pick = _select(
                traj,
                w,
                int(request.k),
                rng,
                PRIOR.selection.bandwidth_duplicates * DUPLICATE_FRACTION * scale_m,
            )
        out = traj[pick]
        ok = np.all(np.isfinite(out), axis=(1, 2))
        dropped = {"parse.invalid": int((~ok).sum())} if not ok.all() else {}
        out = out[ok]
        out[:, 0] = start  # continue the node exactly
        rationale = _rationale(
            ctx, cands, pick[ok], rejected, feasible, edges, lessons, request.strategy
        )
        return Proposal(
            trajectories=out,
            rationale=rationale,
            usage=Usage(calls=1, latency_s=time.perf_counter() - t_start),
            proposer=self.name,
            dropped=dropped,
            # The controls of what it returns under the one kinematic model (its pursuit's own
            # commands were integrated under the candidates' believed limits, so they are not
            # what the states mean under the true ones).
            controls=invert(out, dt),
        )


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
                if lessons["p_sloppy"] < PRIOR.tempering.respect_limits_below
                else ""
            )
            + "."
        )
    return "\n".join(lines)
