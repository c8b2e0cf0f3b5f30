"""The shipped critic's counterfactuals, old code against new, on TRACE's real calls.

Three steps, each a separate process so that the two source trees never share an interpreter:

1. ``record``: run one TRACE episode per task (offline proposer, shipped critic) with the critic
   wrapped, and save every ``counterfactuals`` call's inputs (task, parents, t0, draws,
   temperature) to ``DIR/inputs.npz``;
2. ``run``: replay those inputs through the critic of whatever tree is on ``PYTHONPATH`` and save
   the outputs (and the per-call time, best of ``--repeat``) to ``DIR/out_<tag>.npz``;
3. ``compare``: max abs difference of positions, headings and speeds, call by call, and the
   per-call time ratio (each side's time: the best over its rounds);
4. ``time``: the old and the new network step in one process, call by call in turn (the ratio
   that separate runs on a shared machine cannot give reliably).

The recording adds a few calls TRACE does not make (``T?-mix``: several first states and start
times in one batch, duplicate parents, several draws), compared for equality too.

Without a sub-command it does all three: records with this tree, replays with the baseline tree
(``--base``, default ``/tmp/base/src``) and with this one, alternating ``--rounds`` times, and
compares::

    OMP_NUM_THREADS=1 python benchmarks/compare_critic_outputs.py [--tasks T1,T2] [--base DIR]

Exit status 1 when a position differs by more than ``--tol-m`` (default 1e-6 m).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("OMP_NUM_THREADS", "1")

_HERE = Path(__file__).resolve()
_SRC = _HERE.parents[1] / "src"


def _one_thread() -> None:
    import torch

    torch.set_num_threads(1)


def record(out_dir: Path, tasks: list[str], seed: int) -> None:
    """Save the inputs of every critic call of one TRACE episode per task."""
    from trace_forecast.bench.episode import episode_contexts, stable_seed
    from trace_forecast.bench.toolkit import default_toolkit
    from trace_forecast.reasoning import make_strategy

    _one_thread()
    tk = default_toolkit()
    critic = tk.load_critic()
    calls: list[dict] = []

    class Recorder:
        def __getattr__(self, name):
            return getattr(critic, name)

        def counterfactuals(self, sc, parents, t0_s, observations=(), draws=1, temperature=1.0):
            calls.append(
                {
                    "task": task,
                    "parents": np.array(parents, dtype=float),
                    "t0": float(t0_s),
                    "draws": int(draws),
                    "temperature": float(temperature),
                }
            )
            return critic.counterfactuals(sc, parents, t0_s, observations, draws, temperature)

    for task in tasks:
        sc = tk.make_scenario(task)
        ep = tk.make_episode(sc, seed)
        strat = make_strategy(
            "trace",
            world=tk.world_model(sc),
            critic=Recorder(),
            proposer=tk.make_proposer("offline", None, seed),
        )
        for ctx in episode_contexts(sc, ep, stable_seed(task, "trace", seed)):
            strat.update(ctx)
    n_real = len(calls)
    calls += _mixed_calls(calls)
    arrays = {f"parents_{i}": c["parents"] for i, c in enumerate(calls)}
    arrays |= {f"t0_{i}": np.asarray(c["t0"], dtype=float) for i, c in enumerate(calls)}
    np.savez_compressed(
        out_dir / "inputs.npz",
        task=np.array([c["task"] for c in calls]),
        draws=np.array([c["draws"] for c in calls]),
        temperature=np.array([c["temperature"] for c in calls]),
        seed=np.array(seed),
        **arrays,
    )
    print(
        f"recorded {n_real} critic calls on {','.join(tasks)}, and {len(calls) - n_real} mixed ones"
    )


def _mixed_calls(calls: list[dict]) -> list[dict]:
    """Calls TRACE does not make but the critic takes, so that their path is compared too:
    parents of two or three updates of one task in one batch (several first states, a start
    time per parent), exact duplicates, and several latent draws at another temperature."""
    out = []
    by_key: dict[tuple, list[dict]] = {}
    for c in calls:
        by_key.setdefault((c["task"], c["parents"].shape[1]), []).append(c)
    for (task, _T), cs in by_key.items():
        if len(cs) < 3:
            continue
        picks = [cs[0], cs[len(cs) // 2], cs[-1]]
        par = np.concatenate([c["parents"][:20] for c in picks])
        t0 = np.concatenate([np.full(min(20, len(c["parents"])), c["t0"]) for c in picks])
        out.append(
            {"task": f"{task}-mix", "parents": par, "t0": t0, "draws": 1, "temperature": 1.0}
        )
        one_each = np.stack([c["parents"][0] for c in cs])  # every first state distinct
        t0s = np.array([c["t0"] for c in cs])
        out.append(
            {"task": f"{task}-mix", "parents": one_each, "t0": t0s, "draws": 1, "temperature": 1.0}
        )
        dup = np.concatenate([picks[0]["parents"][:10]] * 2)
        out.append(
            {
                "task": f"{task}-mix",
                "parents": dup,
                "t0": picks[0]["t0"],
                "draws": 3,
                "temperature": 0.7,
            }
        )
    return out


def replay(out_dir: Path, tag: str, repeat: int) -> None:
    """Run the recorded calls through this interpreter's critic; save outputs and times."""
    import trace_forecast
    from trace_forecast.bench.toolkit import default_toolkit

    _one_thread()
    inp = np.load(out_dir / "inputs.npz")
    tk = default_toolkit()
    critic = tk.load_critic()
    scen: dict[str, object] = {}
    n = len(inp["task"])
    outs, secs = {}, np.zeros(n)
    # Warm-up pass (scene caches, numba, torch's first-call costs), then timed passes.
    for rep in range(repeat + 1):
        for i in range(n):
            task = str(inp["task"][i])
            sc = scen.get(task) or scen.setdefault(task, tk.make_scenario(task.split("-")[0]))
            p = inp[f"parents_{i}"]
            t = time.perf_counter()
            t0 = inp[f"t0_{i}"]
            t0 = float(t0) if t0.ndim == 0 else t0
            out = critic.counterfactuals(
                sc, p, t0, (), int(inp["draws"][i]), float(inp["temperature"][i])
            )
            dt = time.perf_counter() - t
            if rep == 0:
                outs[f"out_{i}"] = np.asarray(out)
                secs[i] = np.inf
            else:
                secs[i] = min(secs[i], dt)
                if not np.array_equal(np.asarray(out), outs[f"out_{i}"]):
                    raise SystemExit(f"call {i}: the critic is not deterministic across calls")
    np.savez(out_dir / f"out_{tag}.npz", secs=secs, **outs)
    print(f"{tag}: {n} calls replayed from {Path(trace_forecast.__file__).parents[1]}")


