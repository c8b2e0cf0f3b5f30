"""Peak memory of ``check`` on large trajectory FILEs: streamed (now) vs whole-file (before).

Writes a FILE of N T4 trajectories (31 waypoints x [x, y, heading, speed], the true episode plus
noise, 4 decimals), then runs each reader in a fresh process and prints its peak RSS (ru_maxrss)
and wall time side by side. The whole-file reader is what ``check`` did before issue 11 (json.load
of the file, one float array per trajectory, one stacked batch per shape); it is run only up to
``--max-inmemory`` trajectories because at 10^6 it needs ~10 GB.

    python benchmarks/bench_check_memory.py --n 100000 1000000
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

TASK = "T4"


def write_file(path: Path, n: int, seed: int = 0) -> None:
    from trace_forecast.scenario.registry import make_scenario
    from trace_forecast.sim.episode import make_episode

    sc = make_scenario(TASK)
    base = make_episode(sc, 0).target[8 : 8 + sc.n_steps + 1]
    rng = np.random.default_rng(seed)
    with path.open("w") as f:
        f.write(f'{{"t0_s": 2.0, "dt_s": {sc.dt_s}, "trajectories": [')
        for s in range(0, n, 10_000):
            k = min(10_000, n - s)
            a = base + rng.normal(0.0, 0.3, (k, *base.shape)) * (rng.random((k, 1, 1)) < 0.5)
            body = json.dumps(np.round(a, 4).tolist())[1:-1]
            f.write((", " if s else "") + body)
        f.write("]}")


def _inmemory(path: str) -> int:
    """The pre-issue-11 reader, kept here only as the baseline."""
    from trace_forecast.scenario.registry import make_scenario
    from trace_forecast.world.model import WorldModel

    sc = make_scenario(TASK)
    data = json.loads(Path(path).read_text())
    wm = WorldModel(sc)
    groups: dict[tuple[int, ...], list[int]] = {}
    arrays = [np.asarray(t, dtype=float) for t in data["trajectories"]]
    for i, a in enumerate(arrays):
        groups.setdefault(a.shape, []).append(i)
    n_ok = 0
    for idx in groups.values():
        n_ok += int(wm.check(np.stack([arrays[i] for i in idx]), t0_s=data["t0_s"]).feasible.sum())
    return n_ok


def _streamed(path: str) -> int:
    from trace_forecast.cli.check_cmds import _json_chunks, check_verdicts

    v = check_verdicts(TASK, path)
    with open(os.devnull, "w") as out:  # the --json output, streamed as the CLI does
        for piece in _json_chunks(v):
            out.write(piece)
    return int(v.feasible.sum())


def _child(mode: str, path: str) -> None:
    t = time.perf_counter()
    n_ok = {"inmemory": _inmemory, "streamed": _streamed}[mode](path)
    dt = time.perf_counter() - t
    peak_mib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB on Linux
    print(json.dumps({"feasible": n_ok, "seconds": dt, "peak_mib": peak_mib}))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--n", type=int, nargs="+", default=[100_000, 1_000_000])
    ap.add_argument("--max-inmemory", type=int, default=100_000)
    args = ap.parse_args()
    env = {**os.environ, "OMP_NUM_THREADS": "1", "NUMBA_NUM_THREADS": "1"}
    print(f"{'N':>9} {'file MiB':>9} {'reader':>9} {'peak MiB':>9} {'s':>7} {'feasible':>9}")
    with tempfile.TemporaryDirectory() as tmp:
        for n in args.n:
            p = Path(tmp) / f"traj_{n}.json"
            write_file(p, n)
            size = p.stat().st_size / 2**20
            res = {}
            for mode in ("streamed", "inmemory"):
                if mode == "inmemory" and n > args.max_inmemory:
                    continue
                out = subprocess.run(
                    [sys.executable, __file__, "--child", mode, str(p)],
                    capture_output=True,
                    text=True,
                    env=env,
                    check=True,
                ).stdout
                r = res[mode] = json.loads(out.strip().splitlines()[-1])
                print(
                    f"{n:>9} {size:>9.0f} {mode:>9} {r['peak_mib']:>9.0f} {r['seconds']:>7.1f}"
                    f" {r['feasible']:>9}"
                )
            if len(res) == 2:
                assert res["streamed"]["feasible"] == res["inmemory"]["feasible"]
                ratio = res["inmemory"]["peak_mib"] / res["streamed"]["peak_mib"]
                print(f"{n:>9} peak RSS in-memory / streamed = {ratio:.1f}x (same verdicts)")


if __name__ == "__main__":
    if len(sys.argv) == 4 and sys.argv[1] == "--child":
        _child(sys.argv[2], sys.argv[3])
    else:
        main()
