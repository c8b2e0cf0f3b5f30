"""CommonRoad import and multi-agent world-model speed, measured side by side in one run, one core.

    NUMBA_NUM_THREADS=1 python benchmarks/bench_commonroad.py [--n 20000] [--repeats 5]

1. Import: ``load_commonroad`` end to end (safe XML parse, smoothing every track, map building,
   spec validation; caches cleared before each repeat) for each shared file; the 600 kB files
   must take < 2 s.
2. Raw vs smoothed recorded tracks: how far the smoother moved the positions, and |acceleration|,
   |yaw rate| and the speed column against the positions before and after (docs/real-traffic.md).
3. World model with moving agents: B hypotheses of 2 s (21 waypoints at 0.1 s) from a recorded
   target's state in Lankershim traffic, random controls within the car limits (``rollout``),
   judged by ``feasible_mask`` and ``check`` with 30 moving agents (the 24 recorded vehicles but
   the target, plus 7 copies of the target's neighbours 8 m behind themselves: a denser queue),
   with 1 agent (the observer alone), and on the same map without any recording (the map-only
   world model). Prints trajectories/s and the ratios; the target is >= 3e5 trajectories/s with
   30 agents.
"""

from __future__ import annotations

import os

for _v in ("NUMBA_NUM_THREADS", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import logging  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from trace_forecast.scenario.commonroad import _imported, load_commonroad  # noqa: E402
from trace_forecast.scenario.recording import Recording  # noqa: E402
from trace_forecast.sim.kinematics import rollout  # noqa: E402
from trace_forecast.world.model import WorldModel  # noqa: E402

DATA = Path(__file__).resolve().parents[1] / "tests" / "data" / "commonroad"
logging.getLogger("trace_forecast.scenario.commonroad").setLevel(logging.ERROR)


def bench_import(repeats: int) -> None:
    print("== import (load_commonroad, cold: caches cleared) ==")
    for f in sorted(DATA.glob("*.xml")):
        times = []
        for _ in range(repeats):
            _imported.cache_clear()
            t = time.perf_counter()
            load_commonroad(f)
            times.append(time.perf_counter() - t)
        best = min(times)
        kb = f.stat().st_size / 1000
        ok = "OK" if best < 2.0 else "SLOW"
        print(f"{f.name:28s} {kb:6.0f} kB  best {best:.3f} s  median {np.median(times):.3f} s  "
              f"(< 2 s: {ok})")  # fmt: skip


def _with_agents(sc, n_agents: int):
    """The scenario with exactly ``n_agents`` agents besides the target (observer included)."""
    rec = sc.recording
    tgt = rec.vehicle(sc.target_id)
    others = [v for v in rec.vehicles if v.id != tgt.id]
    if n_agents <= len(others):
        keep = [v for v in others if v.id == sc.observer.vehicle.id]
        keep += [v for v in others if v not in keep][: n_agents - 1]
    else:
        # Copies of the target's nearest neighbours, 8 m behind themselves along their heading.
        d = [np.nanmin(np.hypot(*(v.states[:, :2] - tgt.states[0, :2]).T)) for v in others]
        extra = []
        for j, i in enumerate(np.argsort(d)[: n_agents - len(others)]):
            v = others[i]
            s = v.states.copy()
            s[:, 0] -= 8.0 * np.cos(s[:, 2])
            s[:, 1] -= 8.0 * np.sin(s[:, 2])
            extra.append(dataclasses.replace(v, id=10**6 + j, states=s, raw=s))
        keep = others + extra
    new = Recording(source=rec.source, dt_s=rec.dt_s, vehicles=(tgt, *keep))
    return dataclasses.replace(sc, recording=new)


def _hypotheses(sc, n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    v = sc.recording.vehicle(sc.target_id)
    lim = sc.limits
    T = sc.n_steps
    ctl = np.empty((n, T, 2))
    ctl[:, :, 0] = rng.uniform(-0.3, 0.3, (n, 1)) * lim.max_accel_mps2
    ctl[:, :, 1] = rng.uniform(-0.02, 0.02, (n, 1))
    init = np.repeat(v.states[10][None], n, axis=0)
    return rollout(init, ctl, sc.dt_s, lim)


def _rate(fn, batch, t0, repeats: int) -> float:
    fn(batch[:64], t0_s=t0)  # compile / warm up
    best = np.inf
    for _ in range(repeats):
        t = time.perf_counter()
        fn(batch, t0_s=t0)
        best = min(best, time.perf_counter() - t)
    return len(batch) / best


def bench_agents(n: int, repeats: int) -> None:
    print(f"\n== world model with moving agents (B = {n}, 21 waypoints, one core) ==")
    base = load_commonroad(DATA / "USA_Lanker-1_1_T-1.xml", target_id=1245, observer_id=1231)
    t0 = 1.0
    batch = _hypotheses(base, n, seed=0)
    rows = {}
    for label, sc in (
        ("30 agents", _with_agents(base, 30)),
        ("1 agent", _with_agents(base, 1)),
        ("map only (no recording)", dataclasses.replace(base, recording=None)),
    ):
        wm = WorldModel(sc)
        n_agents = 0 if sc.recording is None else len(sc.recording.vehicles) - 1
        fast = _rate(wm.feasible_mask, batch, t0, repeats)
        full = _rate(wm.check, batch, t0, repeats)
        feas = wm.feasible_mask(batch, t0_s=t0)[0].mean()
        rows[label] = (fast, full)
        print(f"{label:26s} agents {n_agents:2d}  feasible_mask {fast:12,.0f} traj/s  "
              f"check {full:12,.0f} traj/s  (feasible {feas:.0%})")  # fmt: skip
    f30, c30 = rows["30 agents"]
    f1, c1 = rows["1 agent"]
    f0, c0 = rows["map only (no recording)"]
    print(f"ratio 30 agents / 1 agent:   feasible_mask {f30 / f1:.2f}  check {c30 / c1:.2f}")
    print(f"ratio 30 agents / map only:  feasible_mask {f30 / f0:.2f}  check {c30 / c0:.2f}")
    print(f">= 3e5 traj/s with 30 agents (feasible_mask): {'OK' if f30 >= 3e5 else 'NO'}")


def _kin(s: np.ndarray, dt: float) -> dict[str, np.ndarray]:
    d = np.diff(s[:, :2], axis=0)
    return {
        "accel": np.diff(s[:, 3]) / dt,
        "yaw_rate": np.angle(np.exp(1j * np.diff(s[:, 2]))) / dt,
        "speed_vs_positions": np.hypot(*d.T) / dt - 0.5 * (s[1:, 3] + s[:-1, 3]),
    }


def smoother_stats() -> None:
    """Raw and smoothed figures of every recorded track (docs/real-traffic.md, "The smoother")."""
    print("\n== recorded tracks: raw vs smoothed (|value|: median / 99th pct / max) ==")

    def pct(x):
        a = np.abs(np.concatenate(x))
        return f"{np.median(a):6.3f} {np.percentile(a, 99):6.3f} {a.max():6.3f}"

    for f in sorted(DATA.glob("*.xml")):
        rec = load_commonroad(f).recording
        vs = [v for v in rec.vehicles if v.n_steps >= 3]
        moved = [np.hypot(*(v.states[:, :2] - v.raw[:, :2]).T) for v in vs]
        print(f"{f.name}: smoothing moved positions [m] {pct(moved)}")
        for key, unit in (("accel", "m/s2"), ("yaw_rate", "rad/s"), ("speed_vs_positions", "m/s")):
            raw = [_kin(v.raw, rec.dt_s)[key] for v in vs]
            sm = [_kin(v.states, rec.dt_s)[key] for v in vs]
            print(f"   {key:18s} [{unit:5s}] raw {pct(raw)}   smoothed {pct(sm)}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=20000)
    ap.add_argument("--repeats", type=int, default=5)
    a = ap.parse_args()
    bench_import(a.repeats)
    smoother_stats()
    bench_agents(a.n, a.repeats)


if __name__ == "__main__":
    main()
