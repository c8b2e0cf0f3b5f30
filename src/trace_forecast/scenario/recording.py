"""Recorded traffic: vehicles with recorded tracks (e.g. imported from a CommonRoad file).

This is the interface between the import (``scenario/commonroad``) and everything that uses a
recording: the multi-agent separation check (``world/agents.py``), forecasting on recordings (the
truth is the recording) and the ``traffic`` command. States are ``[x m, y m, heading rad, speed m/s]``.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from ..errors import ScenarioError


@dataclass(frozen=True, eq=False)
class RecordedVehicle:
    """One recorded dynamic obstacle.

    Attributes:
        id: CommonRoad obstacle id.
        type: CommonRoad obstacle type, e.g. ``"car"``, ``"truck"``, ``"bus"``, ``"motorcycle"``.
        length_m, width_m: footprint rectangle [m].
        t0_step: recording step of ``states[0]`` (its time is ``t0_step * dt_s``).
        raw: ``(N, 4)`` states as recorded.
        states: ``(N, 4)`` states after the documented smoother (``observe/smooth.py``); this is
            what the world model judges and what forecasts are scored against.
    """

    id: int
    type: str
    length_m: float
    width_m: float
    t0_step: int
    raw: np.ndarray
    states: np.ndarray

    @property
    def n_steps(self) -> int:
        """Number of recorded states."""
        return int(self.states.shape[0])

    @property
    def last_step(self) -> int:
        """Recording step of the last state."""
        return self.t0_step + self.n_steps - 1


def interp_states(
    states: np.ndarray, t0_step: int, dt_s: float, t_s: np.ndarray | float
) -> np.ndarray:
    """States of one track at times ``t_s`` [s] (any shape) → ``(*t.shape, 4)``, NaN off the track.

    Linear interpolation between recorded steps; the heading is interpolated along the short arc.
    """
    t = np.asarray(t_s, dtype=float)
    n = states.shape[0]
    u = t / dt_s - t0_step
    inside = (u >= -1e-9) & (u <= n - 1 + 1e-9)
    uc = np.clip(u, 0.0, max(n - 1, 0))
    i0 = np.minimum(np.floor(uc).astype(np.int64), max(n - 2, 0))
    i1 = np.minimum(i0 + 1, n - 1)
    f = (uc - i0)[..., None]
    a, b = states[i0], states[i1]
    out = a + f * (b - a)
    dh = np.angle(np.exp(1j * (b[..., 2] - a[..., 2])))
    out[..., 2] = np.angle(np.exp(1j * (a[..., 2] + f[..., 0] * dh)))
    out[~inside] = np.nan
    return out


@dataclass(frozen=True, eq=False)
class RecordedPath:
    """A recorded vehicle used as the observer: ``states(t_s)`` like :class:`ObserverPath`.

    Outside the recorded interval the vehicle is extrapolated at constant velocity along its first /
    last heading (the observer must exist at every time a hypothesis is judged at).
    """

    vehicle: RecordedVehicle
    dt_s: float

    @property
    def speed_mps(self) -> float:
        """Mean recorded speed [m/s] (for code that reads ``observer.speed_mps``)."""
        return float(np.mean(self.vehicle.states[:, 3]))

    @cached_property
    def waypoints(self) -> np.ndarray:
        """The recorded positions ``(N, 2)`` [m]."""
        return self.vehicle.states[:, :2].copy()

    def states(self, t_s: np.ndarray | float) -> np.ndarray:
        """Observer state ``(..., 4)`` [x m, y m, heading rad, speed m/s] at times ``t_s`` [s]."""
        v = self.vehicle
        t = np.asarray(t_s, dtype=float)
        t_first = v.t0_step * self.dt_s
        t_last = v.last_step * self.dt_s
        out = interp_states(v.states, v.t0_step, self.dt_s, np.clip(t, t_first, t_last))
        for sel, ref, t_ref in (
            (t < t_first, v.states[0], t_first),
            (t > t_last, v.states[-1], t_last),
        ):
            if np.any(sel):
                d = (t[sel] - t_ref) * ref[3]
                out[sel, 0] = ref[0] + d * np.cos(ref[2])
                out[sel, 1] = ref[1] + d * np.sin(ref[2])
                out[sel, 2] = ref[2]
                out[sel, 3] = ref[3]
        return out


@dataclass(frozen=True, eq=False)
class Recording:
    """All recorded dynamic obstacles of one file.

    Attributes:
        source: the file name (no absolute path).
        dt_s: the recording's step [s] (0.1 s for the NGSIM files).
        vehicles: every recorded vehicle, in file order.
    """

    source: str
    dt_s: float
    vehicles: tuple[RecordedVehicle, ...]

    @cached_property
    def _by_id(self) -> dict[int, RecordedVehicle]:
        return {v.id: v for v in self.vehicles}

    @property
    def ids(self) -> list[int]:
        return [v.id for v in self.vehicles]

    def vehicle(self, vid: int) -> RecordedVehicle:
        """The vehicle with CommonRoad id ``vid``; a clear :class:`ScenarioError` if unknown."""
        try:
            return self._by_id[int(vid)]
        except (KeyError, TypeError, ValueError):
            known = ", ".join(str(i) for i in sorted(self._by_id))
            raise ScenarioError(
                self.source,
                "--target",
                f"no recorded dynamic obstacle with id {vid!r}; known ids: {known} "
                "(pick one of them, or leave --target out for the default)",
            ) from None

    @cached_property
    def _padded(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Every track in one ``(V, N_max, 4)`` array (padded with the last state), first steps
        ``(V,)`` and lengths ``(V,)``: interpolation for all vehicles at once."""
        n = np.array([v.n_steps for v in self.vehicles], dtype=np.int64)
        out = np.empty((len(self.vehicles), max(int(n.max(initial=1)), 1), 4))
        for i, v in enumerate(self.vehicles):
            out[i, : v.n_steps] = v.states
            out[i, v.n_steps :] = v.states[-1]
        t0 = np.array([v.t0_step for v in self.vehicles], dtype=np.int64)
        return out, t0, n

    def all_states_at(self, t_s: np.ndarray) -> np.ndarray:
        """Every vehicle's state at times ``t_s`` (T,) → ``(V, T, 4)``, NaN off its track (the
        same values as :func:`interp_states` per vehicle, computed for all vehicles at once)."""
        st, t0, n = self._padded
        t = np.asarray(t_s, dtype=float).reshape(-1)
        u = t[None, :] / self.dt_s - t0[:, None]  # (V, T) in steps of each track
        inside = (u >= -1e-9) & (u <= (n - 1)[:, None] + 1e-9)
        uc = np.clip(u, 0.0, np.maximum(n - 1, 0)[:, None])
        i0 = np.minimum(np.floor(uc).astype(np.int64), np.maximum(n - 2, 0)[:, None])
        i1 = np.minimum(i0 + 1, (n - 1)[:, None])
        f = (uc - i0)[..., None]
        rows = np.arange(len(n))[:, None]
        a, b = st[rows, i0], st[rows, i1]
        out = a + f * (b - a)
        dh = np.remainder(b[..., 2] - a[..., 2] + np.pi, 2 * np.pi) - np.pi
        out[..., 2] = np.remainder(a[..., 2] + f[..., 0] * dh + np.pi, 2 * np.pi) - np.pi
        out[~inside] = np.nan
        return out

    def states_at(
        self, t_s: np.ndarray, exclude: int | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Other agents at times ``t_s`` (T,) [s].

        Returns ``(states (A, T, 4), lengths (A,), widths (A,))`` [m]; a state is NaN where the agent
        is not on the road (outside its recorded interval). ``exclude`` drops one id (the target's).
        """
        t = np.asarray(t_s, dtype=float).reshape(-1)
        vs = [v for v in self.vehicles if exclude is None or v.id != exclude]
        if not vs:
            return np.zeros((0, t.size, 4)), np.zeros(0), np.zeros(0)
        st = np.stack([interp_states(v.states, v.t0_step, self.dt_s, t) for v in vs])
        return (
            st,
            np.array([v.length_m for v in vs], dtype=float),
            np.array([v.width_m for v in vs], dtype=float),
        )
