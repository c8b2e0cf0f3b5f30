"""Separation from every other recorded vehicle: footprint against footprint, oriented rectangles.

A scenario imported from recorded traffic (``scenario.recording``, docs/real-traffic.md) has dozens
of moving agents. Circles would be wrong for them: recorded cars queue bumper to bumper and pass
side by side with centres 2.5 m apart, so a 5 m circle rejects most real drivers. Here the target's
footprint rectangle at waypoint k is tested against each agent's rectangle at the same time with
the separating-axis theorem (4 axes; closed sets: touching is contact). A gap below ``margin_m``
counts as contact; a negative margin tolerates that much overlap (recorded shapes are measured,
see :data:`RECORDED_OVERLAP_TOL_M`).

Reasons: ``sep.observer`` for the observer (a recorded vehicle, or the planning problem's ego with
CommonRoad's default ego footprint), ``sep.agent`` for every other recorded vehicle. Agents are
present only during their recorded interval (NaN states elsewhere).

Speed: per waypoint, only agents within reach of the batch's bounding box at that time are
candidates (a CSR list built with numpy), so a batch of one target's hypotheses meets the 2–5
agents near it, not all 30; the numba kernel tests a bounding circle before the four axes.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from . import kernels as K
from .trig import sincos

# Overlap tolerated between the target's footprint and a recorded agent's [m]: both are placed at
# smoothed positions whose posterior standard deviation is 0.06 m (median, all three NGSIM files),
# so their relative position is uncertain by sqrt(2) * 0.06 m; 3 sigma of that is 0.25 m
# (docs/real-traffic.md, "Separation").
RECORDED_OVERLAP_TOL_M = 0.25


@njit(cache=True)
def _sep_kernel(traj, hl, hw, ag, acs, ahl, ahw, arad, code, cstart, citems, margin, limit, fast, out_bits, out_first):  # fmt: skip
    """For each trajectory b and waypoint k < limit[b]: SAT of the target's rectangle against
    each candidate agent's; sets the agent's code bit and the first contact index.

    ``acs (A, T, 2)``: the agents' heading cos / sin; ``arad (A,)``: their bounding radii. The
    target's sin / cos is computed only once a candidate passes the bounding-circle test. The
    fast path stops a trajectory after the first waypoint with a contact (its first step is
    known; the reason list is not needed there)."""
    B, T = traj.shape[0], traj.shape[1]
    rt = math.sqrt(hl * hl + hw * hw)
    for b in range(B):
        bits = 0
        first = T
        for k in range(min(limit[b], T)):
            j0, j1 = cstart[k], cstart[k + 1]
            if j0 == j1:
                continue
            x, y = traj[b, k, 0], traj[b, k, 1]
            have_cs = False
            c1 = s1 = 0.0
            for j in range(j0, j1):
                a = citems[j]
                if bits & code[a]:
                    continue  # this reason is already known for this trajectory
                dx, dy = ag[a, k, 0] - x, ag[a, k, 1] - y
                rr = rt + arad[a] + margin
                if dx * dx + dy * dy > rr * rr:
                    continue
                if not have_cs:
                    s1, c1 = sincos(traj[b, k, 2])
                    have_cs = True
                c2, s2 = acs[a, k, 0], acs[a, k, 1]
                sep = False
                # Axes: target's length / width directions, then the agent's.
                for ax_i in range(4):
                    if ax_i == 0:
                        nx_, ny_ = c1, s1
                    elif ax_i == 1:
                        nx_, ny_ = -s1, c1
                    elif ax_i == 2:
                        nx_, ny_ = c2, s2
                    else:
                        nx_, ny_ = -s2, c2
                    r1 = hl * abs(c1 * nx_ + s1 * ny_) + hw * abs(-s1 * nx_ + c1 * ny_)
                    r2 = ahl[a] * abs(c2 * nx_ + s2 * ny_) + ahw[a] * abs(-s2 * nx_ + c2 * ny_)
                    if abs(dx * nx_ + dy * ny_) > r1 + r2 + margin:
                        sep = True
                        break
                if not sep:
                    bits |= code[a]
                    if k < first:
                        first = k
            if fast and bits:
                break
        out_bits[b] = bits
        out_first[b] = first


def agent_arrays(
    scenario, t0_s: float, n: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The agents a recorded scenario's target must keep clear of, at ``t0_s + k dt`` (k < n).

    Returns ``(states (A, n, 4), half_lengths (A,), half_widths (A,), codes (A,) int64)``; agent 0
    is the observer (``sep.observer``), the others are the recorded vehicles but the target and the
    observer (``sep.agent``). A recorded vehicle (the observer too) is present only during its
    recorded interval (NaN states elsewhere); the planning problem's ego follows its plan."""
    rec = scenario.recording
    t = t0_s + scenario.dt_s * np.arange(n)
    obs_path = scenario.observer
    obs_vehicle = getattr(obs_path, "vehicle", None)
    ids = [v.id for v in rec.vehicles]
    every = rec.all_states_at(t)
    if obs_vehicle is not None:
        ol, ow = obs_vehicle.length_m, obs_vehicle.width_m
        obs = every[ids.index(obs_vehicle.id)]
    else:
        f = scenario.spec.observer.footprint
        ol, ow = f.length_m, f.width_m
        obs = np.asarray(obs_path.states(t), dtype=float)
    skip = {scenario.target_id, getattr(obs_vehicle, "id", None)}
    keep = [i for i, v in enumerate(rec.vehicles) if v.id not in skip]
    states = np.ascontiguousarray(np.concatenate([obs[None], every[keep]]))
    lengths = np.array([ol] + [rec.vehicles[i].length_m for i in keep], dtype=float)
    widths = np.array([ow] + [rec.vehicles[i].width_m for i in keep], dtype=float)
    codes = np.full(len(states), 1 << K.CODES.index("sep.agent"), dtype=np.int64)
    codes[0] = 1 << K.CODES.index("sep.observer")
    return states, 0.5 * lengths, 0.5 * widths, codes


