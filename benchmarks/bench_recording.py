"""What recording a run costs: a T3 TRACE run with and without ``--rerun`` + ``--mcap``, side by side.

Usage: ``OMP_NUM_THREADS=1 python benchmarks/bench_recording.py [--task T3] [--repeats 2]``

One warm-up run (numba caches, critic weights), then ``repeats`` pairs alternating plain / recorded
runs of the same seeded episode in this process; prints each wall time, the mean extra seconds a
recording adds (wall and this process's CPU time, which a busy machine disturbs less), the file
sizes and, measured inside a recorded run, the seconds spent building the entities and writing each
file (Γ* is computed in every run alike: nothing is cached).
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", default="T3")
    ap.add_argument("--method", default="trace")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeats", type=int, default=2)
    args = ap.parse_args()

    import torch

    torch.set_num_threads(1)
    from trace_forecast.bench import single
    from trace_forecast.viz import recording

    parts: dict[str, list[float]] = {"build": [], "rerun": [], "mcap": []}
    build, write_rr, write_mc = (
        recording.build_recording,
        recording.Recording.write_rerun,
        recording.Recording.write_mcap,
    )

    def timed(name, fn):
        def wrap(*a, **kw):
            t = time.perf_counter()
            out = fn(*a, **kw)
            parts[name].append(time.perf_counter() - t)
            return out

        return wrap

    # single.py imports build_recording inside run_episode, so patching the module attribute
    # reaches it; the writers are methods of Recording.
    recording.build_recording = timed("build", build)
    recording.Recording.write_rerun = timed("rerun", write_rr)
    recording.Recording.write_mcap = timed("mcap", write_mc)

    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        kw = {"method": args.method, "seed": args.seed, "figures": False}
        single.run_episode(args.task, **kw)  # warm-up
        plain, rec, plain_cpu, rec_cpu = [], [], [], []
        for i in range(args.repeats):
            t, c = time.perf_counter(), time.process_time()
            single.run_episode(args.task, **kw)
            plain.append(time.perf_counter() - t)
            plain_cpu.append(time.process_time() - c)
            t, c = time.perf_counter(), time.process_time()
            single.run_episode(args.task, **kw, rerun=d / f"r{i}.rrd", mcap=d / f"r{i}.mcap")
            rec.append(time.perf_counter() - t)
            rec_cpu.append(time.process_time() - c)
            print(
                f"pair {i}: plain {plain[-1]:.2f} s (CPU {plain_cpu[-1]:.2f} s)   "
                f"recorded {rec[-1]:.2f} s (CPU {rec_cpu[-1]:.2f} s)"
            )
        sizes = {p.suffix: p.stat().st_size for p in sorted(d.iterdir())}
    extra = statistics.mean(rec) - statistics.mean(plain)
    print(
        f"{args.task} {args.method} seed {args.seed}: plain {statistics.mean(plain):.2f} s, "
        f"recorded {statistics.mean(rec):.2f} s, extra {extra:+.2f} s "
        f"(ratio {statistics.mean(rec) / statistics.mean(plain):.3f})"
    )
    cpu_extra = statistics.mean(rec_cpu) - statistics.mean(plain_cpu)
    print(
        f"CPU time of this process (all its threads; steadier than wall time on a shared machine): "
        f"plain {statistics.mean(plain_cpu):.2f} s, recorded {statistics.mean(rec_cpu):.2f} s, "
        f"extra {cpu_extra:+.2f} s"
    )
    print(
        "inside a recorded run: build {:.2f} s, write .rrd {:.2f} s, write .mcap {:.2f} s".format(
            *(statistics.mean(parts[k]) for k in ("build", "rerun", "mcap"))
        )
    )
    print(f"file sizes: .rrd {sizes['.rrd'] / 1e6:.1f} MB, .mcap {sizes['.mcap'] / 1e6:.1f} MB")


if __name__ == "__main__":
    main()
