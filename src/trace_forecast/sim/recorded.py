"""Episodes from recorded traffic: the target is a recorded vehicle, the truth is its recording.

No simulator runs for an imported file (docs/real-traffic.md, "Forecasting recorded vehicles").
``make_recorded_episode(scenario, seed)`` builds the same :class:`~.episode.Episode` as a
simulated one:

* the grid is the scenario's ``dt_s`` from t = 0 (recording time: other agents are looked up at
  the same absolute times by the world model); the target's states on it are its recorded,
  smoothed track (``RecordedVehicle.states``), read at the grid times (every k-th state when
  ``dt_s`` is k recording steps); rows before the track starts repeat its first state (they are
  never observed nor scored);
* observations are sparse noisy samples of those recorded positions on the scenario's
  observation model, starting at the target's first recorded time plus ``first_time_s``:
  intervals uniform in ``[min_interval_s, max_interval_s]`` snapped to the grid, each lost with
  ``dropout_prob``, isotropic Gaussian noise ``position_sigma_m`` truncated at the gate (as for
  simulated episodes, same generator order and seeding);
* the schedule must fit in the track: the last update plus ``horizon_s`` must lie inside it. A
  vehicle is **eligible** when its track covers the longest schedule without dropouts
  (``first_time_s + n_updates · max_interval_s``) plus the horizon, so eligibility does not
  depend on the seed. With dropouts a schedule can be longer; it is then redrawn from the same
  generator until it fits (the recorded files' default has no dropout, so this never happens
  there).

``forecast_settings()`` gives the grid, observation model and evaluation settings the importer
puts into an imported file's spec (one set for every recorded file; docs/real-traffic.md says
why).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..errors import ScenarioError
from .episode import Episode, _observation_times, _observe, _rng

# The grid and observation model of every recorded scenario (docs/real-traffic.md). The recording's
# 0.1 s step is kept (no resampling). The NGSIM tracks of the three shared files last 4.0 s
# (Lankershim, 41 states), 6.0 s (Peachtree) and 10.0 s (US-101): a 2.0 s window of observations
# (6 received: the first plus M1..M5, intervals 0.2-0.4 s) and a 2.0 s horizon fit the longest
# Lankershim tracks, so all three files contribute vehicles with one protocol.
RECORDED_DT_S = 0.1
RECORDED_HORIZON_S = 2.0
RECORDED_OBSERVATION: dict[str, Any] = {
    "first_time_s": 0.0,  # offset from the target's first recorded state [s]
    "min_interval_s": 0.2,
    "max_interval_s": 0.4,
    "position_sigma_m": 0.25,
    "dropout_prob": 0.0,  # a bounded schedule: eligibility is the same for every seed
    "n_updates": 5,
    "gate_sigmas": 3.0,
}
# Γ* on recorded scenarios (docs/real-traffic.md, "Γ* on recorded scenarios"): 4 segments of
# 0.5 s. The car limits of recorded vehicles are CommonRoad's (11.5 m/s², ~1.7-2.1 rad/s): the
# levels are fractions of those, ±0.15 for the gentle corrections real drivers make and ±0.5
# (5.75 m/s², a hard brake) for the rest; a level of ±1 would only add violent members at the
# cost of a Γ* several times larger. Dedup 1.5 m / 15° / 1.5 m/s keeps one update's Γ* near
# 10^3-10^4 members (a few seconds on one busy core with ~25 moving agents).
RECORDED_EVALUATION: dict[str, Any] = {
    "epsilon_m": 2.5,
    "n_hypotheses": 128,
    "max_calls": 12,
    "lattice": {
        "segments": 4,
        "accel_levels": [-0.5, -0.15, 0.0, 0.15, 0.5],
        "curvature_levels": [-0.5, -0.15, 0.0, 0.15, 0.5],
        "heading_samples": 3,
        "speed_samples": 3,
        "dedup_cell_m": 1.5,
        "dedup_heading_deg": 15.0,
        "dedup_speed_mps": 1.5,
    },
}

_REDRAWS = 1000  # schedules tried before giving up (only with dropouts; see the module docstring)


def forecast_settings() -> dict[str, Any]:
    """Spec fields (``dt_s``, ``horizon_s``, ``observation``, ``evaluation``) of a recorded
    scenario, as plain data for :class:`~trace_forecast.scenario.schema.ScenarioSpec`."""
    import copy

    return {
        "dt_s": RECORDED_DT_S,
        "horizon_s": RECORDED_HORIZON_S,
        "observation": dict(RECORDED_OBSERVATION),
        "evaluation": copy.deepcopy(RECORDED_EVALUATION),
    }


def window_s(scenario: Any) -> float:
    """The longest observation schedule without dropouts [s], from the track's first state."""
    o = scenario.spec.observation
    return float(o.first_time_s + o.n_updates * o.max_interval_s)


def _grid_step(scenario: Any) -> int:
    """The scenario's ``dt_s`` in recording steps (the grid must be a whole multiple of it)."""
    rec = scenario.recording
    k = scenario.dt_s / rec.dt_s
    if abs(k - round(k)) > 1e-6 or round(k) < 1:
        raise ScenarioError(
            scenario.source or scenario.id,
            "dt_s",
            f"a recorded scenario's dt_s ({scenario.dt_s} s) must be a whole multiple of the "
            f"recording's step ({rec.dt_s} s)",
        )
    return round(k)


def _track_start_s(scenario: Any, vehicle: Any) -> float:
    """The first grid time at or after the vehicle's first recorded state [s]."""
    dt = scenario.dt_s
    t0 = vehicle.t0_step * scenario.recording.dt_s
    return float(np.ceil(t0 / dt - 1e-9) * dt)