def time_interleaved(out_dir: Path, rounds: int) -> None:
    """Per-call time of the old and the new inference path in one process, call by call in turn
    (old, new, old, new, …; best of ``rounds`` each), on the recorded TRACE calls.

    The old path is this tree's critic with HEAD's :meth:`counterfactuals` network step
    (``latent_offsets``: the local raster and ``CriticNet.forward`` for every parent); the rest
    of the call (screen, roll-out, backtracking) is common. Alternating call by call makes the
    ratio robust to the shared machine's load, which changes between separate runs by up to 2x.
    """
    from trace_forecast.bench.toolkit import default_toolkit
    from trace_forecast.critic.inference import CounterfactualCritic

    class HeadPath(CounterfactualCritic):
        def _infer_offsets(self, sc, parents, t0_s, draws, temperature):
            return self.latent_offsets(sc, parents, t0_s, draws=draws, temperature=temperature)

    _one_thread()
    inp = np.load(out_dir / "inputs.npz")
    tk = default_toolkit()
    new = tk.load_critic()
    old = HeadPath(new.cfg, new.net, new.text_table, backtrack=new.backtrack)
    real = [i for i, t in enumerate(inp["task"]) if "-mix" not in str(t)]
    scen = {}
    best = {"old": np.full(len(real), np.inf), "new": np.full(len(real), np.inf)}
    for r in range(rounds + 1):  # round 0 warms up
        for j, i in enumerate(real):
            task = str(inp["task"][i])
            sc = scen.get(task) or scen.setdefault(task, tk.make_scenario(task))
            p, t0 = inp[f"parents_{i}"], float(inp[f"t0_{i}"])
            outs = {}
            for tag, critic in (("old", old), ("new", new)):
                t = time.perf_counter()
                outs[tag] = critic.counterfactuals(sc, p, t0)
                if r:
                    best[tag][j] = min(best[tag][j], time.perf_counter() - t)
            if not np.array_equal(outs["old"], outs["new"]):
                raise SystemExit(f"call {i}: the two paths differ in one process")
    sizes = np.array([inp[f"parents_{i}"].shape[1] for i in real])
    tasks = np.array([str(inp["task"][i]) for i in real])
    print(f"in one process, old and new path call by call in turn, best of {rounds} rounds [ms]:")
    for key, m in [*((f"T = {T:2d}", sizes == T) for T in sorted(set(sizes.tolist()))),
                   *((t, tasks == t) for t in dict.fromkeys(tasks.tolist()))]:  # fmt: skip
        so, sn = 1e3 * best["old"][m].mean(), 1e3 * best["new"][m].mean()
        print(f"  {key:7s} {m.sum():3d} calls: old {so:6.2f}, new {sn:6.2f}, ratio {so / sn:.2f}")
    so, sn = best["old"].sum(), best["new"].sum()
    print(
        f"  all {len(real)} calls: old {1e3 * so:.1f}, new {1e3 * sn:.1f}, speed-up {so / sn:.2f}x"
    )