@njit(cache=True)
def _batch_box(traj, limit):
    """Per waypoint: the bounding box ``(T, 4)`` [xmin, ymin, xmax, ymax] of the rows checked
    there (k < limit[b]); empty boxes are +inf / -inf."""
    T = traj.shape[1]
    box = np.empty((T, 4))
    box[:, 0] = box[:, 1] = np.inf
    box[:, 2] = box[:, 3] = -np.inf
    for b in range(traj.shape[0]):
        for k in range(min(limit[b], T)):
            x, y = traj[b, k, 0], traj[b, k, 1]
            if x < box[k, 0]:
                box[k, 0] = x
            if x > box[k, 2]:
                box[k, 2] = x
            if y < box[k, 1]:
                box[k, 1] = y
            if y > box[k, 3]:
                box[k, 3] = y
    return box


def candidates(
    box: np.ndarray, states: np.ndarray, reach: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """CSR lists ``(start (T+1,), items)`` of the agents that can touch any trajectory at each
    waypoint: present, and within ``reach (A,)`` [m] of the batch's bounding box ``(T, 4)``."""
    p = states[:, :, :2]  # (A, T, 2)
    with np.errstate(invalid="ignore"):
        gap = np.maximum(np.maximum(box[None, :, :2] - p, p - box[None, :, 2:]), 0.0)
        near = (gap**2).sum(axis=2) <= (reach**2)[:, None]  # NaN (absent) compares False
    k_idx, a_idx = np.nonzero(near.T)
    start = np.zeros(box.shape[0] + 1, dtype=np.int64)
    np.add.at(start, k_idx + 1, 1)
    return np.cumsum(start), a_idx.astype(np.int64)


def agent_bits(
    scenario,
    traj: np.ndarray,
    t0_s: float,
    half_length_m: float,
    half_width_m: float,
    margin_m: float,
    limit: np.ndarray,
    fast: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """Reason bits ``(B,)`` and first contact index ``(B,)`` (T if none) of ``traj (B, T, 4)``
    against every agent of a recorded scenario, checking waypoints ``k < limit[b]`` (``fast``:
    up to the first waypoint with a contact; then the bits may miss later reasons)."""
    B, T = traj.shape[:2]
    states, ahl, ahw, codes = agent_arrays(scenario, t0_s, T)
    reach = math.hypot(half_length_m, half_width_m) + np.hypot(ahl, ahw) + max(margin_m, 0.0)
    limit = np.ascontiguousarray(limit, dtype=np.int64)
    cstart, citems = candidates(_batch_box(traj, limit), states, reach)
    bits = np.zeros(B, dtype=np.int64)
    first = np.full(B, T, dtype=np.int64)
    if len(citems):
        with np.errstate(invalid="ignore"):
            acs = np.ascontiguousarray(
                np.stack([np.cos(states[..., 2]), np.sin(states[..., 2])], -1)
            )
        _sep_kernel(
            traj, half_length_m, half_width_m, states, acs, ahl, ahw, np.hypot(ahl, ahw), codes,
            cstart, citems, float(margin_m), limit, bool(fast), bits, first,
        )  # fmt: skip
    return bits, first
