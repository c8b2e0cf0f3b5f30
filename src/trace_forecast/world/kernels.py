"""The world model's hot loop: one numba kernel over a batch, one pass per trajectory.

Per trajectory, in this order (the fast path stops each pass at the first violation found so far,
so it never does work that cannot lower ``first_violation_step``):

1. per-waypoint and per-step checks: speed, acceleration, curvature, yaw rate, heading consistency,
   separation from the observer, lanes (wrong way / oncoming lane, speed limits, Rule 9);
2. COLREG encounter rules (classified at the first waypoint, judged over the batch's waypoints);
3. the footprint against the convex map parts (separating-axis test, closed sets: touching is a
   hit, and every gap below ``margin_m`` counts as touching, which makes the test conservative).

Violation indices: a waypoint check at waypoint k reports k; a step check for k -> k+1 reports k+1.
Reason codes are bits of an int64 in the order of :data:`CODES`.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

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
) = range(16)
# Layout of the rule vector ``rp``.
R_SEP_ON, R_SEP, R_R9_ON, R_R9_TOL, R_CF_ON, R_CF_S = range(6)

_PI = math.pi
_TWO_PI = 2.0 * math.pi


@njit(cache=True, inline="always")
def _wrap(a):
    """Angle wrapped to [-pi, pi) [rad]; the branch skips the float modulo in the common case."""
    if -_PI <= a < _PI:
        return a
    return (a + _PI) % _TWO_PI - _PI


@njit(cache=True, inline="always")
def _cell_of(x, y, box, cell, nx, ny):
    """Grid cell index of a point, -1 outside the grid's box."""
    if x < box[0] or x > box[2] or y < box[1] or y > box[3]:
        return -1
    ix = min(int((x - box[0]) / cell), nx - 1)
    iy = min(int((y - box[1]) / cell), ny - 1)
    return iy * nx + ix


@njit(cache=True, inline="always")
def _lanes_at(x, y, h, j0, j1, li, seg_a, seg_b, seg_lane, seg_flags, lane_hw, lane_dir,
              lane_channel, lane_speed, best, bseg, r9_tol):  # fmt: skip
    """Lanes containing the point (x, y) among the cell's segments ``li[j0:j1]`` and what they
    imply for a target heading ``h``.

    Returns (contraflow, rule-9 violation, speed limit [m/s]); ``best``/``bseg`` are scratch.
    Called only for cells with segments: a call per waypoint with this many array arguments
    costs more than the whole kinematic check."""
    for j in range(j0, j1):
        s = li[j]
        ax, ay = seg_a[s, 0], seg_a[s, 1]
        ex, ey = seg_b[s, 0] - ax, seg_b[s, 1] - ay
        t = ((x - ax) * ex + (y - ay) * ey) / (ex * ex + ey * ey)
        f = seg_flags[s]
        if ((f & 1) and t < 0.0) or ((f & 2) and t > 1.0):
            continue  # beyond a flat end cap
        tc = min(max(t, 0.0), 1.0)
        px, py = ax + tc * ex - x, ay + tc * ey - y
        d2 = px * px + py * py
        lane = seg_lane[s]
        if d2 <= lane_hw[lane] * lane_hw[lane] and d2 < best[lane]:
            best[lane] = d2
            bseg[lane] = s
    ch, sh = math.cos(h), math.sin(h)
    directed = False
    agree = False
    r9 = False
    limit = -1.0
    for j in range(j0, j1):
        lane = seg_lane[li[j]]
        if best[lane] == np.inf:
            continue
        best[lane] = np.inf  # reset scratch; a lane is handled once
        s = bseg[lane]
        ax, ay = seg_a[s, 0], seg_a[s, 1]
        ex, ey = seg_b[s, 0] - ax, seg_b[s, 1] - ay
        along = ch * ex + sh * ey
        if lane_dir[lane] != 0:
            directed = True
            if along * lane_dir[lane] >= 0.0:
                agree = True
        if lane_channel[lane] == 1:
            left = (ex * (y - ay) - ey * (x - ax)) / math.sqrt(ex * ex + ey * ey)
            port = left if along >= 0.0 else -left
            if port > r9_tol:
                r9 = True
        limit = max(limit, lane_speed[lane])
    return directed and not agree, r9, (np.inf if limit < 0.0 else limit)