def _load_rounds(out_dir: Path, tag: str) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Outputs of one side (``out_<tag>*.npz``, one file a round; the same in every round) and
    its per-call time, the best over the rounds."""
    files = sorted(out_dir.glob(f"out_{tag}*.npz"))
    if not files:
        raise SystemExit(f"no {out_dir}/out_{tag}*.npz: run the 'run' step first")
    first = np.load(files[0])
    outs = {k: first[k] for k in first.files if k != "secs"}
    secs = first["secs"]
    for f in files[1:]:
        d = np.load(f)
        secs = np.minimum(secs, d["secs"])
        if any(not np.array_equal(outs[k], d[k]) for k in outs):
            raise SystemExit(
                f"{f}: outputs differ from {files[0]} (the critic is not deterministic)"
            )
    return outs, secs


def compare(out_dir: Path, tol_m: float) -> int:
    inp = np.load(out_dir / "inputs.npz")
    old, old_s = _load_rounds(out_dir, "old")
    new, new_s = _load_rounds(out_dir, "new")
    tasks = inp["task"]
    n = len(tasks)
    worst = {"xy": 0.0, "heading": 0.0, "speed": 0.0}
    identical = 0
    print(f"{'task':7s} {'calls':>5s} {'B·M':>11s} {'old ms':>8s} {'new ms':>8s} {'ratio':>6s} "
          f"{'max |dxy| m':>12s} {'bit-equal':>9s}")  # fmt: skip
    for task in dict.fromkeys(tasks.tolist()):
        idx = [i for i in range(n) if tasks[i] == task]
        dxy, eq, sizes = 0.0, 0, []
        for i in idx:
            a, b = old[f"out_{i}"], new[f"out_{i}"]
            if a.shape != b.shape:
                print(f"call {i}: shape {a.shape} (old) != {b.shape} (new)")
                return 1
            sizes.append(a.shape[0] * a.shape[1])
            if a.size:
                d = np.abs(a - b)
                dxy = max(dxy, float(d[..., :2].max()))
                # Headings wrap at ±π: compare on the circle.
                dh = np.abs(np.angle(np.exp(1j * (a[..., 2] - b[..., 2])))).max()
                worst["heading"] = max(worst["heading"], float(dh))
                worst["speed"] = max(worst["speed"], float(d[..., 3].max()))
            eq += bool(np.array_equal(a, b))
        worst["xy"] = max(worst["xy"], dxy)
        identical += eq
        so, sn = 1e3 * old_s[idx].mean(), 1e3 * new_s[idx].mean()
        print(
            f"{task:7s} {len(idx):5d} {min(sizes):5d}-{max(sizes):<5d} {so:8.2f} {sn:8.2f} "
            f"{so / sn:6.2f} {dxy:12.3g} {eq:5d}/{len(idx)}"
        )
    real = np.array(["-mix" not in t for t in tasks])
    sizes = np.array([inp[f"parents_{i}"].shape[1] for i in range(n)])
    for T in sorted(set(sizes[real].tolist())):
        m = real & (sizes == T)
        so, sn = 1e3 * old_s[m].mean(), 1e3 * new_s[m].mean()
        print(
            f"TRACE's calls with T = {T:2d}: old {so:6.2f} ms, new {sn:6.2f} ms, ratio {so / sn:.2f}"
        )
    so, sn = old_s[real].sum(), new_s[real].sum()
    print(
        f"all {real.sum()} TRACE calls: old {1e3 * so:.1f} ms, new {1e3 * sn:.1f} ms, speed-up "
        f"{so / sn:.2f}x (best of each side's rounds); bit-identical {identical}/{n} calls (with "
        f"{n - real.sum()} mixed); max |dxy| {worst['xy']:.3g} m, |dheading| "
        f"{worst['heading']:.3g} rad, |dspeed| {worst['speed']:.3g} m/s (tolerance {tol_m:g} m)"
    )
    return 0 if worst["xy"] <= tol_m else 1


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("step", nargs="?", choices=("record", "run", "compare", "time"))
    ap.add_argument("--dir", default=None, help="where inputs and outputs go (default: a temp dir)")
    ap.add_argument("--tasks", default="T1,T2,T3,T4,T5")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--tag", default="new", help="run: name of the output file (old / new)")
    ap.add_argument("--repeat", type=int, default=2, help="run: timed passes (best of)")
    ap.add_argument("--rounds", type=int, default=2, help="old, new, old, new, ... runs")
    ap.add_argument("--base", default="/tmp/base/src", help="the old tree's src/ directory")
    ap.add_argument("--tol-m", type=float, default=1e-6)
    a = ap.parse_args()
    if a.step is not None:
        d = Path(a.dir or ".")
        d.mkdir(parents=True, exist_ok=True)
        if a.step == "record":
            record(d, a.tasks.split(","), a.seed)
        elif a.step == "run":
            replay(d, a.tag, a.repeat)
        elif a.step == "time":
            time_interleaved(d, a.rounds)
        else:
            sys.exit(compare(d, a.tol_m))
        return
    d = Path(a.dir or tempfile.mkdtemp(prefix="critic_cmp_"))
    d.mkdir(parents=True, exist_ok=True)

    def sub(step: str, src: Path, *extra: str) -> None:
        env = dict(os.environ, PYTHONPATH=str(src), OMP_NUM_THREADS="1")
        cmd = [sys.executable, str(_HERE), step, "--dir", str(d), *extra]
        subprocess.run(cmd, env=env, check=True)

    if not (d / "inputs.npz").exists():
        sub("record", _SRC, "--tasks", a.tasks, "--seed", str(a.seed))
    for f in [*d.glob("out_old*.npz"), *d.glob("out_new*.npz")]:
        f.unlink()
    # Old and new alternate, so that a change in the (shared) machine's load hits both.
    for r in range(a.rounds):
        sub("run", Path(a.base), "--tag", f"old{r}", "--repeat", str(a.repeat))
        sub("run", _SRC, "--tag", f"new{r}", "--repeat", str(a.repeat))
    rc = compare(d, a.tol_m)
    sub("time", _SRC, "--rounds", str(max(a.rounds, 3)))
    sys.exit(rc)


if __name__ == "__main__":
    main()
