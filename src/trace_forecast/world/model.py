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

    The absolute tolerances say what rounding a trajectory file must survive (docs/world.md,
    "Tolerances"): a trajectory whose every position, heading and speed lies within
    ``pos_tol_m``, ``angle_tol_rad`` and ``speed_tol_mps`` of one that passes every kinematic
    check passes them too. The defaults cover 4 decimals (5e-5 per value) and a float32 round
    trip of coordinates below 2048 m.

    Attributes:
        rel_tol: relative slack on every kinematic limit (speed, accel, curvature, yaw rate).
        pos_tol_m: how far a waypoint's position may be off [m] (Euclidean).
        angle_tol_rad: how far a waypoint's heading may be off [rad].
        speed_tol_mps: how far a waypoint's speed column may be off [m/s].
        heading_tol_rad: largest angle between a step's chord and ``h_k + dh/2`` (4-column input).
        speed_consistency_rel, speed_consistency_mps: largest gap between a step's arc speed and
            ``(v_k + v_{k+1}) / 2`` (4-column input), relative and absolute [m/s].
        margin_m: footprint gaps below this count as contact (conservative geometry) [m].
        sweep_tol_m: the footprint swept between waypoints is checked so that no clip deeper
            than this passes [m]; 0 checks the footprint at the waypoints only.
        obs_floor_m: added to the observation gate ``gate_sigmas * sigma_m`` [m].
        cell_m: grid cell side [m]; None picks one from the footprint and the map size.
    """

    rel_tol: float = 1e-6
    pos_tol_m: float = 1e-4
    angle_tol_rad: float = 1e-4
    speed_tol_mps: float = 1e-4
    heading_tol_rad: float = 0.01
    speed_consistency_rel: float = 0.01
    speed_consistency_mps: float = 0.01
    margin_m: float = 1e-6
    sweep_tol_m: float = 0.01
    obs_floor_m: float = 1e-3
    cell_m: float | None = None


class WorldModel:
    """Feasibility F(s, s') of trajectories in one scenario. Build once, call many times."""

    def __init__(self, scenario: Scenario, config: WorldConfig | None = None) -> None:
        self.scenario = scenario
        self.config = cfg = config or WorldConfig()
        lim = scenario.limits
        length, width = scenario.footprint
        self._map = compile_map(scenario, cfg.margin_m, cfg.cell_m, sweep=cfg.sweep_tol_m > 0)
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
                cfg.angle_tol_rad,
                cfg.speed_tol_mps,
                cfg.sweep_tol_m,
                self._map.sweep_reach_m,
            ]
        )
        self._reason_cache: dict[int, tuple[str, ...]] = {}

    # --- public API -------------------------------------------------------------------------
    def check(
        self,
        batch: np.ndarray,
        t0_s: float = 0.0,
        observations: Sequence[Observation] | None = None,
        heading_sigma_rad: float | np.ndarray | None = None,
    ) -> Verdict:
        """Judge a batch: every reason code each trajectory breaks and its first violating index.

        Args:
            batch: ``(B, T, 4)`` [x m, y m, heading rad, speed m/s] or ``(B, T, 2)`` [x m, y m]
                (heading and speed then derived, see ``derive_states``); ``(T, D)`` is one
                trajectory. Waypoint k is at ``t0_s + k * dt_s``; T >= 2.
            t0_s: time of waypoint 0 [s] (places the observer and the observations).
            observations: Ω; waypoints are checked against those within the batch's time span.
            heading_sigma_rad: the 1-sigma uncertainty [rad] of the heading at waypoint 0 (scalar
                or ``(B,)``), e.g. the estimate's: COLREG Rule 14(c), a trajectory whose start
                could be head-on within ``doubt_sigmas`` of it is judged head-on. None: 0.

        Returns:
            A :class:`~trace_forecast.core.Verdict`; reasons are in the order of ``kernels.CODES``.
        """
        bits, first, _ = self._run(batch, t0_s, observations, False, heading_sigma_rad)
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
        heading_sigma_rad: float | np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Fast path: ``(feasible (B,) bool, first_violation_step (B,) int, -1 where feasible)``.

        Same verdicts and first steps as :meth:`check`, without reason lists (each trajectory's
        checks stop at its first violation)."""
        bits, first, _ = self._run(batch, t0_s, observations, True, heading_sigma_rad)
        return bits == 0, first

    def encounters(
        self,
        batch: np.ndarray,
        t0_s: float = 0.0,
        heading_sigma_rad: float | np.ndarray | None = None,
    ) -> list[str]:
        """The COLREG encounter each trajectory's waypoint 0 is classified as, one of
        ``kernels.ENCOUNTERS`` (``"none"``: no risk of collision within the look-ahead, or no
        COLREG rule applies); the parameters of the first applied rule of ``COLREG_ROWS``."""
        enc = self._run(batch, t0_s, None, False, heading_sigma_rad)[2]
        return [K.ENCOUNTERS[i] for i in enc.tolist()]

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

    def _run(
        self, batch, t0_s, observations, fast: bool, heading_sigma_rad=None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Reason bits, first violating steps (-1 where feasible) and encounter classes."""
        traj, four = self._prepare(batch)
        B, T = traj.shape[:2]
        t0_s = _finite_t0(t0_s)
        hsig = _heading_sigma(heading_sigma_rad, B)
        kp = self._kp.copy()
        kp[K.K_FOUR] = 1.0 if four else 0.0
        m, ln = self._map, self._lanes
        obs_traj = np.ascontiguousarray(self.observer_states(float(t0_s), T))
        bits = np.zeros(B, dtype=np.int64)
        first = np.zeros(B, dtype=np.int64)
        enc = np.zeros(B, dtype=np.int64)
        K.check_kernel(
            traj, kp, self._rp, self._rules.colreg, obs_traj, m.box, m.cell_m, m.nx, m.ny,
            m.cell_start, m.cell_items, m.cell_full, m.cell_axis, m.cell_bit, m.part_vstart,
            m.part_circle, m.verts, m.normals, m.emin, m.emax, ln.box, ln.cell_m, ln.nx, ln.ny,
            ln.cell_start, ln.cell_items, ln.cell_simple, ln.in_start, ln.in_items, ln.seg_a,
            ln.seg_b, ln.seg_lane, ln.seg_flags, ln.lane_halfw, ln.lane_dir, ln.lane_channel,
            ln.lane_speed, fast, bits, first, hsig, enc, (ln.cell_row_id, ln.row_table),
        )  # fmt: skip
        if self.scenario.recording is not None:  # recorded traffic: every other vehicle
            bits, first = self._agents_check(traj, float(t0_s), bits, first, fast)
        if observations:
            ob_bits, ob_first = self._observation_check(traj, float(t0_s), observations)
            ob_bits[(bits & _bit("parse.invalid")) != 0] = 0  # nothing else is judged there
            bits |= ob_bits
            first = np.where(ob_bits != 0, np.minimum(first, ob_first), first)
        first = np.where(bits == 0, -1, first)
        return bits, first, enc

    def _agents_check(self, traj, t0_s: float, bits, first, fast: bool):
        """Footprint separation from every recorded agent (world/agents.py); ``sep.observer`` /
        ``sep.agent``. Invalid rows are skipped; the fast path checks only before ``first``."""
        from .agents import RECORDED_OVERLAP_TOL_M, agent_bits

        T = traj.shape[1]
        limit = np.where((bits & _bit("parse.invalid")) != 0, 0, first if fast else T)
        a_bits, a_first = agent_bits(
            self.scenario, traj, t0_s, self._kp[K.K_HL], self._kp[K.K_HW],
            -RECORDED_OVERLAP_TOL_M, limit, fast,
        )  # fmt: skip
        return bits | a_bits, np.where(a_bits != 0, np.minimum(first, a_first), first)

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


def _finite_t0(t0_s) -> float:
    """``t0_s`` as a finite float; a NaN or infinite time would place the observer nowhere and
    silently switch every observer rule off."""
    try:
        t = math.nan if isinstance(t0_s, (str, bytes, bool)) else float(t0_s)
    except (TypeError, ValueError):
        t = math.nan
    if not math.isfinite(t):
        raise TrajectoryError(
            f"world model: t0_s must be a finite time [s], got {t0_s!r}; pass the time of"
            " waypoint 0"
        )
    return t


def _heading_sigma(sigma, n: int) -> np.ndarray:
    """``heading_sigma_rad`` as ``(n,)`` finite, non-negative [rad]; a clear error otherwise."""
    if sigma is None:
        return np.zeros(n)
    a = np.asarray(sigma, dtype=float)
    if a.ndim == 0:
        a = np.full(n, float(a))
    if a.shape != (n,) or not np.isfinite(a).all() or (a < 0).any():
        raise TrajectoryError(
            f"world model: heading_sigma_rad must be a finite number >= 0 or one per trajectory"
            f" ({n}), got shape {a.shape}; pass the estimate's heading_sigma_rad or None"
        )
    return np.ascontiguousarray(a)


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
