"""Target behaviour policies: closed-loop controllers that turn a behaviour into controls.

A behaviour in a scenario file (``target.behaviours[i]``) names a policy by ``params.mode``:

* ``heading``: hold a heading schedule ``heading = [[t_s, deg to starboard of the initial course],
  ...]`` (starboard = clockwise, i.e. a negative change of the map heading) with a first-order yaw
  controller;
* ``path``: pure pursuit along a reference polyline (``path = [[x, y], ...]`` or ``lane = <lane id>``,
  travelled in the lane's direction) at a lateral offset schedule ``lateral = [[t_s, m to the left
  (+) / right (-)]]``.

Both take ``speed = [[t_s, speed_mps], ...]`` (tracked with a bounded acceleration
``accel_mps2``, default half the limit) and ``time_jitter_s`` (the whole schedule is shifted by a
per-episode uniform offset in ``[-time_jitter_s, +time_jitter_s]``). Schedules are piecewise linear
and held constant outside their first and last times.

Controls are ``[acceleration m/s², curvature 1/m]`` per step; :func:`simulate` integrates them with
:func:`trace_forecast.kinematics.step`, which clips them to the target's limits, so every
simulated trajectory is kinematically feasible by construction. Controllers are vectorised over a
batch of B episodes of the same behaviour (each with its own time shift).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np

from ..errors import ScenarioError
from ..kinematics import arc_step, wrap_angle
from ..scenario.schema import BehaviourSpec, PolicyParamsSpec

# Controller gains per domain: the time constants scale with how fast the agent moves and turns.
_GAINS = {
    "marine": {"heading_tau_s": 4.0, "lookahead_s": 7.0, "lookahead_min_m": 6.0},
    "road": {"heading_tau_s": 0.8, "lookahead_s": 1.0, "lookahead_min_m": 6.0},
}
_PARAM_KEYS = set(PolicyParamsSpec.model_fields)  # validated at load by the schema


@dataclass(frozen=True)
class Schedule:
    """A piecewise-linear function of time, constant outside ``[times[0], times[-1]]``."""

    times_s: np.ndarray
    values: np.ndarray

    def __call__(self, t_s: np.ndarray) -> np.ndarray:
        return np.interp(t_s, self.times_s, self.values)


def _schedule(raw: Any, where: str, field: str) -> Schedule:
    try:
        a = np.asarray(raw, dtype=float)
    except (TypeError, ValueError):
        a = np.empty((0,))
    if a.ndim != 2 or a.shape[1] != 2 or len(a) < 1 or not np.all(np.isfinite(a)):
        raise ScenarioError(
            where, field, "must be a list of [t_s, value] pairs, e.g. [[0, 0.5], [30, 0.4]]"
        )
    if np.any(np.diff(a[:, 0]) <= 0):
        raise ScenarioError(where, field, "times must be strictly increasing")
    return Schedule(a[:, 0], a[:, 1])


@dataclass(frozen=True)
class _Polyline:
    """A reference path (P, 2) [m] with cumulative arc length, for projection and look-ahead."""

    pts: np.ndarray

    @cached_property
    def cum(self) -> np.ndarray:
        return np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(self.pts, axis=0), axis=1))]

    def project(self, xy: np.ndarray) -> np.ndarray:
        """Arc length [m] of the nearest point on the polyline for each ``xy (B, 2)``."""
        p0, p1 = self.pts[:-1], self.pts[1:]
        d = p1 - p0
        seg_len2 = np.maximum(np.sum(d * d, axis=1), 1e-12)
        u = np.clip(np.einsum("bsk,sk->bs", xy[:, None, :] - p0[None], d) / seg_len2, 0.0, 1.0)
        foot = p0[None] + u[..., None] * d[None]
        dist = np.linalg.norm(xy[:, None, :] - foot, axis=2)
        j = np.argmin(dist, axis=1)
        return self.cum[j] + u[np.arange(len(xy)), j] * np.sqrt(seg_len2[j])

    def point_and_normal(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Point (B, 2) and left unit normal (B, 2) at arc lengths ``s``; straight beyond the ends."""
        cum = self.cum
        j = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(cum) - 2)
        p0, p1 = self.pts[j], self.pts[j + 1]
        seg = np.maximum(cum[j + 1] - cum[j], 1e-12)
        t = (p1 - p0) / seg[:, None]
        pos = p0 + (s - cum[j])[:, None] * t
        return pos, np.stack([-t[:, 1], t[:, 0]], axis=1)


