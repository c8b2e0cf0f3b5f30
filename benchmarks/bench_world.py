"""World-model speed and exactness, measured side by side in one run on one thread.

    NUMBA_NUM_THREADS=1 python benchmarks/bench_world.py [--n 10000] [--repeats 5] [--cpu]

Workloads: B trajectories x 30 waypoints (``rollout`` of random controls) on a 200 m map with 50
rotated rectangles plus a two-lane road, the observer and the rules sep.observer and
road.wrong_way; then every built-in task (trajectories from near the target's initial state).
For each: trajectories/s of the naive shapely loop (per trajectory, per waypoint, per layer), the
shapely 2 vectorised STRtree check (geometry only: all footprints at once), and ours (the full
check: kinematics, map, rules; both ``feasible_mask`` and ``check``), the ratios, and the false
accepts / false rejects of our map verdict against shapely. Also the all-feasible workload (the
feasible trajectories tiled to B), where neither of ours can stop early.

Ours judges the footprint swept between waypoints too (docs/world.md, "Swept footprint"); the
shapely references judge the waypoint footprints. So: false accepts = accepted by ours, rejected
by shapely at a waypoint (must be 0); the waypoint-only configuration (``sweep_tol_m=0``) is
timed beside it and its false-reject rate against shapely printed; "swept rejects" = trajectories
only the sweep between waypoints rejects.
"""

from __future__ import annotations

import os

