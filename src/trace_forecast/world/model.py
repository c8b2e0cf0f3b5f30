"""The world model F: kinematic, geometric and rule feasibility of trajectory batches.

``WorldModel(scenario)`` compiles the map once (convex parts, a cell grid, lane segments, rule
parameters; see :mod:`.compile` and :mod:`.rules`); :meth:`WorldModel.check` and
:meth:`WorldModel.feasible_mask` then judge batches ``(B, T, 4)`` [x m, y m, heading rad, speed m/s]
or ``(B, T, 2)`` [x m, y m] on the scenario's ``dt_s`` grid from ``t0_s``. Every check, its reason
code and its parameters are described in docs/world.md.
"""

from __future__ import annotations

import gc
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..core import Observation, Verdict
from ..errors import TrajectoryError
from ..scenario.scenario import Scenario
from ..sim.kinematics import derive_states
from . import kernels as K
from .compile import compile_lanes, compile_map
from .rules import compile_rules


@dataclass(frozen=True)
class WorldConfig:
    """Tolerances of the world model (all small; see docs/world.md).

    Attributes:
        rel_tol: relative slack on every kinematic limit (speed, accel, curvature, yaw rate).
        pos_tol_m: position noise allowed in the curvature and heading tests [m].
        heading_tol_rad: largest angle between a step's chord and ``h_k + dh/2`` (4-column input).
        speed_consistency_rel, speed_consistency_mps: largest gap between a step's arc speed and
            ``(v_k + v_{k+1}) / 2`` (4-column input), relative and absolute [m/s].
        margin_m: footprint gaps below this count as contact (conservative geometry) [m].
        obs_floor_m: added to the observation gate ``gate_sigmas * sigma_m`` [m].
        cell_m: grid cell side [m]; None picks one from the footprint and the map size.
    """

    rel_tol: float = 1e-6
    pos_tol_m: float = 1e-9
    heading_tol_rad: float = 0.01
    speed_consistency_rel: float = 0.01
    speed_consistency_mps: float = 0.01
    margin_m: float = 1e-6
    obs_floor_m: float = 1e-3
    cell_m: float | None = None