class BehaviourPolicy:
    """The controller of one behaviour, vectorised over B episodes.

    Args:
        scenario: the compiled scenario (for the domain, the lanes and the limits).
        behaviour: the behaviour spec from the scenario file.
        initial: ``(B, 4)`` initial states [x m, y m, heading rad, speed m/s].
        time_shift_s: ``(B,)`` per-episode schedule shift [s] (added to every schedule time).
    """

    def __init__(
        self, scenario: Any, behaviour: BehaviourSpec, initial: np.ndarray, time_shift_s: np.ndarray
    ) -> None:
        where = f"{scenario.source or scenario.id}"
        field = f"target.behaviours[{behaviour.name}].params"
        p = dict(behaviour.params)
        unknown = set(p) - _PARAM_KEYS
        if unknown:
            raise ScenarioError(
                where,
                field,
                f"unknown policy parameter(s) {sorted(unknown)}; known: {sorted(_PARAM_KEYS)}",
            )
        self.mode = p.get("mode", "path" if ("path" in p or "lane" in p) else "heading")
        if self.mode not in ("heading", "path"):
            raise ScenarioError(where, field + ".mode", "must be 'heading' or 'path'")
        gains = {**_GAINS[scenario.domain], **{k: float(p[k]) for k in _GAINS["road"] if k in p}}
        self.gains = gains
        self.limits = scenario.limits
        self.accel_mps2 = float(p.get("accel_mps2", 0.5 * self.limits.max_accel_mps2))
        self.shift = np.asarray(time_shift_s, dtype=float)
        self.speed = _schedule(
            p.get("speed", [[0.0, float(initial[0, 3])]]), where, field + ".speed"
        )
        self.h0 = np.asarray(initial[:, 2], dtype=float)
        if self.mode == "heading":
            self.heading = _schedule(p.get("heading", [[0.0, 0.0]]), where, field + ".heading")
        else:
            self.lateral = _schedule(p.get("lateral", [[0.0, 0.0]]), where, field + ".lateral")
            self.path = _Polyline(self._reference(scenario, p, where, field))

    @staticmethod
    def _reference(scenario: Any, p: dict[str, Any], where: str, field: str) -> np.ndarray:
        if "path" in p:
            pts = np.asarray(p["path"], dtype=float)
            if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 2:
                raise ScenarioError(
                    where, field + ".path", "must be a list of at least two [x, y] points"
                )
            return pts
        lane = next((ln for ln in scenario.lanes if ln.id == p.get("lane")), None)
        if lane is None:
            ids = [ln.id for ln in scenario.lanes]
            raise ScenarioError(
                where, field + ".lane", f"no lane {p.get('lane')!r}; map.lanes has {ids}"
            )
        return lane.centerline[::-1] if lane.direction == "backward" else lane.centerline

    def controls(self, state: np.ndarray, t_s: float, dt_s: float) -> np.ndarray:
        """Controls ``(B, 2)`` [accel m/s², curvature 1/m] for states ``(B, 4)`` at time ``t_s``."""
        t = t_s - self.shift  # schedule time of each episode
        v = state[:, 3]
        a = np.clip((self.speed(t + dt_s) - v) / dt_s, -self.accel_mps2, self.accel_mps2)
        vmean = np.maximum(v + 0.5 * a * dt_s, 0.05)
        if self.mode == "heading":
            h_des = self.h0 - np.radians(self.heading(t))  # starboard = clockwise
            err = wrap_angle(h_des - state[:, 2])
            # Turn through the error in about one time constant, but never overshoot within a step.
            yaw = err / max(self.gains["heading_tau_s"], dt_s)
            kappa = yaw / vmean
        else:
            look = np.maximum(self.gains["lookahead_min_m"], self.gains["lookahead_s"] * vmean)
            s = self.path.project(state[:, :2]) + look
            pos, normal = self.path.point_and_normal(s)
            goal = pos + self.lateral(t + look / vmean)[:, None] * normal
            rel = goal - state[:, :2]
            alpha = wrap_angle(np.arctan2(rel[:, 1], rel[:, 0]) - state[:, 2])
            dist = np.maximum(np.linalg.norm(rel, axis=1), 1e-6)
            kappa = 2.0 * np.sin(alpha) / dist  # pure pursuit: the arc through the goal point
        return np.stack([a, kappa], axis=1)


def simulate(
    scenario: Any,
    behaviour: BehaviourSpec,
    initial: np.ndarray,
    n_steps: int,
    time_shift_s: np.ndarray | float = 0.0,
) -> np.ndarray:
    """Closed-loop simulation of one behaviour for B episodes.

    Args:
        scenario: compiled scenario.
        behaviour: which behaviour (from ``scenario.spec.target.behaviours``).
        initial: ``(B, 4)`` [x m, y m, heading rad, speed m/s] at t = 0.
        n_steps: number of ``scenario.dt_s`` steps.
        time_shift_s: ``(B,)`` or scalar shift of the behaviour's schedule [s].

    Returns:
        ``(B, n_steps + 1, 4)`` states on the grid ``k * dt_s``.
    """
    initial = np.atleast_2d(np.asarray(initial, dtype=float))
    shift = np.broadcast_to(np.asarray(time_shift_s, dtype=float), (len(initial),))
    policy = BehaviourPolicy(scenario, behaviour, initial, shift)
    dt = scenario.dt_s
    out = np.empty((len(initial), n_steps + 1, 4))
    out[:, 0] = initial
    for k in range(n_steps):  # closed loop: each control depends on the previous state
        u = policy.controls(out[:, k], k * dt, dt)
        out[:, k + 1] = arc_step(out[:, k], u[:, 0], u[:, 1], dt, scenario.limits)
    return out


def behaviour_by_name(scenario: Any, name: str) -> BehaviourSpec:
    """The behaviour spec called ``name``; a clear error listing the known ones otherwise."""
    for b in scenario.spec.target.behaviours:
        if b.name == name:
            return b
    names = [b.name for b in scenario.spec.target.behaviours]
    raise ScenarioError(
        scenario.source or scenario.id,
        "target.behaviours",
        f"no behaviour {name!r}; known: {names}",
    )