for _v in ("NUMBA_NUM_THREADS", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from trace_forecast.scenario.registry import builtin_ids, make_scenario  # noqa: E402
from trace_forecast.sim.kinematics import rollout  # noqa: E402
from trace_forecast.world.model import WorldConfig, WorldModel  # noqa: E402
from trace_forecast.world.reference import GeometrySTRtree, geometry_loop  # noqa: E402
from trace_forecast.world.synthetic import base_spec, make, random_rects  # noqa: E402

MAP_CODES = {"map.offroad", "map.collision", "map.restricted"}


def bench_map_scenario():
    s = base_spec("road")
    s["map"] = {
        "bounds": [0.0, 0.0, 200.0, 200.0],
        "obstacles": random_rects(50, 200.0, seed=0),
        "lanes": [
            {
                "id": "east",
                "centerline": [[0, 96], [200, 96]],
                "width_m": 4.0,
                "direction": "forward",
            },
            {
                "id": "west",
                "centerline": [[0, 104], [200, 104]],
                "width_m": 4.0,
                "direction": "backward",
            },
        ],
    }
    s["observer"]["plan"] = {"waypoints": [[0.0, 20.0], [200.0, 180.0]], "speed_mps": 10.0}
    s["rules"] = [
        {"id": "sep.observer", "params": {"min_sep_m": 5.0}},
        {"id": "road.wrong_way", "params": {"max_contraflow_s": 1.0}},
    ]
    return make(s)


def workload(sc, n, rng, around=None):
    lim = sc.limits
    T = 30
    if around is None:
        lo, hi = np.array(sc.bounds[:2]), np.array(sc.bounds[2:])
        xy = rng.uniform(lo, hi, (n, 2))
        h = rng.uniform(-np.pi, np.pi, n)
        v = rng.uniform(0.0, lim.max_speed_mps, n)
    else:
        xy = around[:2] + rng.normal(0, 1.0, (n, 2))
        h = around[2] + rng.normal(0, 0.1, n)
        v = np.clip(around[3] + rng.normal(0, 0.1 * lim.max_speed_mps, n), 0, lim.max_speed_mps)
    ctrl = np.stack(
        [
            rng.uniform(-lim.max_decel_mps2, lim.max_accel_mps2, (n, T - 1)),
            rng.uniform(-1, 1, (n, T - 1)) * lim.max_curvature_1pm * rng.uniform(0, 1, (n, 1)),
        ],
        -1,
    )
    return rollout(np.c_[xy, h, v], ctrl, sc.dt_s, lim)


CLOCK = time.perf_counter  # --cpu: time.process_time (steadier on a shared machine)


def best_rate(fn, n, repeats):
    best = np.inf
    for _ in range(repeats):
        t = CLOCK()
        fn()
        best = min(best, CLOCK() - t)
    return n / best


def run(name, sc, traj, repeats, loop_n=200):
    t = time.perf_counter()
    wm = WorldModel(sc)
    compile_s = time.perf_counter() - t
    wm.feasible_mask(traj[:4])  # jit / cache load outside the timing
    ref = GeometrySTRtree(sc)
    n = len(traj)
    r_loop = best_rate(lambda: geometry_loop(sc, traj[:loop_n]), loop_n, 1)
    r_tree = best_rate(lambda: ref.ok(traj), n, max(1, repeats // 2))
    r_mask = best_rate(lambda: wm.feasible_mask(traj), n, repeats)
    r_check = best_rate(lambda: wm.check(traj), n, repeats)
    v = wm.check(traj)
    ok_ref = ref.ok(traj)
    geo_ok = np.array([not (set(r) & MAP_CODES) for r in v.reasons])
    wm0 = WorldModel(sc, WorldConfig(sweep_tol_m=0.0))  # the footprint at the waypoints only
    wm0.feasible_mask(traj[:4])
    geo_ok0 = np.array([not (set(r) & MAP_CODES) for r in wm0.check(traj).reasons])
    fa = int((geo_ok & ~ok_ref).sum()) + int((geo_ok0 & ~ok_ref).sum())
    fr = float((~geo_ok0 & ok_ref).mean())
    swept = float((~geo_ok & geo_ok0).mean())
    feas = v.feasible
    # The all-feasible workload: no early exit possible.
    good = traj[feas]
    r_mask_ok = r_check_ok = r_tree_ok = r_chunk = r_wp_ok = float("nan")
    if len(good):
        tiled = np.ascontiguousarray(np.resize(good, (n, *good.shape[1:])))
        r_mask_ok = best_rate(lambda: wm.feasible_mask(tiled), n, repeats)
        r_check_ok = best_rate(lambda: wm.check(tiled), n, repeats)
        r_tree_ok = best_rate(lambda: ref.ok(tiled), n, max(1, repeats // 2))
        r_wp_ok = best_rate(lambda: wm0.feasible_mask(tiled), n, repeats)
        # Short chunks (2 waypoints from t0 = 3 dt), as the ground-truth lattice checks them.
        chunk = np.ascontiguousarray(tiled[:, 3:5])
        r_chunk = best_rate(lambda: wm.feasible_mask(chunk, t0_s=3 * sc.dt_s), n, repeats)
    T = traj.shape[1]
    print(
        f"{name:28s} B={n} T={traj.shape[1]} feasible={feas.mean():.3f} compile={compile_s:.3f}s\n"
        f"  trajectories/s: shapely loop {r_loop:,.0f} | shapely STRtree {r_tree:,.0f} | "
        f"ours feasible_mask {r_mask:,.0f} | ours check {r_check:,.0f}\n"
        f"  ratio ours/STRtree: mask {r_mask / r_tree:.1f}x, check {r_check / r_tree:.1f}x; "
        f"ours/loop: mask {r_mask / r_loop:.0f}x\n"
        f"  all-feasible workload: ours feasible_mask {r_mask_ok:,.0f} | ours check "
        f"{r_check_ok:,.0f} | STRtree {r_tree_ok:,.0f} | ratio {r_mask_ok / r_tree_ok:.1f}x "
        f"(check {r_check_ok / r_tree_ok:.1f}x); per waypoint: {1e9 / (r_mask_ok * T):.0f} ns "
        f"(T={T}), {1e9 / (r_chunk * 2):.0f} ns (2-waypoint chunks); waypoints-only "
        f"feasible_mask {r_wp_ok:,.0f} (swept / waypoints-only {r_mask_ok / r_wp_ok:.2f})\n"
        f"  map verdict vs shapely: false accepts {fa}, false-reject rate (waypoints only) "
        f"{fr:.2e}; swept rejects {swept:.2e}"
    )
    return fa


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=10_000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--cpu", action="store_true", help="time CPU seconds, not wall seconds")
    ap.add_argument(
        "--tasks",
        default="",
        help="comma-separated workload names to run (e.g. T5-right-turn-v1,map); default all. "
        "The other workloads are still drawn, so each one's trajectories do not change",
    )
    args = ap.parse_args()
    wanted = {t for t in args.tasks.split(",") if t}
    global CLOCK
    if args.cpu:
        CLOCK = time.process_time
    rng = np.random.default_rng(args.seed)
    print(f"NUMBA_NUM_THREADS={os.environ['NUMBA_NUM_THREADS']}, clock={CLOCK.__name__}")
    sc = bench_map_scenario()
    traj = workload(sc, args.n, rng)
    fa = 0
    if not wanted or "map" in wanted:
        fa += run("200 m map, 50 rectangles", sc, traj, args.repeats)
    for sid in builtin_ids():
        sc = make_scenario(sid)
        i = sc.spec.target.initial
        around = np.array([i.x, i.y, np.radians(i.heading_deg), i.speed_mps])
        traj = workload(sc, args.n, rng, around)
        if not wanted or sid in wanted:
            fa += run(sid, sc, traj, args.repeats)
    print(f"total false accepts: {fa}")


if __name__ == "__main__":
    main()