class WorldModel:
    """Feasibility F(s, s') of trajectories in one scenario. Build once, call many times."""

    def __init__(self, scenario: Scenario, config: WorldConfig | None = None) -> None:
        self.scenario = scenario
        self.config = cfg = config or WorldConfig()
        lim = scenario.limits
        length, width = scenario.footprint
        self._map = compile_map(scenario, cfg.margin_m, cfg.cell_m)
        self._lanes = compile_lanes(scenario.lanes, self._map)
        rules = compile_rules(scenario)
        self._rules = rules
        self._rp = np.array(
            [
                float(rules.sep_enabled),
                rules.min_sep_m,
                float(rules.r9_enabled),
                rules.port_tolerance_m,
                float(rules.contraflow_enabled),
                rules.max_contraflow_s,
            ]
        )
        if (
            not (rules.contraflow_enabled or rules.r9_enabled)
            and not np.isfinite(self._lanes.lane_speed).any()
        ):
            self._lanes = compile_lanes([], self._map)  # nothing reads lanes: skip their cost
        self._kp = np.array(
            [
                lim.max_speed_mps,
                lim.min_speed_mps,
                lim.max_accel_mps2,
                lim.max_decel_mps2,
                lim.max_curvature_1pm,
                lim.max_yaw_rate_radps,
                scenario.dt_s,
                cfg.rel_tol,
                cfg.pos_tol_m,
                math.sin(cfg.heading_tol_rad),
                cfg.speed_consistency_rel,
                cfg.speed_consistency_mps,
                1.0,
                0.5 * length,
                0.5 * width,
                cfg.margin_m,
            ]
        )
        self._reason_cache: dict[int, tuple[str, ...]] = {}

    # --- public API -------------------------------------------------------------------------
    def check(
        self,
        batch: np.ndarray,
        t0_s: float = 0.0,
        observations: Sequence[Observation] | None = None,
    ) -> Verdict:
        """Judge a batch: every reason code each trajectory breaks and its first violating index.

        Args:
            batch: ``(B, T, 4)`` [x m, y m, heading rad, speed m/s] or ``(B, T, 2)`` [x m, y m]
                (heading and speed then derived, see ``derive_states``); ``(T, D)`` is one
                trajectory. Waypoint k is at ``t0_s + k * dt_s``; T >= 2.
            t0_s: time of waypoint 0 [s] (places the observer and the observations).
            observations: Ω; waypoints are checked against those within the batch's time span.

        Returns:
            A :class:`~trace_forecast.core.Verdict`; reasons are in the order of ``kernels.CODES``.
        """
        bits, first = self._run(batch, t0_s, observations, fast=False)
        return Verdict(
            feasible=bits == 0,
            first_violation_step=first,
            reasons=self._reasons(bits),
        )

    def feasible_mask(
        self,
        batch: np.ndarray,
        t0_s: float = 0.0,
        observations: Sequence[Observation] | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Fast path: ``(feasible (B,) bool, first_violation_step (B,) int, -1 where feasible)``.

        Same verdicts and first steps as :meth:`check`, without reason lists (each trajectory's
        checks stop at its first violation)."""
        bits, first = self._run(batch, t0_s, observations, fast=True)
        return bits == 0, first

    def observer_states(self, t0_s: float, n: int) -> np.ndarray:
        """The observer's ``(n, 4)`` states at ``t0_s + k * dt_s`` (what the rules compare to)."""
        return self.scenario.observer.states(t0_s + self.scenario.dt_s * np.arange(n))

    # --- internals --------------------------------------------------------------------------
    def _prepare(self, batch: np.ndarray) -> tuple[np.ndarray, bool]:
        a = np.asarray(batch, dtype=np.float64)
        if a.ndim == 2:
            a = a[None]
        if a.ndim != 3 or a.shape[2] not in (2, 4) or a.shape[1] < 2:
            raise TrajectoryError(
                f"world model: a batch must be (B, T>=2, 4) [x, y, heading, speed] or (B, T>=2, 2)"
                f" [x, y], got shape {a.shape}; reshape it or pass one trajectory as (T, D)"
            )
        four = a.shape[2] == 4
        if not four:
            with np.errstate(invalid="ignore"):
                a = derive_states(a, self.scenario.dt_s)
        return np.ascontiguousarray(a), four

    def _run(self, batch, t0_s, observations, fast: bool) -> tuple[np.ndarray, np.ndarray]:
        traj, four = self._prepare(batch)
        B, T = traj.shape[:2]
        kp = self._kp.copy()
        kp[K.K_FOUR] = 1.0 if four else 0.0
        m, ln = self._map, self._lanes
        obs_traj = np.ascontiguousarray(self.observer_states(float(t0_s), T))
        bits = np.zeros(B, dtype=np.int64)
        first = np.zeros(B, dtype=np.int64)
        K.check_kernel(
            traj, kp, self._rp, self._rules.colreg, obs_traj, m.box, m.cell_m, m.nx, m.ny,
            m.cell_start, m.cell_items, m.cell_full, m.cell_axis, m.cell_bit, m.part_vstart,
            m.part_circle, m.verts, m.normals, m.emin, m.emax, ln.box, ln.cell_m, ln.nx, ln.ny,
            ln.cell_start, ln.cell_items, ln.cell_simple, ln.in_start, ln.in_items, ln.seg_a,
            ln.seg_b, ln.seg_lane, ln.seg_flags, ln.lane_halfw, ln.lane_dir, ln.lane_channel,
            ln.lane_speed, fast, bits, first,
        )  # fmt: skip
        if observations:
            ob_bits, ob_first = self._observation_check(traj, float(t0_s), observations)
            ob_bits[(bits & _bit("parse.invalid")) != 0] = 0  # nothing else is judged there
            bits |= ob_bits
            first = np.where(ob_bits != 0, np.minimum(first, ob_first), first)
        first = np.where(bits == 0, -1, first)
        return bits, first

    def _observation_check(
        self, traj: np.ndarray, t0_s: float, observations: Sequence[Observation]
    ) -> tuple[np.ndarray, np.ndarray]:
        """``obs.inconsistent`` where the trajectory's position at an observation time (the
        arc of the kinematic model between the waypoints around it) is outside the gate."""
        sc = self.scenario
        dt = sc.dt_s
        B, T = traj.shape[:2]
        gate = sc.spec.observation.gate_sigmas
        bits = np.zeros(B, dtype=np.int64)
        first = np.full(B, T, dtype=np.int64)
        for ob in observations:
            tau = (ob.t_s - t0_s) / dt  # in steps
            if tau < -0.5 - 1e-9 or tau > T - 0.5 + 1e-9:
                continue
            j = int(np.clip(math.floor(tau), 0, T - 2))
            p = _arc_position(traj[:, j], traj[:, j + 1], (tau - j) * dt, dt)
            d = np.hypot(p[:, 0] - ob.xy[0], p[:, 1] - ob.xy[1])
            bad = ~(d <= gate * ob.sigma_m + self.config.obs_floor_m)  # NaN counts as bad
            k = int(np.clip(round(tau), 0, T - 1))
            bits[bad] |= _bit("obs.inconsistent")
            first[bad] = np.minimum(first[bad], k)
        return bits, first

    def _reasons(self, bits: np.ndarray) -> list[list[str]]:
        """One fresh list of codes per trajectory, from the reason bits (a cached tuple per
        distinct bit pattern)."""
        codes = bits.tolist()
        cache = self._reason_cache
        for u in set(codes).difference(cache):
            cache[u] = tuple(c for i, c in enumerate(K.CODES) if u >> i & 1)
        # B new lists would trigger the cyclic garbage collector's full passes over the whole
        # heap (more time than the checks themselves); lists of strings make no cycles.
        was_enabled = gc.isenabled()
        gc.disable()
        try:
            return [list(cache[u]) if u else [] for u in codes]
        finally:
            if was_enabled:
                gc.enable()


def _bit(code: str) -> int:
    return 1 << K.CODES.index(code)


def _arc_position(s0: np.ndarray, s1: np.ndarray, tau_s: float, dt_s: float) -> np.ndarray:
    """Position ``(B, 2)`` [m] at ``tau_s`` after ``s0`` on the constant-curvature,
    constant-acceleration arc from ``s0`` to ``s1`` ``(B, 4)`` (exact for ``rollout``)."""
    d = s1[:, :2] - s0[:, :2]
    chord = np.hypot(d[:, 0], d[:, 1])
    dh = (s1[:, 2] - s0[:, 2] + np.pi) % (2 * np.pi) - np.pi
    v0, v1 = s0[:, 3], s1[:, 3]
    mean = 0.5 * (v0 + v1)
    dist = v0 * tau_s + 0.5 * (v1 - v0) / dt_s * tau_s**2  # arc travelled by tau [m]
    with np.errstate(invalid="ignore", divide="ignore"):
        f = np.where(mean * dt_s > 1e-12, dist / (mean * dt_s), tau_s / dt_s)
        arc = chord * _inv_sinc(0.5 * dh)
        start = np.arctan2(d[:, 1], d[:, 0]) - 0.5 * dh  # heading at s0 implied by the arc
        sub = f * arc / _inv_sinc(0.5 * f * dh)  # chord of the sub-arc [m]
    ang = start + 0.5 * f * dh
    return s0[:, :2] + sub[:, None] * np.c_[np.cos(ang), np.sin(ang)]


def _inv_sinc(x: np.ndarray) -> np.ndarray:
    """x / sin(x), 1 at 0."""
    x = np.abs(x)
    small = x < 1e-6
    xs = np.where(small, 1.0, x)
    return np.where(small, 1.0 + x * x / 6.0, xs / np.sin(xs))
