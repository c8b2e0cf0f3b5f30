"""Smoothing recorded tracks: an extended Rauch–Tung–Striebel smoother on a kinematic model.

Recorded traffic (NGSIM video tracking) is noisy: differentiated raw, it shows accelerations of
20–27 m/s² and yaw rates of 5 rad/s that no car makes, and its velocity field disagrees with its
positions. Judged raw, half the real drivers would be "infeasible". This module estimates the
motion the measurements came from, on the same kinematic model the world model judges:

state ``z = [x m, y m, θ rad, v m/s, a m/s², κ 1/m]``, one step of ``dt``::

    ds = v dt + a dt² / 2                  θ' = θ + κ ds        v' = v + a dt
    x' = x + ds cos(θ + κ ds / 2)          a' = a + w_a         κ' = κ + w_κ
    y' = y + ds sin(θ + κ ds / 2)

with white process noise: jerk ``w_a ~ N(0, (σ_j dt)²)`` and a curvature change that grows with
the *distance travelled*, ``w_κ ~ N(0, σ_κ² (|ds| + s_0))``: the heading can only turn as the
vehicle moves (a queued car does not spin on the spot, whatever the tracker says). Measured are
the positions (``σ_p``) and the recorded orientation (``σ_θ``, gated at 3 σ: the recorded
orientation is sometimes garbage, up to 2.8 rad off the direction of travel on Peachtree). The
recorded velocity is not used: it disagrees with the positions (99th percentile 0.5–3.6 m/s).

A forward extended Kalman filter and the RTS backward pass run over all tracks at once (vectorised
over vehicles, one Python step per time step). Parameters are physical, not fitted to an
acceptance rate; docs/real-traffic.md ("The smoother") gives their justification and the measured
displacements.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

_NX = 6
_BIG = 1e12  # variance of a missing measurement [m² or rad²]


@dataclass(frozen=True)
class SmootherConfig:
    """Noise model of the smoother (docs/real-traffic.md justifies each value).

    Attributes:
        position_sigma_m: position measurement noise [m].
        orientation_sigma_rad: recorded-orientation measurement noise [rad].
        orientation_gate: orientation innovations beyond this many σ are ignored (outliers).
        jerk_sigma_mps3: process noise on the acceleration, as a jerk [m/s³].
        curvature_sigma: curvature change per square-root metre travelled [1/m per √m].
        curvature_floor_m: distance added so the curvature can still settle at a standstill [m].
        heading_sigma_rad: tiny process noise on the heading per step (numerics) [rad].
    """

    position_sigma_m: float = 0.15
    orientation_sigma_rad: float = 0.1
    orientation_gate: float = 3.0
    jerk_sigma_mps3: float = 3.0
    curvature_sigma: float = 0.01
    curvature_floor_m: float = 0.01
    heading_sigma_rad: float = 1e-4


def smooth_tracks(
    tracks: list[np.ndarray], dt_s: float, config: SmootherConfig | None = None
) -> list[np.ndarray]:
    """Smooth recorded tracks.

    Args:
        tracks: each ``(N_i, 4)`` [x m, y m, heading rad, speed m/s] at consecutive steps of
            ``dt_s``; the speed column is used only as the initial prior.
        dt_s: the recording's step [s].
        config: the noise model; defaults to :class:`SmootherConfig`.

    Returns:
        The smoothed tracks, each ``(N_i, 4)`` [x, y, heading (wrapped to [-π, π)), speed >= 0].
        A track of one state is returned unchanged.
    """
    cfg = config or SmootherConfig()
    if not tracks:
        return []
    n = np.array([len(t) for t in tracks])
    V, N = len(tracks), int(n.max())
    meas = np.full((V, N, 3), np.nan)
    for i, t in enumerate(tracks):
        meas[i, : len(t)] = np.asarray(t, dtype=float)[:, :3]
    # The orientation as a continuous angle near each track's start (innovations are wrapped).
    z0 = np.zeros((V, _NX))
    first = np.array([np.asarray(t, dtype=float)[0] for t in tracks])
    z0[:, :3] = first[:, :3]
    z0[:, 3] = np.maximum(first[:, 3], 0.0)
    P0 = np.zeros((V, _NX, _NX))
    P0[:, 0, 0] = P0[:, 1, 1] = cfg.position_sigma_m**2
    P0[:, 2, 2] = 0.3**2
    P0[:, 3, 3] = 2.0**2
    P0[:, 4, 4] = 3.0**2
    P0[:, 5, 5] = 0.05**2
    zs = _smooth(meas, z0, P0, dt_s, cfg)
    out = []
    for i, t in enumerate(tracks):
        if len(t) < 2:
            out.append(np.asarray(t, dtype=float).copy())
            continue
        s = zs[i, : n[i], :4].copy()
        s[:, 2] = np.angle(np.exp(1j * s[:, 2]))
        s[:, 3] = np.maximum(s[:, 3], 0.0)
        out.append(s)
    return out


def _predict(z: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """One model step for ``(V, 6)`` states → next states and the Jacobians ``(V, 6, 6)``.

    Constant acceleration and curvature over the step: the distance is ``v dt + a dt² / 2`` (so a
    step's length is the mean of its two speeds times dt, as the world model reads it) and the
    chord leaves at the mean heading ``θ + κ ds / 2``."""
    x, y, th, v, a, k = z.T
    h2 = 0.5 * dt * dt
    ds = v * dt + a * h2
    mid = th + 0.5 * k * ds
    c, s = np.cos(mid), np.sin(mid)
    zn = np.stack([x + ds * c, y + ds * s, th + k * ds, v + a * dt, a, k], axis=1)
    F = np.broadcast_to(np.eye(_NX), (len(z), _NX, _NX)).copy()
    # chain rule through ds (d/dv = dt, d/da = dt²/2) and mid (d/dθ = 1, d/dds = κ/2, d/dκ = ds/2)
    for col, dds in ((3, dt), (4, h2)):
        F[:, 0, col] = dds * (c - ds * s * 0.5 * k)
        F[:, 1, col] = dds * (s + ds * c * 0.5 * k)
        F[:, 2, col] = k * dds
    F[:, 0, 2] = -ds * s
    F[:, 1, 2] = ds * c
    F[:, 0, 5] = -ds * s * 0.5 * ds
    F[:, 1, 5] = ds * c * 0.5 * ds
    F[:, 2, 5] = ds
    F[:, 3, 4] = dt
    return zn, F


def _process_noise(z: np.ndarray, dt: float, cfg: SmootherConfig) -> np.ndarray:
    V = len(z)
    Q = np.zeros((V, _NX, _NX))
    # White jerk, integrated into acceleration and speed (continuous-time Wiener model).
    q = cfg.jerk_sigma_mps3**2
    Q[:, 3, 3] = q * dt**3 / 3
    Q[:, 3, 4] = Q[:, 4, 3] = q * dt**2 / 2
    Q[:, 4, 4] = q * dt
    ds = np.abs(z[:, 3] * dt + 0.5 * z[:, 4] * dt * dt)
    Q[:, 5, 5] = cfg.curvature_sigma**2 * (ds + cfg.curvature_floor_m)
    Q[:, 2, 2] = cfg.heading_sigma_rad**2
    return Q


def _smooth(
    meas: np.ndarray, z0: np.ndarray, P0: np.ndarray, dt: float, cfg: SmootherConfig
) -> np.ndarray:
    V, N = meas.shape[:2]
    zf = np.empty((V, N, _NX))
    Pf = np.empty((V, N, _NX, _NX))
    zp_all = np.empty((V, N, _NX))
    Pp_all = np.empty((V, N, _NX, _NX))
    F_all = np.empty((V, N, _NX, _NX))
    r_pos, r_th = cfg.position_sigma_m**2, cfg.orientation_sigma_rad**2
    z, P = z0, P0
    for k in range(N):
        if k > 0:
            zn, F = _predict(z, dt)
            F_all[:, k - 1] = F
            P = F @ P @ F.transpose(0, 2, 1) + _process_noise(z, dt, cfg)
            z = zn
        zp_all[:, k], Pp_all[:, k] = z, P
        m = meas[:, k]
        have = np.isfinite(m[:, 0])
        innov = np.nan_to_num(m - z[:, :3])
        innov[:, 2] = np.angle(np.exp(1j * innov[:, 2]))
        S = P[:, :3, :3].copy()
        S_th = S[:, 2, 2] + r_th
        ok_th = have & (innov[:, 2] ** 2 <= cfg.orientation_gate**2 * S_th)
        R = np.zeros((V, 3, 3))
        R[:, 0, 0] = R[:, 1, 1] = np.where(have, r_pos, _BIG)
        R[:, 2, 2] = np.where(ok_th, r_th, _BIG)
        S = S + R
        K = np.linalg.solve(S, P[:, :3, :]).transpose(0, 2, 1)  # P H^T S^-1 (S symmetric)
        z = z + np.einsum("vij,vj->vi", K, innov)
        P = P - K @ P[:, :3, :]
        P = 0.5 * (P + P.transpose(0, 2, 1))
        zf[:, k], Pf[:, k] = z, P
    zs = zf.copy()
    Ps = Pf[:, -1].copy()
    for k in range(N - 2, -1, -1):
        F = F_all[:, k]
        Pp = Pp_all[:, k + 1]
        # G = Pf F^T Pp^-1, via a solve with the symmetric Pp.
        G = np.linalg.solve(Pp, F @ Pf[:, k]).transpose(0, 2, 1)
        d = zs[:, k + 1] - zp_all[:, k + 1]
        zs[:, k] = zf[:, k] + np.einsum("vij,vj->vi", G, d)
        Ps = Pf[:, k] + G @ (Ps - Pp) @ G.transpose(0, 2, 1)
    return zs