@njit(cache=True, inline="always")
def _local_pass(traj, b, kp, rp, obs_traj, box, cell, nx, ny, ls, li, seg_a, seg_b, seg_lane,
                seg_flags, lane_hw, lane_dir, lane_channel, lane_speed, best, bseg, fast):  # fmt: skip
    T = traj.shape[1]
    four = kp[K_FOUR] > 0.5
    rel, pos = kp[K_REL], kp[K_POS]
    vmax_t = kp[K_VMAX] * (1.0 + rel) + 1e-9
    vmin_t = kp[K_VMIN] * (1.0 - rel) - 1e-9
    dt = kp[K_DT]
    amax_t = (kp[K_AMAX] * (1.0 + rel) + 1e-9) * dt
    dmax_t = (kp[K_DMAX] * (1.0 + rel) + 1e-9) * dt
    kmax_t = kp[K_KMAX] * (1.0 + rel)
    wmax_t = (kp[K_WMAX] * (1.0 + rel) + 1e-12) * dt
    sep2 = rp[R_SEP] * rp[R_SEP]
    lanes_on = len(seg_a) > 0
    bits = 0
    first = T
    run = 0
    for k in range(T):
        x, y, h, v = traj[b, k, 0], traj[b, k, 1], traj[b, k, 2], traj[b, k, 3]
        if v > vmax_t or v < vmin_t:
            bits |= SPEED
            first = min(first, k)
        if rp[R_SEP_ON] > 0.5:
            dx, dy = x - obs_traj[k, 0], y - obs_traj[k, 1]
            if dx * dx + dy * dy < sep2:
                bits |= SEP
                first = min(first, k)
        q = _cell_of(x, y, box, cell, nx, ny) if lanes_on else -1
        if q >= 0 and ls[q] < ls[q + 1]:
            contra, r9, limit = _lanes_at(x, y, h, ls[q], ls[q + 1], li, seg_a, seg_b, seg_lane,
                                          seg_flags, lane_hw, lane_dir, lane_channel, lane_speed,
                                          best, bseg, rp[R_R9_TOL])  # fmt: skip
            if v > limit * (1.0 + rel) + 1e-9:
                bits |= SPEED
                first = min(first, k)
            if r9 and rp[R_R9_ON] > 0.5:
                bits |= R9
                first = min(first, k)
            run = run + 1 if contra else 0
            if rp[R_CF_ON] > 0.5 and run > 0 and run * dt > rp[R_CF_S] + 1e-9:
                bits |= ONCOMING if rp[R_CF_S] > 0.0 else WRONG
                first = min(first, k)
        else:
            run = 0
        if k < T - 1:
            x1, y1, h1, v1 = traj[b, k + 1, 0], traj[b, k + 1, 1], traj[b, k + 1, 2], traj[b, k + 1, 3]
            dx, dy = x1 - x, y1 - y
            chord = math.sqrt(dx * dx + dy * dy)
            dh = _wrap(h1 - h)
            half = 0.5 * abs(dh)
            sin_half = math.sin(half)
            arc = chord * (half / sin_half) if half > 1e-8 else chord * (1.0 + half * half / 6.0)
            step = k + 1
            if arc > vmax_t * dt or arc < vmin_t * dt:
                bits |= SPEED
                first = min(first, step)
            if v1 - v > amax_t or v - v1 > dmax_t:
                bits |= ACCEL
                first = min(first, step)
            # 2 sin(|dh|/2) / chord <= kmax, written so a zero chord (turning in place) fails.
            if 2.0 * sin_half > kmax_t * (chord + pos):
                bits |= CURV
                first = min(first, step)
            if abs(dh) > wmax_t:
                bits |= YAW
                first = min(first, step)
            if four:
                bad = False
                if chord > pos:
                    mid = h + 0.5 * dh
                    ux, uy = math.cos(mid), math.sin(mid)
                    along = dx * ux + dy * uy
                    perp = abs(dx * uy - dy * ux)
                    bad = along <= 0.0 or perp > kp[K_HSIN] * chord + pos
                mean_v = 0.5 * (v + v1)
                if abs(arc / dt - mean_v) > kp[K_SREL] * abs(mean_v) + kp[K_SABS]:
                    bad = True
                if bad:
                    bits |= HEAD
                    first = min(first, step)
        if fast and first <= k + 1:
            break
    return bits, first


