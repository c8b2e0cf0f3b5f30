"""World-model verdicts of two source trees on the same saved batches: mismatches must be 0.

    python benchmarks/compare_world_verdicts.py [--old-src /tmp/base/src] [--n 2000]

Builds batches for every built-in task and the benchmark map (``bench_world.py``): random
rollouts near the target's start (4 columns and the same positions as ``[x, y]`` rows), their
feasible subset, Γ* members of ``ground_truth()`` (T4 and T5: seeds 0-2, updates 0 and 2; the
others: seed 0, update 0) and the same members moved sideways and turned a little, so that
footprints and swept footprints graze kerbs and obstacles. Saves them (``np.save``) to a temp
folder, runs a worker per tree in a subprocess (``PYTHONPATH`` = that tree's ``src``), each
judging every batch with ``WorldModel(sc)._run`` on both paths (``check``: reason bits, first
violation steps, encounter classes; ``feasible_mask``: reason bits, first steps), with the
default configuration and with ``sweep_tol_m=0``, and counts the trajectories where any of these
differ. Exit status 1 if any do.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
NEW_SRC = HERE.parent / "src"
CONFIGS = {"default": {}, "waypoints-only": {"sweep_tol_m": 0.0}}


def _worker(folder: Path) -> None:
    """Judge every batch of ``folder/manifest.json`` with the tree on ``sys.path``."""
    from trace_forecast.scenario.registry import make_scenario
    from trace_forecast.world.model import WorldConfig, WorldModel

    sys.path.insert(0, str(HERE))
    import bench_world as bw

    manifest = json.loads((folder / "manifest.json").read_text())
    models: dict[tuple[str, str], WorldModel] = {}
    out = {}
    for entry in manifest:
        sid = entry["task"]
        for cname, cfg in CONFIGS.items():
            key = (sid, cname)
            if key not in models:
                sc = bw.bench_map_scenario() if sid == "map" else make_scenario(sid)
                models[key] = WorldModel(sc, WorldConfig(**cfg))
            wm = models[key]
            batch = np.load(folder / entry["file"])
            bits, first, enc = wm._run(batch, entry["t0_s"], None, False)
            fbits, ffirst, _ = wm._run(batch, entry["t0_s"], None, True)
            tag = f"{entry['file']}|{cname}"
            out[tag + "|bits"], out[tag + "|first"], out[tag + "|enc"] = bits, first, enc
            out[tag + "|fast_bits"], out[tag + "|fast_first"] = fbits, ffirst
    np.savez(folder / f"verdicts-{os.environ['COMPARE_TAG']}.npz", **out)


def _batches(n: int, folder: Path) -> list[dict]:
    """Build and save the batches; returns the manifest."""
    from trace_forecast.evaluate.groundtruth import ground_truth
    from trace_forecast.scenario.registry import builtin_ids, make_scenario
    from trace_forecast.sim.episode import make_episode
    from trace_forecast.world.model import WorldModel

    sys.path.insert(0, str(HERE))
    import bench_world as bw

    rng = np.random.default_rng(0)
    manifest: list[dict] = []

    def save(task: str, name: str, batch: np.ndarray, t0_s: float = 0.0) -> None:
        if len(batch) == 0:
            return
        f = f"{task}-{name}.npy"
        np.save(folder / f, np.ascontiguousarray(batch, dtype=np.float64))
        manifest.append({"task": task, "file": f, "t0_s": float(t0_s), "n": len(batch)})

    def graze(members: np.ndarray, reps: int = 3) -> np.ndarray:
        """Members moved sideways (up to 1.5 m) and turned (up to 3 degrees) as a whole."""
        out = []
        for _ in range(reps):
            m = members.copy()
            side = rng.uniform(-1.5, 1.5, (len(m), 1))
            turn = rng.uniform(-0.05, 0.05, (len(m), 1))
            h0 = m[:, :1, 2]
            m[..., 0] += -np.sin(h0) * side
            m[..., 1] += np.cos(h0) * side
            # Turn about the first waypoint.
            x0, y0 = m[:, :1, 0], m[:, :1, 1]
            dx, dy = m[..., 0] - x0, m[..., 1] - y0
            c, s = np.cos(turn), np.sin(turn)
            m[..., 0], m[..., 1] = x0 + c * dx - s * dy, y0 + s * dx + c * dy
            m[..., 2] += turn
            out.append(m)
        return np.concatenate(out)

    sc = bw.bench_map_scenario()
    traj = bw.workload(sc, n, rng)
    save("map", "random", traj)
    save("map", "random-xy", traj[..., :2])
    ok = WorldModel(sc).feasible_mask(traj)[0]
    save("map", "feasible", traj[ok])
    save("map", "graze", graze(traj[ok]))
    for sid in builtin_ids():
        sc = make_scenario(sid)
        i = sc.spec.target.initial
        around = np.array([i.x, i.y, np.radians(i.heading_deg), i.speed_mps])
        traj = bw.workload(sc, n, rng, around)
        save(sid, "random", traj)
        save(sid, "random-xy", traj[..., :2])
        ok = WorldModel(sc).feasible_mask(traj)[0]
        save(sid, "feasible", traj[ok])
        save(sid, "graze-feasible", graze(traj[ok]))
        road = sid.startswith(("T4", "T5"))
        for seed in (0, 1, 2) if road else (0,):
            for upd in (0, 2) if road else (0,):
                est = make_episode(sc, seed).estimate(upd)
                gt = ground_truth(sc, est)
                members = gt.trajectories
                if len(members) > 3000:  # a spread subset keeps the run short
                    members = members[rng.choice(len(members), 3000, replace=False)]
                save(sid, f"gt-s{seed}-u{upd}", members, gt.t0_s)
                save(sid, f"gt-s{seed}-u{upd}-graze", graze(members, 2), gt.t0_s)
    (folder / "manifest.json").write_text(json.dumps(manifest, indent=1))
    return manifest


def _run_tree(src: str, folder: Path, tag: str) -> dict:
    env = dict(os.environ, PYTHONPATH=src, COMPARE_TAG=tag, NUMBA_NUM_THREADS="1")
    subprocess.run([sys.executable, __file__, "--worker", str(folder)], env=env, check=True)
    with np.load(folder / f"verdicts-{tag}.npz") as z:
        return {k: z[k] for k in z.files}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--old-src", default="/tmp/base/src", help="the old tree's src folder")
    ap.add_argument("--new-src", default=str(NEW_SRC), help="the new tree's src folder")
    ap.add_argument("--n", type=int, default=2000, help="random rollouts per task")
    ap.add_argument("--worker", default="", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.worker:
        _worker(Path(a.worker))
        return 0
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        manifest = _batches(a.n, folder)
        old = _run_tree(a.old_src, folder, "old")
        new = _run_tree(a.new_src, folder, "new")
        total = bad = 0
        for entry in manifest:
            for cname in CONFIGS:
                tag = f"{entry['file']}|{cname}"
                diff = np.zeros(entry["n"], dtype=bool)
                for field in ("bits", "first", "enc", "fast_bits", "fast_first"):
                    diff |= old[f"{tag}|{field}"] != new[f"{tag}|{field}"]
                feas = float((old[f"{tag}|bits"] == 0).mean())
                total += entry["n"]
                bad += int(diff.sum())
                print(
                    f"{entry['file']:44s} {cname:15s} n={entry['n']:6d} feasible={feas:.3f} "
                    f"mismatches={int(diff.sum())}"
                )
        print(f"total: {total} trajectory verdicts compared, mismatches={bad}")
        return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
