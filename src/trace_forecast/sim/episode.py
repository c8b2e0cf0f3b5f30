"""One seeded episode: the target's true behaviour, the observer's plan, the observations.

``make_episode(scenario, seed)`` draws, in this fixed order from one numpy Generator seeded by
``(seed, crc32(scenario.id))``: the behaviour (by weight), the initial-state jitter, the schedule's
time shift, the observation intervals, the dropouts and the position noise. Same seed, same
episode, on any machine.

Observation model (docs/decisions.md): intervals uniform in ``[min_interval_s, max_interval_s]``,
each observation time snapped to the ``dt_s`` grid, each lost with ``dropout_prob``, isotropic
Gaussian position noise ``position_sigma_m`` truncated at ``gate_sigmas`` sigmas (resampled beyond:
the true state is then always inside the world model's observation gate, so a true future is never
flagged ``obs.inconsistent`` by construction). Update M_i (index ``i - 1`` here) is the i-th
received observation after the first. :class:`UpdateIndex` names both counts, so no caller
converts one into the other by hand.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..core import Observation, StateEstimate
from ..errors import InputError, TrajectoryError
from ..observe.estimate import estimate_state
from .policies import behaviour_by_name, simulate


@dataclass(frozen=True, order=True)
class UpdateIndex:
    """One measurement update, counted both ways: ``zero_based`` (0 is M1; what an
    :class:`Episode`'s methods and ``viz`` take) and :attr:`number` (1 is M1; what results.csv's
    ``update`` column, run.json and the figures' titles show).

    An :class:`Episode`'s methods accept an ``UpdateIndex`` wherever they take an index.
    """

    zero_based: int

    def __post_init__(self) -> None:
        z = self.zero_based
        if isinstance(z, bool) or not isinstance(z, int | np.integer) or z < 0:
            raise InputError(f"an update index is a whole number ≥ 0 (0 is M1), got {z!r}")
        object.__setattr__(self, "zero_based", int(z))

    @classmethod
    def from_number(cls, number: int) -> UpdateIndex:
        """The update M``number`` (1-based, as in results.csv's ``update`` column)."""
        if isinstance(number, bool) or not isinstance(number, int | np.integer) or number < 1:
            raise InputError(f"an update number is a whole number ≥ 1 (1 is M1), got {number!r}")
        return cls(int(number) - 1)

    @property
    def number(self) -> int:
        """1-based: 1 is M1."""
        return self.zero_based + 1

    @property
    def label(self) -> str:
        """``"M1"``, ``"M2"``, ..."""
        return f"M{self.number}"

    def __index__(self) -> int:
        # So an UpdateIndex indexes a list of per-update values (Γ* per update, records) directly.
        return self.zero_based


def _zero_based(update_index: int | UpdateIndex) -> int:
    return update_index.zero_based if isinstance(update_index, UpdateIndex) else update_index


@dataclass(frozen=True, eq=False)  # arrays inside: compare fields explicitly
class Episode:
    """A simulated episode on the scenario's ``dt_s`` grid from t = 0.

    Attributes:
        scenario: the compiled scenario.
        seed: the seed it was made from.
        behaviour: name of the target's behaviour; ``rare`` whether it is marked rare.
        times_s: ``(N,)`` grid times [s].
        target: ``(N, 4)`` true target states [x m, y m, heading rad, speed m/s].
        observer: ``(N, 4)`` observer states from its known plan.
        observations: the received observations (noisy positions), in time order.
        update_times_s: ``(n_updates,)`` times of the measurement updates M1..Mn [s].
    """

    scenario: Any
    seed: int
    behaviour: str
    rare: bool
    times_s: np.ndarray
    target: np.ndarray
    observer: np.ndarray
    observations: tuple[Observation, ...]
    update_times_s: np.ndarray

    @property
    def n_updates(self) -> int:
        return len(self.update_times_s)

    def updates(self) -> tuple[UpdateIndex, ...]:
        """Every update of the episode, M1 first."""
        return tuple(UpdateIndex(j) for j in range(self.n_updates))

    def _check(self, update_index: int | UpdateIndex) -> int:
        update_index = _zero_based(update_index)
        if not 0 <= update_index < self.n_updates:
            raise TrajectoryError(
                f"update_index {update_index} out of range: this episode has updates 0..{self.n_updates - 1}"
                " (0 is M1)"
            )
        return round(self.update_times_s[update_index] / self.scenario.dt_s)

    def update_step(self, update_index: int | UpdateIndex) -> int:
        """Grid index of update ``update_index`` (0 = M1)."""
        return self._check(update_index)

    def observations_until(self, update_index: int | UpdateIndex) -> tuple[Observation, ...]:
        """Ω(t) at update ``update_index`` (0 = M1): every observation up to and including it."""
        self._check(update_index)
        t = self.update_times_s[_zero_based(update_index)]
        return tuple(o for o in self.observations if o.t_s <= t + 1e-9)

    def estimate(self, update_index: int | UpdateIndex) -> StateEstimate:
        """ŝ at update ``update_index`` (0 = M1), from the last two observations."""
        lim = self.scenario.limits
        return estimate_state(
            self.observations_until(update_index),
            min_speed_mps=lim.min_speed_mps,
            max_speed_mps=lim.max_speed_mps,
        )

    def true_future(self, update_index: int | UpdateIndex) -> np.ndarray:
        """The target's true states ``(n_steps + 1, 4)`` from update ``update_index`` (0 = M1)."""
        k = self._check(update_index)
        return self.target[k : k + self.scenario.n_steps + 1].copy()

    def observer_future(self, update_index: int | UpdateIndex) -> np.ndarray:
        """The observer's states ``(n_steps + 1, 4)`` over the same window."""
        k = self._check(update_index)
        return self.observer[k : k + self.scenario.n_steps + 1].copy()


def _rng(scenario: Any, seed: int) -> np.random.Generator:
    # Every episode's draws start here, so every caller (CLI or Python) gets the same clear error
    # instead of numpy's "expected non-negative integer" traceback.
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise InputError(
            f"seed must be a whole number ≥ 0 (it seeds numpy), got {seed!r}; e.g. --seed 0"
        )
    return np.random.default_rng([int(seed), zlib.crc32(scenario.id.encode())])


def _observation_times(
    scenario: Any, rng: np.random.Generator, start_s: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """Received observation times (snapped to the grid) and the update times M1..Mn [s], the
    first observation ``first_time_s`` after ``start_s``."""
    o = scenario.spec.observation
    dt = scenario.dt_s
    need = o.n_updates + 1
    t = start_s + o.first_time_s
    received: list[float] = []
    while len(received) < need:
        ts = round(t / dt) * dt
        keep = rng.random() >= o.dropout_prob
        if keep and (not received or ts > received[-1] + 1e-9):
            received.append(ts)
        t += rng.uniform(o.min_interval_s, o.max_interval_s)
    times = np.asarray(received)
    return times, times[1:]


def _noise(rng: np.random.Generator, n: int, sigma_m: float, gate_sigmas: float) -> np.ndarray:
    """Isotropic Gaussian noise (n, 2) [m], resampled where its radius exceeds the gate."""
    e = rng.normal(0.0, 1.0, (n, 2))
    for _ in range(100):  # P(r > 3) = 1.1 % per draw, so this ends after a round or two
        bad = np.hypot(e[:, 0], e[:, 1]) >= gate_sigmas
        if not bad.any():
            break
        e[bad] = rng.normal(0.0, 1.0, (int(bad.sum()), 2))
    return e * sigma_m


def _observe(
    scenario: Any, rng: np.random.Generator, target: np.ndarray, obs_times: np.ndarray
) -> tuple[Observation, ...]:
    """Noisy positions of ``target (N, 4)`` (on the scenario's grid) at ``obs_times`` [s]."""
    o = scenario.spec.observation
    idx = np.round(obs_times / scenario.dt_s).astype(int)
    z = target[idx, :2] + _noise(rng, len(idx), o.position_sigma_m, o.gate_sigmas)
    return tuple(
        Observation(t_s=float(t), xy=(float(x), float(y)), sigma_m=o.position_sigma_m)
        for t, (x, y) in zip(obs_times, z, strict=True)
    )


def make_episode(scenario: Any, seed: int, *, behaviour: str | None = None) -> Episode:
    """Simulate one seeded episode.

    Args:
        scenario: a compiled :class:`~trace_forecast.scenario.scenario.Scenario`.
        seed: any int; with the scenario id it fixes every random draw.
        behaviour: force this behaviour (by name) instead of drawing one by weight; the other draws
            are unchanged, so ``behaviour=`` only swaps the policy.

    Returns:
        An :class:`Episode` long enough for the last update plus ``horizon_s``. For a scenario
        with a recording (an imported CommonRoad file) no simulator runs: the target is the
        recorded vehicle ``scenario.target_id`` (:mod:`.recorded`; ``behaviour`` is ignored).
    """
    if getattr(scenario, "recording", None) is not None:
        from .recorded import make_recorded_episode

        return make_recorded_episode(scenario, seed)
    rng = _rng(scenario, seed)
    spec = scenario.spec
    behaviours = spec.target.behaviours
    w = np.array([b.weight for b in behaviours], dtype=float)
    drawn = behaviours[int(rng.choice(len(behaviours), p=w / w.sum()))]
    b = behaviour_by_name(scenario, behaviour) if behaviour is not None else drawn

    ini = spec.target.initial
    jit = spec.target.initial_jitter
    base = np.array([ini.x, ini.y, np.radians(ini.heading_deg), ini.speed_mps])
    half = (
        np.array([jit.x, jit.y, np.radians(jit.heading_deg), jit.speed_mps])
        if jit is not None
        else np.zeros(4)
    )
    initial = base + rng.uniform(-1.0, 1.0, 4) * half
    lim = scenario.limits
    initial[3] = np.clip(initial[3], lim.min_speed_mps, lim.max_speed_mps)
    shift = rng.uniform(-1.0, 1.0) * float(b.params.get("time_jitter_s", 0.0))

    obs_times, update_times = _observation_times(scenario, rng)
    dt = scenario.dt_s
    n_grid = round(update_times[-1] / dt) + scenario.n_steps + 1
    times = np.arange(n_grid) * dt
    target = simulate(scenario, b, initial[None], n_grid - 1, shift)[0]
    observer = scenario.observer.states(times)

    observations = _observe(scenario, rng, target, obs_times)
    return Episode(
        scenario=scenario,
        seed=int(seed),
        behaviour=b.name,
        rare=b.rare,
        times_s=times,
        target=target,
        observer=observer,
        observations=observations,
        update_times_s=update_times,
    )