@njit(cache=True, inline="always")
def _colreg_pass(traj, b, colreg, obs_traj, bits, first, fast):
    T = traj.shape[1]
    x0, y0, h0, v0 = traj[b, 0, 0], traj[b, 0, 1], traj[b, 0, 2], traj[b, 0, 3]
    ox, oy, oh, ov = obs_traj[0, 0], obs_traj[0, 1], obs_traj[0, 2], obs_traj[0, 3]
    dx, dy = ox - x0, oy - y0
    r0 = math.sqrt(dx * dx + dy * dy)
    rel_t = _wrap(math.atan2(dy, dx) - h0)  # observer's bearing from the target's bow (CCW +)
    rel_o = _wrap(math.atan2(-dy, -dx) - oh)  # target's bearing from the observer's bow
    vrx = ov * math.cos(oh) - v0 * math.cos(h0)
    vry = ov * math.sin(oh) - v0 * math.sin(h0)
    rdot = dx * vrx + dy * vry
    dv2 = vrx * vrx + vry * vry
    tcpa = -rdot / dv2 if dv2 > 0.0 else 0.0
    dcpa = math.hypot(dx + vrx * tcpa, dy + vry * tcpa)
    kcpa = 0
    dmin = np.inf
    for k in range(T):
        d = math.hypot(traj[b, k, 0] - obs_traj[k, 0], traj[b, k, 1] - obs_traj[k, 1])
        if d < dmin:
            dmin = d
            kcpa = k
    limit = first if fast else T
    for i in range(4):
        if colreg[i, 0] < 0.5 or r0 > colreg[i, 1] or rdot >= 0.0 or dcpa > colreg[i, 2]:
            continue
        ho, ot, val = colreg[i, 3], colreg[i, 4], colreg[i, 5]
        head_on = abs(rel_t) <= ho and abs(rel_o) <= ho
        overtaking = abs(rel_o) >= ot and abs(rel_t) < ot
        overtaken = abs(rel_t) >= ot
        crossing = not (head_on or overtaking or overtaken)
        hit = -1
        if i == 0 and overtaking:  # r13: keep clear while overtaking
            for k in range(min(T, limit)):
                d = math.hypot(traj[b, k, 0] - obs_traj[k, 0], traj[b, k, 1] - obs_traj[k, 1])
                if d < val:
                    hit = k
                    break
        elif (i == 1 and head_on) or (i == 3 and crossing and rel_t > 0.0):
            # r14 / r17: no net turn to port (CCW) beyond val while the encounter is active (to CPA).
            cum = 0.0
            for k in range(1, min(kcpa + 1, limit)):
                cum += _wrap(traj[b, k, 2] - traj[b, k - 1, 2])
                if cum > val:
                    hit = k
                    break
            if i == 1 and hit < 0 and 0 < kcpa < T - 1 and kcpa < limit:
                # r14: pass port to port: at CPA the observer is on the target's port side.
                side = _wrap(math.atan2(obs_traj[kcpa, 1] - traj[b, kcpa, 1],
                                        obs_traj[kcpa, 0] - traj[b, kcpa, 0]) - traj[b, kcpa, 2])  # fmt: skip
                if side <= 0.0:
                    hit = kcpa
        elif i == 2 and crossing and rel_t < 0.0:
            # r15 give-way: must not cross the observer's course line ahead of it within val.
            e_prev = 0.0
            a_prev = 0.0
            for k in range(min(kcpa + 2, T, limit)):
                c, s = math.cos(obs_traj[k, 2]), math.sin(obs_traj[k, 2])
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
    return bits, first