def needed_duration_s(scenario: Any) -> float:
    """Recorded time a target needs: the observation window plus the horizon [s]."""
    return window_s(scenario) + scenario.horizon_s


def is_eligible(scenario: Any, vehicle: Any) -> bool:
    """True when ``vehicle``'s track covers the longest schedule plus the horizon on the grid."""
    _grid_step(scenario)
    rec = scenario.recording
    start = _track_start_s(scenario, vehicle)
    last = vehicle.last_step * rec.dt_s
    return start + needed_duration_s(scenario) <= last + 1e-6


def eligible_ids(scenario: Any) -> list[int]:
    """Ids of the recorded vehicles a forecast episode can be run on, in file order.

    A vehicle is eligible when its track covers the observation window plus the horizon; the
    observer (when it is a recorded vehicle) is not a target.
    """
    rec = scenario.recording
    if rec is None:
        return []
    obs = getattr(getattr(scenario, "observer", None), "vehicle", None)
    obs_id = getattr(obs, "id", None)
    return [v.id for v in rec.vehicles if v.id != obs_id and is_eligible(scenario, v)]


def target_for_run(scenario: Any, run: int) -> int:
    """The target of bench run ``run`` on a recorded scenario: its ``run``-th eligible vehicle."""
    ids = eligible_ids(scenario)
    if not 0 <= int(run) < len(ids):
        raise ScenarioError(
            scenario.source or scenario.id,
            "--runs",
            f"run {run} needs the vehicle number {run + 1} among those with at least "
            f"{needed_duration_s(scenario):g} s recorded, but this file has {len(ids)} "
            f"({', '.join(map(str, ids)) or 'none'}); use --runs {len(ids)} or fewer",
        )
    return ids[int(run)]


def _schedule(
    scenario: Any, rng: np.random.Generator, start_s: float, end_s: float
) -> tuple[np.ndarray, np.ndarray]:
    """Received observation times and update times M1..Mn [s] with the last update ≤ ``end_s``."""
    for _ in range(_REDRAWS):
        times, updates = _observation_times(scenario, rng, start_s)
        if times[-1] <= end_s + 1e-9:
            return times, updates
    raise ScenarioError(
        scenario.source or scenario.id,
        "observation",
        f"no observation schedule fits the target's track in {_REDRAWS} draws; lower "
        "dropout_prob or max_interval_s",
    )


def make_recorded_episode(scenario: Any, seed: int) -> Episode:
    """One seeded forecast episode on the scenario's recorded target (``scenario.target_id``).

    Raises:
        ScenarioError: the scenario has no recording or target, or the target's track is too
            short for the observation window plus the horizon (the message lists the eligible
            ids).
    """
    rec = scenario.recording
    where = scenario.source or scenario.id
    if rec is None or scenario.target_id is None:
        raise ScenarioError(where, "target", "a recorded episode needs a recording and a target id")
    veh = rec.vehicle(scenario.target_id)
    if not is_eligible(scenario, veh):
        ids = eligible_ids(scenario)
        raise ScenarioError(
            where,
            "--target",
            f"vehicle {veh.id} has {veh.n_steps} recorded states "
            f"({(veh.n_steps - 1) * rec.dt_s:g} s); a forecast needs "
            f"{needed_duration_s(scenario):g} s (observations {window_s(scenario):g} s + horizon "
            f"{scenario.horizon_s:g} s). Eligible ids: {', '.join(map(str, ids)) or 'none'}",
        )
    k = _grid_step(scenario)
    dt = scenario.dt_s
    rng = _rng(scenario, seed)
    start = _track_start_s(scenario, veh)
    last = veh.last_step * rec.dt_s
    obs_times, update_times = _schedule(scenario, rng, start, last - scenario.horizon_s)
    n_grid = round(update_times[-1] / dt) + scenario.n_steps + 1
    times = np.arange(n_grid) * dt
    # The track on the grid: recording step t0_step + j maps to grid row (t0_step + j) / k.
    i0 = round(start / dt)
    target = np.empty((n_grid, 4))
    idx = np.arange(i0, n_grid) * k - veh.t0_step
    target[i0:] = veh.states[idx]
    target[:i0] = veh.states[idx[0]]
    observer = np.asarray(scenario.observer.states(times), dtype=float)

    observations = _observe(scenario, rng, target, obs_times)
    return Episode(
        scenario=scenario,
        seed=int(seed),
        behaviour="recorded",
        rare=False,
        times_s=times,
        target=target,
        observer=observer,
        observations=observations,
        update_times_s=update_times,
    )


def with_target(scenario: Any, target_id: int) -> Any:
    """The same imported file with another recorded vehicle as the target (re-imported: the
    target's limits, footprint and the other agents follow it; the importer caches the file)."""
    if scenario.recording is None or int(target_id) == scenario.target_id:
        return scenario
    scenario.recording.vehicle(target_id)  # a clear error naming the known ids
    from ..scenario.commonroad import load_commonroad

    return load_commonroad(scenario.source, target_id=int(target_id))


def scenario_for_run(scenario: Any, run: int, target_id: int | None = None) -> Any:
    """The scenario run ``run`` uses: unchanged for a built-in or YAML task; for a recorded file
    the vehicle ``target_id`` if given, else the file's ``run``-th eligible vehicle."""
    if getattr(scenario, "recording", None) is None:
        return scenario
    tid = target_for_run(scenario, run) if target_id is None else int(target_id)
    return with_target(scenario, tid)
