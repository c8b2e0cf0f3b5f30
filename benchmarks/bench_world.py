"""World-model speed and exactness, measured side by side in one run on one thread.

    NUMBA_NUM_THREADS=1 python benchmarks/bench_world.py [--n 10000] [--repeats 5] [--cpu]
        [--tasks T4-two-lane-overtaking-v1,...] [--src DIR] [--baseline /tmp/base/src]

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

``--src DIR`` imports ``trace_forecast`` from another source tree. ``--baseline DIR`` also times
this tree and that one side by side on the same trajectories: each in a worker process of its own
(``PYTHONPATH``, its own numba cache), alternating call by call, and prints per row both trees'
best rates, their ratio new/old and the median of the paired ratios (``feasible_mask``, ``check``,
the all-feasible workload, the waypoints-only configuration, 2-waypoint chunks): on a shared
machine absolute rates vary up to 2x between runs, the ratios measured side by side much less.
"""

from __future__ import annotations

import os

for _v in ("NUMBA_NUM_THREADS", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from _src_option import use_src  # noqa: E402  (benchmarks/ is on sys.path when run)

_SRC = use_src()

import trace_forecast  # noqa: E402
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


def _serve() -> None:
    """Baseline worker (``--serve``): one JSON request per stdin line, one answer per line.

    ``{"task": name}`` builds the world models of a row (default and waypoints-only);
    ``{"call": "mask" | "check" | "mask_wp", "file": path, "t0_s": t}`` times one call on the
    saved batch and answers its seconds (the clock of ``--cpu``)."""
    models: dict[str, WorldModel] = {}
    batches: dict[str, np.ndarray] = {}
    print(json.dumps({"ready": trace_forecast.__file__}), flush=True)
    for line in sys.stdin:
        req = json.loads(line)
        if "task" in req:
            sid = req["task"]
            sc = bench_map_scenario() if sid == "map" else make_scenario(sid)
            models = {"": WorldModel(sc), "wp": WorldModel(sc, WorldConfig(sweep_tol_m=0.0))}
            for wm in models.values():
                wm.feasible_mask(np.zeros((1, 2, 4)))  # jit / cache load outside the timing
                wm.check(np.zeros((1, 2, 4)))
            batches = {}
            print(json.dumps({"ok": True}), flush=True)
            continue
        f = req["file"]
        if f not in batches:
            batches[f] = np.load(f)
        x = batches[f]
        wm = models["wp" if req["call"] == "mask_wp" else ""]
        fn = wm.check if req["call"] == "check" else wm.feasible_mask
        t = CLOCK()
        fn(x, t0_s=req.get("t0_s", 0.0))
        print(json.dumps({"s": CLOCK() - t}), flush=True)


class Worker:
    """One source tree's world model in a worker process (``--serve``, ``PYTHONPATH=src``, its own
    numba cache), timing single calls on batches saved to a temporary folder."""

    def __init__(self, src: str, cpu: bool) -> None:
        self.tmp = tempfile.TemporaryDirectory()
        cache = Path(self.tmp.name) / "numba-cache"
        env = dict(os.environ, PYTHONPATH=os.path.abspath(src), NUMBA_CACHE_DIR=str(cache))
        cmd = [sys.executable, __file__, "--serve"] + (["--cpu"] if cpu else [])
        self.proc = subprocess.Popen(
            cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env
        )
        self.where = self._ask(None)["ready"]
        self.files: dict[int, str] = {}

    def _ask(self, req):
        if req is not None:
            self.proc.stdin.write(json.dumps(req) + "\n")
            self.proc.stdin.flush()
        line = self.proc.stdout.readline()
        if not line:
            raise RuntimeError("bench_world: a worker stopped (see its stderr above)")
        return json.loads(line)

    def task(self, name: str) -> None:
        self.files = {}
        self._ask({"task": name})

    def file(self, x: np.ndarray) -> str:
        key = id(x)
        if key not in self.files:
            f = str(Path(self.tmp.name) / f"batch-{len(self.files)}.npy")
            np.save(f, x)
            self.files[key] = f
        return self.files[key]

    def time(self, call: str, x: np.ndarray, t0_s: float = 0.0) -> float:
        return self._ask({"call": call, "file": self.file(x), "t0_s": t0_s})["s"]

    def close(self) -> None:
        self.proc.stdin.close()
        self.proc.wait()
        self.tmp.cleanup()


class Baseline:
    """``--baseline``: this tree and the baseline tree, each in a worker process (the same lean
    process for both, unlike the benchmark's own, which holds shapely's structures), timed call
    by call, alternating which goes first."""

    def __init__(self, src: str, cpu: bool, repeats: int) -> None:
        ours = str(Path(trace_forecast.__file__).resolve().parents[1])
        self.new, self.old = Worker(ours, cpu), Worker(src, cpu)
        self.where = f"{self.old.where} against {self.new.where}"
        self.repeats = repeats

    def task(self, name: str) -> None:
        self.new.task(name)
        self.old.task(name)

    def compare(self, call: str, x: np.ndarray, t0_s: float = 0.0) -> tuple[float, float, float]:
        """Best rates [1/s] of the new and the old tree and the median of the paired ratios
        new / old (one pair per round)."""
        new = old = np.inf
        ratios = []
        for r in range(self.repeats):
            pair = {}
            for w in (self.new, self.old) if r % 2 == 0 else (self.old, self.new):
                pair[id(w)] = w.time(call, x, t0_s)
            new, old = min(new, pair[id(self.new)]), min(old, pair[id(self.old)])
            ratios.append(pair[id(self.old)] / pair[id(self.new)])
        return len(x) / new, len(x) / old, float(np.median(ratios))

    def close(self) -> None:
        self.new.close()
        self.old.close()


def run(name, sid, sc, traj, repeats, loop_n=200, base: Baseline | None = None):
    t = time.perf_counter()
    wm = WorldModel(sc)
    compile_s = time.perf_counter() - t
    wm.feasible_mask(traj[:4])  # jit / cache load outside the timing
    side: dict[str, tuple[float, float, float]] = {}
    if base is not None:
        base.task(sid)

    def ours(key, fn, call, x, t0_s=0.0):
        """Our rate; with a baseline, also both trees' in workers, side by side (``side``)."""
        if base is not None:
            side[key] = base.compare(call, x, t0_s)
        return best_rate(fn, len(x), repeats)

    ref = GeometrySTRtree(sc)
    n = len(traj)
    r_loop = best_rate(lambda: geometry_loop(sc, traj[:loop_n]), loop_n, 1)
    r_tree = best_rate(lambda: ref.ok(traj), n, max(1, repeats // 2))
    r_mask = ours("mask", lambda: wm.feasible_mask(traj), "mask", traj)
    r_check = ours("check", lambda: wm.check(traj), "check", traj)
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
        r_mask_ok = ours("ok_mask", lambda: wm.feasible_mask(tiled), "mask", tiled)
        r_check_ok = ours("ok_check", lambda: wm.check(tiled), "check", tiled)
        r_tree_ok = best_rate(lambda: ref.ok(tiled), n, max(1, repeats // 2))
        r_wp_ok = ours("ok_wp", lambda: wm0.feasible_mask(tiled), "mask_wp", tiled)
        # Short chunks (2 waypoints from t0 = 3 dt), as the ground-truth lattice checks them.
        chunk = np.ascontiguousarray(tiled[:, 3:5])
        t0 = 3 * sc.dt_s
        r_chunk = ours("chunk", lambda: wm.feasible_mask(chunk, t0_s=t0), "mask", chunk, t0)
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
    if base is not None:
        label = {"mask": "feasible_mask", "check": "check", "ok_mask": "all-feasible mask"}
        label |= {"ok_check": "all-feasible check", "ok_wp": "all-feasible waypoints-only mask"}
        label |= {"chunk": "2-waypoint chunks"}
        for k, text in label.items():
            if k in side:
                new, old, med = side[k]
                print(
                    f"  side by side, {text}: new {new:,.0f} | old {old:,.0f} | new/old "
                    f"{new / old:.3f} (best rates), {med:.3f} (median of paired ratios)"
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
    ap.add_argument("--src", default=None, help="import trace_forecast from this source tree")
    ap.add_argument(
        "--baseline",
        default=None,
        help="also time this source tree's world model (e.g. /tmp/base/src) side by side",
    )
    ap.add_argument("--serve", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    global CLOCK
    if args.cpu:
        CLOCK = time.process_time
    if args.serve:
        _serve()
        return
    wanted = {t for t in args.tasks.split(",") if t}
    rng = np.random.default_rng(args.seed)
    print(f"NUMBA_NUM_THREADS={os.environ['NUMBA_NUM_THREADS']}, clock={CLOCK.__name__}")
    print(f"trace_forecast: {trace_forecast.__file__}")
    base = Baseline(args.baseline, args.cpu, args.repeats) if args.baseline else None
    if base is not None:
        print(f"side by side (workers, alternating call by call): old {base.where}")
    sc = bench_map_scenario()
    traj = workload(sc, args.n, rng)
    fa = 0
    try:
        if not wanted or "map" in wanted:
            fa += run("200 m map, 50 rectangles", "map", sc, traj, args.repeats, base=base)
        for sid in builtin_ids():
            sc = make_scenario(sid)
            i = sc.spec.target.initial
            around = np.array([i.x, i.y, np.radians(i.heading_deg), i.speed_mps])
            traj = workload(sc, args.n, rng, around)
            if not wanted or sid in wanted:
                fa += run(sid, sid, sc, traj, args.repeats, base=base)
    finally:
        if base is not None:
            base.close()
    print(f"total false accepts: {fa}")


if __name__ == "__main__":
    main()