@njit(cache=True, inline="always")
def _sat(cx, cy, c, s, hl, hw, m, p, part_vstart, verts, normals, emin, emax):
    """Does the rectangle (centre, axis (c, s), half sizes) come within ``m`` of convex part p?"""
    v0, v1 = part_vstart[p], part_vstart[p + 1]
    for e in range(v0, v1):
        nx_, ny_ = normals[e, 0], normals[e, 1]
        proj = cx * nx_ + cy * ny_
        r = hl * abs(c * nx_ + s * ny_) + hw * abs(c * ny_ - s * nx_)
        if proj - r > emax[e] + m or proj + r < emin[e] - m:
            return False
    umin = vmin = np.inf
    umax = vmax = -np.inf
    for e in range(v0, v1):
        qx, qy = verts[e, 0] - cx, verts[e, 1] - cy
        u = qx * c + qy * s
        w = qy * c - qx * s
        umin, umax = min(umin, u), max(umax, u)
        vmin, vmax = min(vmin, w), max(vmax, w)
    return not (umin > hl + m or umax < -hl - m or vmin > hw + m or vmax < -hw - m)


@njit(cache=True, inline="always")
def _geom_pass(traj, b, kp, box, cell, nx, ny, cs, ci, cfull, part_layer, part_vstart,
               part_circle, verts, normals, emin, emax, bits, first, fast):  # fmt: skip
    T = traj.shape[1]
    hl, hw, m = kp[K_HL], kp[K_HW], kp[K_MARGIN]
    rad = math.sqrt(hl * hl + hw * hw) + m
    limit = first if fast else T
    for k in range(limit):
        x, y = traj[b, k, 0], traj[b, k, 1]
        hits = 0
        if x < box[0] or x > box[2] or y < box[1] or y > box[3]:
            hits = 1 << MAP0
        else:
            ix = min(int((x - box[0]) / cell), nx - 1)
            iy = min(int((y - box[1]) / cell), ny - 1)
            q = iy * nx + ix
            hits = cfull[q] << MAP0
            j0, j1 = cs[q], cs[q + 1]
            if j0 < j1 and not (fast and hits):
                h = traj[b, k, 2]
                c, s = math.cos(h), math.sin(h)
                for j in range(j0, j1):
                    p = ci[j]
                    lb = 1 << (MAP0 + part_layer[p])
                    if (bits | hits) & lb:
                        continue  # this layer is already known to be hit
                    ddx, ddy = x - part_circle[p, 0], y - part_circle[p, 1]
                    rr = rad + part_circle[p, 2]
                    if ddx * ddx + ddy * ddy > rr * rr:
                        continue
                    if _sat(x, y, c, s, hl, hw, m, p, part_vstart, verts, normals, emin, emax):
                        hits |= lb
                        if fast:
                            break
        if hits:
            bits |= hits
            first = min(first, k)
            if fast:
                break
    return bits, first


@njit(cache=True)
def check_kernel(traj, kp, rp, colreg, obs_traj, box, cell, nx, ny, cs, ci, cfull, part_layer,
                 part_vstart, part_circle, verts, normals, emin, emax, ls, li, seg_a, seg_b,
                 seg_lane, seg_flags, lane_hw, lane_dir, lane_channel, lane_speed, fast,
                 out_bits, out_first):  # fmt: skip
    """Judge ``traj (B, T, 4)``; write reason bits and the first violating index (T if none)."""
    B, T = traj.shape[0], traj.shape[1]
    best = np.full(max(len(lane_hw), 1), np.inf)
    bseg = np.zeros(max(len(lane_hw), 1), dtype=np.int64)
    any_colreg = False
    for i in range(4):
        if colreg[i, 0] > 0.5:
            any_colreg = True
    for b in range(B):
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
        if bad >= 0:
            out_bits[b] = PARSE
            out_first[b] = bad
            continue
        bits, first = _local_pass(traj, b, kp, rp, obs_traj, box, cell, nx, ny, ls, li, seg_a,
                                  seg_b, seg_lane, seg_flags, lane_hw, lane_dir, lane_channel,
                                  lane_speed, best, bseg, fast)  # fmt: skip
        if any_colreg and not (fast and first == 0):
            bits, first = _colreg_pass(traj, b, colreg, obs_traj, bits, first, fast)
        bits, first = _geom_pass(traj, b, kp, box, cell, nx, ny, cs, ci, cfull, part_layer,
                                 part_vstart, part_circle, verts, normals, emin, emax, bits,
                                 first, fast)  # fmt: skip
        out_bits[b] = bits
        out_first[b] = first
