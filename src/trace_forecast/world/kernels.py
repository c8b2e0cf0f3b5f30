"""The world model's hot loops: numba kernels over a batch, writing reason bits and the first
violating index per trajectory.

Two kernels, in this order (the fast path stops each trajectory at the first violation found so
far, so it never does work that cannot lower ``first_violation_step``):

1. :func:`_fused_batch`, one pass over each trajectory's waypoints doing every local check at
   waypoint k together (so the heading's sin / cos, the cell lookup and the loads are shared):
   non-finite values first (``parse.invalid``: such a trajectory is not judged further), then
   kinematics of the waypoint and of the step k-1 -> k, the separation from the observer, lanes
   (wrong way / oncoming lane, lane speed limits, Rule 9; only if a rule reads them) and the
   footprint against the convex map parts (separating-axis test, closed sets: touching is a hit,
   and every gap below ``margin_m`` counts as touching, which makes the test conservative);
2. :func:`_colreg_batch`, the COLREG encounter rules (classified at the first waypoint, judged
   over the batch's waypoints up to the first violation so far).

Each kernel has its loop body written out: numba reference-counts the arrays passed to a helper
(even an inlined one), which cost more per call than a short trajectory's checks, so helpers here
take scalars only. sin / cos come from :mod:`.trig` (within 1 ulp; libm calls cost more than all
the other checks together).

Violation indices: a waypoint check at waypoint k reports k; a step check for k -> k+1 reports k+1.
Reason codes are bits of an int64 in the order of :data:`CODES`.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .trig import kcos, ksin, sincos, sincos_bounded

CODES = (
    "kin.speed",
    "kin.accel",
    "kin.curvature",
    "kin.yaw_rate",
    "kin.heading",
    "map.offroad",
    "map.collision",
    "map.restricted",
    "road.wrong_way",
    "road.oncoming_lane",
    "colreg.r9",
    "colreg.r13",
    "colreg.r14",
    "colreg.r15",
    "colreg.r17",
    "sep.observer",
    "obs.inconsistent",
    "parse.invalid",
    "sep.agent",  # recorded traffic only: judged in world/agents.py, appended to keep the bits
)
_B = {c: 1 << i for i, c in enumerate(CODES)}
SPEED, ACCEL, CURV, YAW, HEAD = (_B[c] for c in CODES[:5])
MAP0 = 5  # bit of layer L is 1 << (MAP0 + L)
WRONG, ONCOMING, R9, R13, R14, R15, R17, SEP = (_B[c] for c in CODES[8:16])
PARSE = _B["parse.invalid"]

# Layout of the kinematic parameter vector ``kp`` (built by WorldModel).
(
    K_VMAX,
    K_VMIN,
    K_AMAX,
    K_DMAX,
    K_KMAX,
    K_WMAX,
    K_DT,
    K_REL,
    K_POS,
    K_HSIN,
    K_SREL,
    K_SABS,
    K_FOUR,
    K_HL,
    K_HW,
    K_MARGIN,
    K_ATOL,
    K_STOL,
    K_SWEEP_TOL,
    K_SWEEP_REACH,
) = range(20)
# Layout of the rule vector ``rp``.
R_SEP_ON, R_SEP, R_R9_ON, R_R9_TOL, R_CF_ON, R_CF_S = range(6)

# Lane cells a lane region covers only partly are split into LANE_SUB x LANE_SUB sub-cells
# (compile.py): a power of two, so that the kernel's sub-cell ``int(f * LANE_SUB)`` of a point's
# grid coordinate ``f`` lies exactly within its cell ``int(f)``; 8 was no faster and took 2-4x
# the compile time (docs/world.md, "Speed"). Defined here, not in compile.py: the numba cache of
# these kernels is invalidated by edits of this file only, and the kernel freezes the value.
LANE_SUB = 4

_PI = math.pi
_TWO_PI = 2.0 * math.pi


@njit(cache=True, inline="always")
def _wrap(a):
    """Angle wrapped to [-pi, pi) [rad]; the branch skips the float modulo in the common case."""
    if -_PI <= a < _PI:
        return a
    return (a + _PI) % _TWO_PI - _PI


@njit(cache=True, inline="always")
def _reach(hl, hw, c, s, ux, uy):
    """Half extent [m] along the unit axis (ux, uy) of a footprint of half length hl and half
    width hw whose heading has cosine c and sine s (its projection is centre +- this)."""
    return hl * abs(c * ux + s * uy) + hw * abs(c * uy - s * ux)


@njit(cache=True)
def _fused_batch(traj, kp, rp, obs_traj, box, cell, nx, ny, cs, ci, cfull, cax, cbit,
                 part_vstart, part_circle, verts, normals, emin, emax, lbox, lcell, lnx, lny,
                 ls, li, lsimple, lin_s, lin_i, seg_a, seg_b, seg_lane, seg_flags, lane_hw,
                 lane_dir, lane_channel, lane_speed, lrid, lrow, fast, out_bits,
                 out_first):  # fmt: skip
    """Kernel 1: every check but COLREG, waypoint by waypoint; sets out_bits / out_first.

    At waypoint k: the speed column and the separation (waypoint k), the step k-1 -> k (so it
    reports k), the lanes and the footprint. Everything found at k reports k, so the fast path
    can stop at the first waypoint with any violation and skip the later checks of that waypoint.

    Lanes: a point is in a lane if it is within the half width of a centre-line segment (the
    projection clamped, except beyond the two flat end caps); the lane's local direction is that
    of its nearest such segment. Footprint: look up the cell, reject parts by bounding circles,
    then a separating-axis test on the part's edge normals and the footprint's two axes."""
    B, T = traj.shape[0], traj.shape[1]
    four = kp[K_FOUR] > 0.5
    rel, pos = kp[K_REL], kp[K_POS]
    dt = kp[K_DT]
    # Tolerances (docs/world.md, "Tolerances"): each position may be off by pos [m], each heading
    # by atol [rad], each speed by stol [m/s] from a trajectory within the limits (rounding of a
    # written file); ``rel`` covers the float rounding of the checks themselves.
    atol, stol = kp[K_ATOL], kp[K_STOL]
    ca, sa = math.cos(atol), math.sin(atol)
    vmax_t = kp[K_VMAX] * (1.0 + rel) + 1e-9
    vmin_t = kp[K_VMIN] * (1.0 - rel) - 1e-9
    vmax_c, vmin_c = vmax_t + stol, vmin_t - stol  # the speed column
    amax_t = (kp[K_AMAX] * (1.0 + rel) + 1e-9) * dt
    dmax_t = (kp[K_DMAX] * (1.0 + rel) + 1e-9) * dt
    # Step lengths (from positions) of consecutive steps differ by dt^2 times the mean of two
    # accelerations [m]; each length may be off by 2 pos f + chord atol (f = arc / chord <= pi/2).
    amax_s, dmax_s = amax_t * dt + 2.0 * _PI * pos, dmax_t * dt + 2.0 * _PI * pos
    amax_t, dmax_t = amax_t + 2.0 * stol, dmax_t + 2.0 * stol
    kmax_t = kp[K_KMAX] * (1.0 + rel)
    wmax_t = (kp[K_WMAX] * (1.0 + rel) + 1e-12) * dt + 2.0 * atol
    hsin, srel, sabs = kp[K_HSIN], kp[K_SREL], kp[K_SABS]
    sep_on = rp[R_SEP_ON] > 0.5
    sep2 = rp[R_SEP] * rp[R_SEP]
    r9_on = rp[R_R9_ON] > 0.5
    r9_tol = rp[R_R9_TOL]
    cf_on = rp[R_CF_ON] > 0.5
    cf_s = rp[R_CF_S]
    hl, hw, m = kp[K_HL], kp[K_HW], kp[K_MARGIN]
    rad = math.sqrt(hl * hl + hw * hw) + m
    sweep_tol, sweep_g = kp[K_SWEEP_TOL], kp[K_SWEEP_REACH]
    sweep_on = sweep_tol > 0.0 and len(part_vstart) > 1
    x_lo, y_lo, x_hi, y_hi = box[0], box[1], box[2], box[3]
    n_seg = len(seg_a)
    n_lanes = len(lane_hw)
    best = np.full(max(n_lanes, 1), np.inf)  # per-lane scratch: nearest segment's squared distance
    bseg = np.zeros(max(n_lanes, 1), dtype=np.int64)
    seg_e = np.empty((max(n_seg, 1), 4))  # segment vector, squared length, length [m, m, m^2, m]
    for j in range(n_seg):
        ex, ey = seg_b[j, 0] - seg_a[j, 0], seg_b[j, 1] - seg_a[j, 1]
        seg_e[j, 0], seg_e[j, 1], seg_e[j, 2] = ex, ey, ex * ex + ey * ey
        seg_e[j, 3] = math.sqrt(seg_e[j, 2])
    # Per segment, what the lane rules read (one row: fewer dependent loads per waypoint):
    # ex, ey, lane direction, channel (1.0 / 0.0), lane speed limit, ax, ay, length.
    seg_p = np.empty((max(n_seg, 1), 8))
    for j in range(n_seg):
        lane = seg_lane[j]
        seg_p[j, 0], seg_p[j, 1] = seg_e[j, 0], seg_e[j, 1]
        seg_p[j, 2] = float(lane_dir[lane])
        seg_p[j, 3] = 1.0 if lane_channel[lane] == 1 else 0.0
        seg_p[j, 4] = lane_speed[lane]
        seg_p[j, 5], seg_p[j, 6] = seg_a[j, 0], seg_a[j, 1]
        seg_p[j, 7] = seg_e[j, 3]
    lx_lo, ly_lo, lx_hi, ly_hi = lbox[0], lbox[1], lbox[2], lbox[3]
    # Cell lookups multiply by the inverse (a division costs more than the rest of a lookup). It
    # can place a point within rounding of a cell border in the neighbour cell, which is safe:
    # cell lists and the "full" / "simple" flags are built with slack far above rounding.
    icell, ilcell = 1.0 / cell, 1.0 / lcell
    use_rows = len(lrid) >= lnx * lny  # compile.py's ``_lane_rows`` (else: the lists only)
    # Per trajectory: each waypoint's heading [rad] (a contiguous copy), its sin and cos.
    hdg, sn, cn = np.empty(T), np.empty(T), np.empty(T)
    hsn, hcn = np.empty(T), np.empty(T)  # per step k-1 -> k: sin, cos of half its heading change
    vec = T >= 8  # (A) below: the vector loops for full trajectories (not for short chunks)
    stp = np.empty((T, 2))  # per trajectory: chord [m] and heading change [rad] of step k-1 -> k
    for b in range(B):
        # A: sin / cos of every heading, and a cheap finiteness screen. Over a contiguous copy
        # of the headings into separate sin and cos arrays the loop vectorises (the strided
        # loads and stores kept it scalar: about 0.25 against 0.14 us per 30 headings), and so
        # does the sin / cos of each step's half heading change (for (B), where no wrap is
        # needed: the same function of the same value), which (B)'s chain of dependent checks
        # computed at about twice the cost. Short batches (2-waypoint chunks) skip the copies
        # and the extra loop, as a precaution: they are a fixed cost per trajectory.
        big = False
        if vec:
            for k in range(T):
                hdg[k] = traj[b, k, 2]
            for k in range(T):
                sn[k], cn[k] = sincos_bounded(hdg[k])
            for k in range(1, T):
                hr = 0.5 * (hdg[k] - hdg[k - 1])
                hsn[k], hcn[k] = ksin(hr, 0.0), kcos(hr, 0.0)
            for k in range(T):
                big |= not (abs(hdg[k]) < 1e5)
        else:
            for k in range(T):
                h = traj[b, k, 2]
                hdg[k] = h
                sn[k], cn[k] = sincos_bounded(h)
                big |= not (abs(h) < 1e5)
        if big:  # rare: huge or non-finite headings
            for k in range(T):
                sn[k], cn[k] = sincos(hdg[k])
        screen = 0.0
        for k in range(T):
            screen += traj[b, k, 0] + traj[b, k, 1] + traj[b, k, 2] + traj[b, k, 3]
        if not (screen - screen == 0.0):  # some value is non-finite (or the sum overflowed)
            bad = -1
            for k in range(T):
                if not (
                    np.isfinite(traj[b, k, 0])
                    and np.isfinite(traj[b, k, 1])
                    and np.isfinite(traj[b, k, 2])
                    and np.isfinite(traj[b, k, 3])
                ):
                    bad = k
                    break
            if bad >= 0:  # parse.invalid: nothing else is judged
                out_bits[b] = PARSE
                out_first[b] = bad
                continue
        bits = 0
        first = T
        arc_prev = chord_prev = 0.0
        # B: waypoint k's speed column and separation, and the step k-1 -> k (reports k).
        for k in range(T):
            x, y, v = traj[b, k, 0], traj[b, k, 1], traj[b, k, 3]
            hit = 0  # the reason bits found at waypoint k
            if v > vmax_c or v < vmin_c:
                hit |= SPEED
            if sep_on:
                dx, dy = x - obs_traj[k, 0], y - obs_traj[k, 1]
                if dx * dx + dy * dy < sep2:
                    hit |= SEP
            if k > 0:  # the step k-1 -> k
                x0, y0 = traj[b, k - 1, 0], traj[b, k - 1, 1]
                h0, v0 = traj[b, k - 1, 2], traj[b, k - 1, 3]
                dx, dy = x - x0, y - y0
                chord = math.sqrt(dx * dx + dy * dy)
                raw = traj[b, k, 2] - h0
                dh = _wrap(raw)
                stp[k, 0], stp[k, 1] = chord, dh  # (C) reads them back: the same values
                hd = 0.5 * dh
                if abs(hd) <= 0.7853981633974483:  # the common case: no argument reduction
                    if vec and dh == raw:  # (A) evaluated them at the same argument
                        hs, hc = hsn[k], hcn[k]
                    else:
                        hs, hc = ksin(hd, 0.0), kcos(hd, 0.0)
                else:
                    hs, hc = sincos(hd)
                half = abs(hd)
                sin_half = abs(hs)
                arc = (
                    chord * (half / sin_half) if half > 1e-8 else chord * (1.0 + half * half / 6.0)
                )
                # Near a limit, judge the most lenient step the tolerances allow: chord within
                # 2 pos and half the heading change within atol (sin(half -+ atol) by the
                # angle-sum formula; cos(half) = |hc| as half <= pi / 2).
                if arc > vmax_t * dt:
                    lo = half - atol
                    if lo > 1e-8:
                        f = lo / (sin_half * ca - abs(hc) * sa)
                    else:
                        f = 1.0 + lo * lo / 6.0 if lo > 0.0 else 1.0
                    if max(chord - 2.0 * pos, 0.0) * f > vmax_t * dt:
                        hit |= SPEED
                elif arc < vmin_t * dt:
                    hi = min(half + atol, 0.5 * _PI)
                    f = hi / min(sin_half * ca + abs(hc) * sa, 1.0) if hi > 1e-8 else 1.0
                    if (chord + 2.0 * pos) * f < vmin_t * dt:
                        hit |= SPEED
                if v - v0 > amax_t or v0 - v > dmax_t:
                    hit |= ACCEL
                if not four and k > 1:
                    # Positions only: the step speeds force a speed change that one step's
                    # acceleration limits cannot give (the derived speed column averages it out).
                    slack = (chord + chord_prev) * atol
                    if arc - arc_prev > amax_s + slack or arc_prev - arc > dmax_s + slack:
                        hit |= ACCEL
                arc_prev, chord_prev = arc, chord
                # 2 sin(|dh|/2) / chord <= kmax, written so a zero chord (turning in place) fails.
                if 2.0 * sin_half > kmax_t * (chord + 2.0 * pos):
                    if sin_half * ca - abs(hc) * sa > 0.5 * kmax_t * (chord + 2.0 * pos):
                        hit |= CURV
                if abs(dh) > wmax_t:
                    hit |= YAW
                if four:
                    badh = False
                    if chord > 4.0 * pos:
                        # Direction h0 + dh/2 by the angle-sum formula (no further sin / cos).
                        s0, c0 = sn[k - 1], cn[k - 1]
                        ux, uy = c0 * hc - s0 * hs, s0 * hc + c0 * hs
                        along = dx * ux + dy * uy
                        perp = abs(dx * uy - dy * ux)
                        badh = along <= 0.0 or perp > hsin * chord + 2.0 * pos
                    mean_v = 0.5 * (v0 + v)
                    if abs(arc / dt - mean_v) > srel * abs(mean_v) + sabs:
                        badh = True
                    if badh:
                        hit |= HEAD
            if hit:
                bits |= hit
                first = min(first, k)
                if fast:
                    break
        # C: lanes and the footprint, up to the first violation so far on the fast path.
        run = 0  # consecutive contraflow waypoints
        for k in range(first if fast else T):
            x, y, v = traj[b, k, 0], traj[b, k, 1], traj[b, k, 3]
            sh, ch = sn[k], cn[k]
            hit = 0
            inside = not (x < x_lo or x > x_hi or y < y_lo or y > y_hi)
            # Lanes (wrong way / oncoming lane, lane speed limits, Rule 9).
            if n_seg > 0 and not (fast and hit):
                j0 = j1 = ql = f0 = f1 = 0
                simple = row_done = a0 = a1 = a2 = False
                if inside and not (x < lx_lo or x > lx_hi or y < ly_lo or y > ly_hi):
                    fx, fy = (x - lx_lo) * ilcell, (y - ly_lo) * ilcell
                    ix, iy = min(int(fx), lnx - 1), min(int(fy), lny - 1)
                    ql = iy * lnx + ix
                    # A simple cell (decided at compile time) lists the segments that contain
                    # all of it: no need to read its candidate list (an empty one acts alike).
                    lr = lrid[ql] if use_rows else 0
                    if lr < 0:  # a cell the lanes cover partly: its sub-cell's row
                        sx = min(max(int(fx * LANE_SUB) - ix * LANE_SUB, 0), LANE_SUB - 1)
                        sy = min(max(int(fy * LANE_SUB) - iy * LANE_SUB, 0), LANE_SUB - 1)
                        lr = lrid[sy * LANE_SUB + sx - lr]
                    if use_rows and lrow[lr, 0] != 0.0:
                        # A cell one row decides (compile.py, ``_lane_rows``): the verdict of
                        # the list loops below, without their dependent loads. The headings
                        # that agree with each directed segment (along * direction >= 0):
                        a1 = ch * lrow[lr, 3] + sh * lrow[lr, 4] >= 0.0
                        a2 = ch * lrow[lr, 5] + sh * lrow[lr, 6] >= 0.0
                        # A third, another lane's (NaN in the rows without one: it never
                        # agrees): agreeing with it is agreeing with a lane.
                        a0 = ch * lrow[lr, 8] + sh * lrow[lr, 9] >= 0.0
                        # Two segments of one lane that disagree: the nearer one decides.
                        row_done = (lrow[lr, 7] == 0.0) | (a1 == a2) | a0
                    if row_done:
                        vlim = lrow[lr, 1]
                        contra = lrow[lr, 2] > 0.0 and not (a1 | a2 | a0)
                        if vlim >= 0.0 and v > vlim * (1.0 + rel) + 1e-9:
                            hit |= SPEED
                        run = run + 1 if contra else 0
                        if cf_on and run > 0 and run * dt > cf_s + 1e-9:
                            hit |= ONCOMING if cf_s > 0.0 else WRONG
                    if row_done:
                        pass
                    elif lsimple[ql] != 0:
                        simple = True
                        f0, f1 = lin_s[ql], lin_s[ql + 1]
                        j0, j1 = 0, 1
                    else:
                        j0, j1 = ls[ql], ls[ql + 1]
                        f0, f1 = j0, j1
                if row_done:
                    pass
                elif j0 == j1:
                    run = 0
                else:
                    directed = False
                    agree = False
                    r9 = False
                    vlim = -1.0
                    if not simple:
                        # The segment of each lane that contains the point (its nearest one).
                        for j in range(j0, j1):
                            sg = li[j]
                            ax, ay = seg_a[sg, 0], seg_a[sg, 1]
                            ex, ey = seg_e[sg, 0], seg_e[sg, 1]
                            t = ((x - ax) * ex + (y - ay) * ey) / seg_e[sg, 2]
                            f = seg_flags[sg]
                            if ((f & 1) and t < 0.0) or ((f & 2) and t > 1.0):
                                continue  # beyond a flat end cap
                            tc = min(max(t, 0.0), 1.0)
                            px, py = ax + tc * ex - x, ay + tc * ey - y
                            d2 = px * px + py * py
                            lane = seg_lane[sg]
                            if d2 <= lane_hw[lane] * lane_hw[lane] and d2 < best[lane]:
                                best[lane] = d2
                                bseg[lane] = sg
                    for j in range(f0, f1):
                        if simple:
                            sg = lin_i[j]
                        else:
                            lane = seg_lane[li[j]]
                            if best[lane] == np.inf:
                                continue
                            best[lane] = np.inf  # reset the scratch; each lane is handled once
                            sg = bseg[lane]
                        # seg_p: ex, ey, direction, channel, speed limit, ax, ay, length
                        ex, ey = seg_p[sg, 0], seg_p[sg, 1]
                        along = ch * ex + sh * ey
                        dirl = seg_p[sg, 2]
                        if dirl != 0.0:
                            directed = True
                            if along * dirl >= 0.0:
                                agree = True
                        if seg_p[sg, 3] != 0.0:
                            left = (ex * (y - seg_p[sg, 6]) - ey * (x - seg_p[sg, 5])) / seg_p[
                                sg, 7
                            ]
                            if (left if along >= 0.0 else -left) > r9_tol:
                                r9 = True
                        vlim = max(vlim, seg_p[sg, 4])
                    if vlim >= 0.0 and v > vlim * (1.0 + rel) + 1e-9:
                        hit |= SPEED
                    if r9 and r9_on:
                        hit |= R9
                    run = run + 1 if (directed and not agree) else 0
                    if cf_on and run > 0 and run * dt > cf_s + 1e-9:
                        hit |= ONCOMING if cf_s > 0.0 else WRONG
            # Footprint (waypoint k) and swept footprint (step k-1 -> k; reports k). First a cheap
            # proof that both are clear: every pose of the step lies within chord / 2 of the
            # chord's midpoint, so that cell lists every part the step can touch, and the swept
            # area lies within the sagitta bound g of the hull of the step's end footprints; a
            # part separated from that hull grown by g is touched by neither. Where the proof
            # fails: the exact waypoint test, then the sub-stepped sweep.
            if not (fast and hit):
                proven = False
                ac = as_ = 0.0
                n = 0
                if k > 0 and sweep_on:
                    x0, y0, h0 = traj[b, k - 1, 0], traj[b, k - 1, 1], traj[b, k - 1, 2]
                    ac, as_ = cn[k - 1], sn[k - 1]
                    ddx, ddy = x - x0, y - y0
                    chord, dh = stp[k, 0], stp[k, 1]  # from (B), which judged every step < first
                    half = 0.5 * abs(dh)
                    # An upper bound of the arc length (x / sin x <= 1 + x^2 / 5 for x <= 1).
                    arc = (
                        chord * (1.0 + 0.2 * half * half)
                        if half <= 1.0
                        else chord * half / math.sin(half)
                    )
                    n = 1  # sub-steps: decided only where the proof below fails
                    mx, my = 0.5 * (x0 + x), 0.5 * (y0 + y)
                    if chord <= 2.0 * sweep_g and not (
                        mx < x_lo or mx > x_hi or my < y_lo or my > y_hi
                    ):
                        qm = min(int((my - y_lo) * icell), ny - 1) * nx + min(
                            int((mx - x_lo) * icell), nx - 1
                        )
                        g = (arc + (rad - m) * abs(dh)) * abs(dh) / 8.0 + m
                        rr0 = rad + 0.5 * chord + g
                        proven = True
                        # Groups first (compile.py, ``group_cell_items``): one half-plane that
                        # holds every member part of one layer; only where the grown hull is not
                        # beyond it are the members tried one by one.
                        j, j_end = cs[qm], cs[qm + 1]
                        while j < j_end:
                            gsz = int(cax[j, 7])
                            if bits & cbit[j]:
                                j += gsz
                                continue  # this layer is already known to be hit
                            gx, gy, gd = cax[j, 4], cax[j, 5], cax[j, 6]
                            pa, pb = x0 * gx + y0 * gy, x * gx + y * gy
                            if min(pa, pb) - g - rad > gd:
                                j += gsz
                                continue  # even the footprints' circumcircles are beyond it
                            ra = _reach(hl, hw, ac, as_, gx, gy)
                            rb = _reach(hl, hw, ch, sh, gx, gy)
                            if min(pa - ra, pb - rb) - g > gd:
                                j += gsz
                                continue
                            for jj in range(j, j + gsz):  # each member: the old proof
                                nx_, ny_ = cax[jj, 0], cax[jj, 1]
                                pa, pb = x0 * nx_ + y0 * ny_, x * nx_ + y * ny_
                                lo_, hi_ = min(pa, pb) - g, max(pa, pb) + g
                                if lo_ - rad > cax[jj, 2] or hi_ + rad < cax[jj, 3]:
                                    continue  # even the footprints' circumcircles are apart
                                ra = _reach(hl, hw, ac, as_, nx_, ny_)
                                rb = _reach(hl, hw, ch, sh, nx_, ny_)
                                if (
                                    min(pa - ra, pb - rb) - g > cax[jj, 2]
                                    or max(pa + ra, pb + rb) + g < cax[jj, 3]
                                ):
                                    continue
                                p = ci[jj]
                                qx, qy = mx - part_circle[p, 0], my - part_circle[p, 1]
                                rr = rr0 + part_circle[p, 2]
                                if qx * qx + qy * qy > rr * rr:
                                    continue
                                apart = False
                                for ee in range(part_vstart[p], part_vstart[p + 1]):
                                    nx_, ny_ = normals[ee, 0], normals[ee, 1]
                                    pa, pb = x0 * nx_ + y0 * ny_, x * nx_ + y * ny_
                                    ra = _reach(hl, hw, ac, as_, nx_, ny_)
                                    rb = _reach(hl, hw, ch, sh, nx_, ny_)
                                    if (
                                        min(pa - ra, pb - rb) - g > emax[ee] + m
                                        or max(pa + ra, pb + rb) + g < emin[ee] - m
                                    ):
                                        apart = True
                                        break
                                if not apart:
                                    # The end footprints' own axes (a kerb's triangles often need them).
                                    for t in range(4):
                                        c_, s_ = (ac, as_) if t < 2 else (ch, sh)
                                        ux, uy = (c_, s_) if t % 2 == 0 else (-s_, c_)
                                        pa, pb = x0 * ux + y0 * uy, x * ux + y * uy
                                        ra = _reach(hl, hw, ac, as_, ux, uy)
                                        rb = _reach(hl, hw, ch, sh, ux, uy)
                                        vlo, vhi = np.inf, -np.inf
                                        for ee in range(part_vstart[p], part_vstart[p + 1]):
                                            pv = verts[ee, 0] * ux + verts[ee, 1] * uy
                                            vlo, vhi = min(vlo, pv), max(vhi, pv)
                                        if (
                                            min(pa - ra, pb - rb) - g > vhi + m
                                            or max(pa + ra, pb + rb) + g < vlo - m
                                        ):
                                            apart = True
                                            break
                                if not apart:
                                    proven = False
                                    break
                            if not proven:
                                break
                            j += gsz
            if not (fast and hit) and not proven:
                hits = 0
                if not inside:
                    hits = 1 << MAP0  # a centre outside the box is off-road
                else:  # (the cell is only needed where the proof below fails)
                    q = min(int((y - y_lo) * icell), ny - 1) * nx + min(
                        int((x - x_lo) * icell), nx - 1
                    )
                    hits = cfull[q] << MAP0
                    j0, j1 = cs[q], cs[q + 1]
                    if j0 < j1 and not (fast and hits):
                        for j in range(j0, j1):
                            lb = cbit[j]
                            if (bits | hits) & lb:
                                continue  # this layer is already known to be hit
                            # The part's edge that separates best at the cell's centre, first
                            # (stored with the item: one memory access, usually decisive).
                            nx_, ny_ = cax[j, 0], cax[j, 1]
                            proj = x * nx_ + y * ny_
                            r = _reach(hl, hw, ch, sh, nx_, ny_)
                            if proj - r > cax[j, 2] or proj + r < cax[j, 3]:
                                continue
                            p = ci[j]
                            ddx, ddy = x - part_circle[p, 0], y - part_circle[p, 1]
                            rr = rad + part_circle[p, 2]
                            if ddx * ddx + ddy * ddy > rr * rr:
                                continue
                            # Then all the part's edge normals and the footprint's two axes.
                            e0, e1 = part_vstart[p], part_vstart[p + 1]
                            apart = False
                            for e in range(e0, e1):
                                nx_, ny_ = normals[e, 0], normals[e, 1]
                                proj = x * nx_ + y * ny_
                                r = _reach(hl, hw, ch, sh, nx_, ny_)
                                if proj - r > emax[e] + m or proj + r < emin[e] - m:
                                    apart = True
                                    break
                            if apart:
                                continue
                            umin = wmin = np.inf
                            umax = wmax = -np.inf
                            for e in range(e0, e1):
                                qx, qy = verts[e, 0] - x, verts[e, 1] - y
                                u = qx * ch + qy * sh
                                w = qy * ch - qx * sh
                                umin, umax = min(umin, u), max(umax, u)
                                wmin, wmax = min(wmin, w), max(wmax, w)
                            if umin > hl + m or umax < -hl - m or wmin > hw + m or wmax < -hw - m:
                                continue
                            hits |= lb
                            if fast:
                                break
                hit |= hits
            if k > 0 and sweep_on and n > 0 and not proven and not (fast and hit):
                x0, y0, h0 = traj[b, k - 1, 0], traj[b, k - 1, 1], traj[b, k - 1, 2]
                ddx, ddy = x - x0, y - y0
                dh = _wrap(traj[b, k, 2] - h0)
                n = sweep_substeps(arc, abs(dh), rad - m, sweep_tol, sweep_g)
                ax, ay = x0, y0
                hits = 0
                for jj in range(1, n + 1):
                    if jj == n:
                        bx, by, bc, bs = x, y, ch, sh
                    else:
                        bx, by, bc, bs = _sweep_pose(x0, y0, h0, ddx, ddy, dh, jj / n)
                    mx, my = 0.5 * (ax + bx), 0.5 * (ay + by)
                    if mx < x_lo or mx > x_hi or my < y_lo or my > y_hi:
                        hits |= 1 << MAP0
                    else:
                        qm = min(int((my - y_lo) * icell), ny - 1) * nx + min(
                            int((mx - x_lo) * icell), nx - 1
                        )
                        rr0 = rad + 0.5 * math.sqrt((bx - ax) ** 2 + (by - ay) ** 2)
                        for j in range(cs[qm], cs[qm + 1]):
                            lb = cbit[j]
                            if (bits | hit | hits) & lb:
                                continue
                            # Projections of the hull = hull of the two footprints'.
                            nx_, ny_ = cax[j, 0], cax[j, 1]
                            pa, pb = ax * nx_ + ay * ny_, bx * nx_ + by * ny_
                            ra = _reach(hl, hw, ac, as_, nx_, ny_)
                            rb = _reach(hl, hw, bc, bs, nx_, ny_)
                            if (
                                min(pa - ra, pb - rb) > cax[j, 2]
                                or max(pa + ra, pb + rb) < cax[j, 3]
                            ):
                                continue
                            p = ci[j]
                            qx, qy = mx - part_circle[p, 0], my - part_circle[p, 1]
                            rr = rr0 + part_circle[p, 2]
                            if qx * qx + qy * qy > rr * rr:
                                continue
                            e0, e1 = part_vstart[p], part_vstart[p + 1]
                            apart = False
                            for ee in range(e0, e1):
                                nx_, ny_ = normals[ee, 0], normals[ee, 1]
                                pa, pb = ax * nx_ + ay * ny_, bx * nx_ + by * ny_
                                ra = _reach(hl, hw, ac, as_, nx_, ny_)
                                rb = _reach(hl, hw, bc, bs, nx_, ny_)
                                if (
                                    min(pa - ra, pb - rb) > emax[ee] + m
                                    or max(pa + ra, pb + rb) < emin[ee] - m
                                ):
                                    apart = True
                                    break
                            if apart or _hull_apart(
                                ax, ay, ac, as_, bx, by, bc, bs, hl, hw, m, verts, e0, e1
                            ):
                                continue
                            hits |= lb
                            if fast:
                                break
                    if fast and hits:
                        break
                    ax, ay, ac, as_ = bx, by, bc, bs
                hit |= hits
            if hit:
                bits |= hit
                first = min(first, k)
                if fast:
                    break
        out_bits[b] = bits
        out_first[b] = first


@njit(cache=True)
def sweep_substeps(arc, phi, radius, tol, reach):
    """Sub-steps for a step of arc length ``arc`` [m] turning by ``phi`` [rad] (>= 0): enough that
    each sub-step's true swept footprint lies within ``tol`` [m] of the convex hull of its two end
    footprints (sagitta bound ``(arc + radius phi) phi / (8 n^2) <= tol``, ``radius`` the
    footprint's half diagonal) and that each sub-step's chord is at most ``2 reach`` [m]."""
    n = 1.0
    if phi > 0.0:
        n = max(n, math.ceil(math.sqrt((arc + radius * phi) * phi / (8.0 * tol))))
    if reach > 0.0:
        n = max(n, math.ceil(arc / (2.0 * reach)))
    return int(min(n, 4096.0))


@njit(cache=True, inline="always")
def _sweep_pose(x0, y0, h0, dx, dy, dh, u):
    """Pose (x, y, cos h, sin h) a fraction ``u`` along the arc from (x0, y0, h0) whose chord is
    (dx, dy) and whose heading changes by ``dh``: the chord factor sin(u dh/2) / sin(dh/2), the
    chord direction turned by (u - 1) dh / 2, the heading h0 + u dh."""
    bs, bc = sincos(h0 + u * dh)
    f = math.sin(0.5 * u * dh) / math.sin(0.5 * dh) if abs(dh) > 2e-8 else u
    rs, rc = sincos((u - 1.0) * 0.5 * dh)
    return x0 + f * (dx * rc - dy * rs), y0 + f * (dx * rs + dy * rc), bc, bs


@njit(cache=True)
def _hull_apart(ax, ay, ac, as_, bx, by, bc, bs, hl, hw, m, verts, e0, e1):
    """True if an edge normal of the convex hull of footprints a and b separates it from the
    convex part with vertices ``verts[e0:e1]``. The hull's edges lie on the footprints' edges or
    bridge a corner of a to a corner of b, so the footprints' axes and the normals of all 16
    corner-to-corner bridges hold every hull edge normal: with the part's own normals (tried
    before this is called) the separating-axis test is exact."""
    for t in range(20):
        if t < 4:
            c, s = (ac, as_) if t < 2 else (bc, bs)
            ux, uy = (c, s) if t % 2 == 0 else (-s, c)
        else:
            i, j = (t - 4) // 4, (t - 4) % 4
            # Corner i of a, corner j of b: (+l, +w), (-l, +w), (-l, -w), (+l, -w).
            ua = hl if i == 0 or i == 3 else -hl
            wa = hw if i < 2 else -hw
            ub = hl if j == 0 or j == 3 else -hl
            wb = hw if j < 2 else -hw
            cx = (bx + ub * bc - wb * bs) - (ax + ua * ac - wa * as_)
            cy = (by + ub * bs + wb * bc) - (ay + ua * as_ + wa * ac)
            ln = math.sqrt(cx * cx + cy * cy)
            if ln < 1e-12:
                continue
            ux, uy = -cy / ln, cx / ln
        pa, pb = ax * ux + ay * uy, bx * ux + by * uy
        ra = _reach(hl, hw, ac, as_, ux, uy)
        rb = _reach(hl, hw, bc, bs, ux, uy)
        vmin, vmax = np.inf, -np.inf
        for e in range(e0, e1):
            pv = verts[e, 0] * ux + verts[e, 1] * uy
            vmin, vmax = min(vmin, pv), max(vmax, pv)
        if min(pa - ra, pb - rb) > vmax + m or max(pa + ra, pb + rb) < vmin - m:
            return True
    return False


# Encounter classes (``WorldModel.encounters``), as the COLREG kernel classifies waypoint 0.
ENCOUNTERS = (
    "none",
    "head_on",
    "overtaking",
    "overtaken",
    "crossing_give_way",
    "crossing_stand_on",
)


@njit(cache=True)
def _colreg_batch(traj, colreg, obs_traj, hsig, fast, out_bits, out_first, out_enc):
    """Pass 2 (COLREG encounter rules) over the batch; updates out_bits / out_first and writes
    each trajectory's encounter class (index into ENCOUNTERS, from the first enabled rule's
    parameters) to out_enc.

    Active (risk of collision, Rule 7): closing at waypoint 0, range <= range_m, and the
    straight-line closest approach within the look-ahead, at min(t_cpa, lookahead_s), is at most
    cpa_m. Head-on (Rule 14(a), with 14(c)'s "in doubt, assume head-on"): each within
    head_on + max(doubt, doubt_sigmas * hsig[b]) of the other's bow."""
    max_range = -1.0
    for i in range(4):
        if colreg[i, 0] > 0.5:
            max_range = max(max_range, colreg[i, 1])
    cos_ot = np.empty(4)
    for i in range(4):
        cos_ot[i] = math.cos(colreg[i, 4])
    ocs = np.empty((obs_traj.shape[0], 2))  # the observer's heading cos / sin, once per batch
    for k in range(obs_traj.shape[0]):
        ocs[k, 0], ocs[k, 1] = math.cos(obs_traj[k, 2]), math.sin(obs_traj[k, 2])
    T = traj.shape[1]
    for b in range(traj.shape[0]):
        out_enc[b] = 0
        if out_bits[b] & PARSE:
            continue
        bits = out_bits[b]
        first = out_first[b]
        if fast and first == 0:
            continue
        x0, y0, h0, v0 = traj[b, 0, 0], traj[b, 0, 1], traj[b, 0, 2], traj[b, 0, 3]
        ox, oy, ov = obs_traj[0, 0], obs_traj[0, 1], obs_traj[0, 3]
        dx, dy = ox - x0, oy - y0
        r0 = math.sqrt(dx * dx + dy * dy)
        ct, st = math.cos(h0), math.sin(h0)
        co, so = ocs[0, 0], ocs[0, 1]
        vrx = ov * co - v0 * ct
        vry = ov * so - v0 * st
        rdot = dx * vrx + dy * vry
        if rdot >= 0.0 or r0 > max_range:
            continue  # opening, or out of every rule's range: no encounter (the common case)
        dv2 = vrx * vrx + vry * vry
        tcpa = -rdot / dv2 if dv2 > 0.0 else 0.0
        # Bearings without atan2: |bearing| <= a  <=>  (bow unit vector . d) >= |d| cos(a).
        fwd_t = ct * dx + st * dy  # how far the observer is ahead of the target's bow [m]
        port_t = ct * dy - st * dx  # > 0: the observer is on the target's port side
        fwd_o = -(co * dx + so * dy)  # how far the target is ahead of the observer's bow [m]
        kcpa = 0
        dmin = np.inf
        for k in range(T):
            ex, ey = traj[b, k, 0] - obs_traj[k, 0], traj[b, k, 1] - obs_traj[k, 1]
            d2 = ex * ex + ey * ey
            if d2 < dmin:
                dmin = d2
                kcpa = k
        limit = first if fast else T
        enc_set = False
        for i in range(4):
            if colreg[i, 0] < 0.5 or r0 > colreg[i, 1]:
                continue
            tc = min(tcpa, colreg[i, 6])  # the closest approach within the look-ahead [s]
            if math.hypot(dx + vrx * tc, dy + vry * tc) > colreg[i, 2]:
                continue
            val = colreg[i, 5]
            sector = colreg[i, 3] + max(colreg[i, 7], colreg[i, 8] * hsig[b])
            r_ho = r0 * math.cos(min(sector, _PI))
            r_ot = r0 * cos_ot[i]
            head_on = fwd_t >= r_ho and fwd_o >= r_ho
            overtaking = not head_on and fwd_o <= r_ot and fwd_t > r_ot
            overtaken = not head_on and fwd_t <= r_ot
            crossing = not (head_on or overtaking or overtaken)
            if not enc_set:
                enc_set = True
                if head_on:
                    out_enc[b] = 1
                elif overtaking:
                    out_enc[b] = 2
                elif overtaken:
                    out_enc[b] = 3
                else:
                    out_enc[b] = 4 if port_t < 0.0 else 5
            hit = -1
            if i == 0 and overtaking:  # r13: keep clear while overtaking
                for k in range(min(T, limit)):
                    ex, ey = traj[b, k, 0] - obs_traj[k, 0], traj[b, k, 1] - obs_traj[k, 1]
                    if ex * ex + ey * ey < val * val:
                        hit = k
                        break
            elif (i == 1 and head_on) or (i == 3 and crossing and port_t > 0.0):
                # r14 / r17: no net turn to port (CCW) beyond val while the encounter is active
                # (up to the CPA).
                cum = 0.0
                for k in range(1, min(kcpa + 1, limit)):
                    cum += _wrap(traj[b, k, 2] - traj[b, k - 1, 2])
                    if cum > val:
                        hit = k
                        break
                if i == 1 and hit < 0 and 0 < kcpa < T - 1 and kcpa < limit:
                    # r14: pass port to port: at CPA the observer is on the target's port side.
                    bx = obs_traj[kcpa, 0] - traj[b, kcpa, 0]
                    by = obs_traj[kcpa, 1] - traj[b, kcpa, 1]
                    side = _wrap(math.atan2(by, bx) - traj[b, kcpa, 2])
                    if side <= 0.0:
                        hit = kcpa
            elif i == 2 and crossing and port_t < 0.0:
                # r15 give-way: must not cross the observer's course line ahead of it within val.
                e_prev = 0.0
                a_prev = 0.0
                for k in range(min(kcpa + 2, T, limit)):
                    c, s = ocs[k, 0], ocs[k, 1]
                    px, py = traj[b, k, 0] - obs_traj[k, 0], traj[b, k, 1] - obs_traj[k, 1]
                    e = c * py - s * px  # left of the observer's course [m]
                    a = c * px + s * py  # ahead of the observer [m]
                    if k > 0 and e_prev * e <= 0.0 and e_prev != e:
                        u = e_prev / (e_prev - e)
                        a_star = a_prev + u * (a - a_prev)
                        if 0.0 <= a_star <= val:
                            hit = k
                            break
                    e_prev, a_prev = e, a
            if hit >= 0:
                bits |= (R13, R14, R15, R17)[i]
                first = min(first, hit)
        out_bits[b] = bits
        out_first[b] = first


def check_kernel(traj, kp, rp, colreg, obs_traj, box, cell, nx, ny, cs, ci, cfull, cax, cbit,
                 part_vstart, part_circle, verts, normals, emin, emax, lbox, lcell, lnx, lny,
                 ls, li, lsimple, lin_s, lin_i, seg_a, seg_b, seg_lane, seg_flags, lane_hw,
                 lane_dir, lane_channel, lane_speed, fast, out_bits, out_first, hsig=None,
                 out_enc=None, lane_row=None):  # fmt: skip
    """Judge ``traj (B, T, 4)``; write reason bits and the first violating index (T if none).

    ``hsig`` (B,): the heading sigma [rad] of each trajectory's start (Rule 14(c) doubt; zeros if
    None); ``out_enc`` (B,) int64 receives the encounter class (index into ENCOUNTERS).

    Batch kernels rather than one loop calling per-trajectory helpers: numba passes arrays to a
    helper with reference counting, which cost more than a short trajectory's checks.

    ``lane_row``: ``(LaneArrays.cell_row_id, LaneArrays.row_table)`` (None: the kernel reads
    the lane lists only; the verdicts are the same)."""
    if lane_row is None:
        lane_row = (np.zeros(0, dtype=np.int32), np.zeros((1, 10)))
    lrid, lrow = lane_row
    _fused_batch(traj, kp, rp, obs_traj, box, cell, nx, ny, cs, ci, cfull, cax, cbit,
                 part_vstart, part_circle, verts, normals, emin, emax, lbox, lcell, lnx, lny,
                 ls, li, lsimple, lin_s, lin_i, seg_a, seg_b, seg_lane, seg_flags, lane_hw,
                 lane_dir, lane_channel, lane_speed, lrid, lrow, fast, out_bits,
                 out_first)  # fmt: skip
    B = traj.shape[0]
    if out_enc is None:
        out_enc = np.zeros(B, dtype=np.int64)
    if (colreg[:, 0] > 0.5).any():
        if hsig is None:
            hsig = np.zeros(B)
        _colreg_batch(traj, colreg, obs_traj, hsig, fast, out_bits, out_first, out_enc)
    else:
        out_enc[:] = 0
