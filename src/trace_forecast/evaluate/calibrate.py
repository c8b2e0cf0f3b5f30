"""Calibration of the evaluation protocol: the numbers behind docs/protocol.md.

``python -m trace_forecast.evaluate.calibrate [--seeds 3] [--tasks T2 T5] [--out docs]`` prints, per
task, |Γ*| and the time per update, the coverage of one Γ* member, of the constant-velocity
trajectory and of a random 64-member subset, the oracle@N curve, and how those move with ε; it
writes ``docs/img/oracle_curve.png`` and ``docs/img/calibration.json`` and prints the tables of
docs/protocol.md. ``--tables A.json B.json`` merges earlier runs (e.g. after ``--tasks``) into
``--out`` and prints their tables. Single-threaded; ~15 minutes for all tasks on a busy 2-core box.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from ..core import StateEstimate
from ..scenario.registry import builtin_ids, make_scenario
from .groundtruth import ground_truth
from .metrics import coverage, hit, neighbours, oracle_curve

NS = (1, 2, 4, 8, 16, 32, 64, 128, 256)
EPS_FACTORS = (0.5, 0.75, 1.0, 1.25)


def member_coverage(g: np.ndarray, eps: float, n: int = 200, seed: int = 0) -> np.ndarray:
    """Coverage of Γ* by each of ``n`` random single members (the fraction within ε of each)."""
    rng = np.random.default_rng(seed)
    q = np.ascontiguousarray(g[rng.choice(len(g), min(n, len(g)), replace=False)][..., :2])
    r = np.ascontiguousarray(g[..., :2])
    indptr, _ = neighbours(q, r, eps)
    return np.diff(indptr) / len(g)


def constant_velocity(sc: Any, est: StateEstimate) -> np.ndarray:
    """``(1, T+1, 4)`` the estimate continued at constant speed and heading."""
    t = np.arange(sc.n_steps + 1) * sc.dt_s
    x, y, h, v = (float(c) for c in est.state[:4])
    return np.stack(
        [x + v * np.cos(h) * t, y + v * np.sin(h) * t, np.full_like(t, h), np.full_like(t, v)], -1
    )[None]


def calibrate_task(task: str, seeds: int) -> dict[str, Any]:
    from ..sim.episode import make_episode

    sc = make_scenario(task)
    ev = sc.spec.evaluation
    rows = []
    for seed in range(seeds):
        ep = make_episode(sc, seed)
        for u in range(ep.n_updates):
            est = ep.estimate(u)
            gt = ground_truth(sc, est, use_cache=False)
            g = gt.trajectories
            row: dict[str, Any] = {
                "seed": seed,
                "update": u,
                "size": len(g),
                "build_s": gt.build_seconds,
                "offset_m": float(np.hypot(*gt.position_offset_m)),
                # Is the target's actual future (one legal behaviour) within ε of some member?
                "truth_in_gt": hit(ep.true_future(u), g, ev.epsilon_m) if len(g) else False,
            }
            if len(g):
                rng = np.random.default_rng(seed * 100 + u)
                sub = g[rng.choice(len(g), min(64, len(g)), replace=False)]
                cvt = constant_velocity(sc, est)
                for f in EPS_FACTORS:
                    e = ev.epsilon_m * f
                    mc = member_coverage(g, e)
                    cur = oracle_curve(g, NS, e, max_members=6000)
                    row[f"eps{f}"] = {
                        "epsilon_m": e,
                        "member_mean": float(mc.mean()),
                        "member_median": float(np.median(mc)),
                        "cv": coverage(g, cvt, e),
                        "random64": coverage(g, sub, e),
                        "oracle": [float(c) for c in cur],
                    }
            rows.append(row)
            print(task, seed, u, len(g), f"{gt.build_seconds:.2f}s", flush=True)
    return {"task": sc.id, "epsilon_m": ev.epsilon_m, "n": ev.n_hypotheses, "rows": rows}


def summarise(res: dict[str, Any]) -> dict[str, Any]:
    rows = [r for r in res["rows"] if r["size"] > 0]
    out: dict[str, Any] = {
        "task": res["task"],
        "epsilon_m": res["epsilon_m"],
        "n": res["n"],
        "updates": len(res["rows"]),
        "empty": len(res["rows"]) - len(rows),
        "size_median": float(np.median([r["size"] for r in rows])) if rows else 0.0,
        "size_min": int(min(r["size"] for r in rows)) if rows else 0,
        "size_max": int(max(r["size"] for r in rows)) if rows else 0,
        "build_s_median": float(np.median([r["build_s"] for r in res["rows"]])),
        "build_s_max": float(max(r["build_s"] for r in res["rows"])),
        "moved_roots": sum(r["offset_m"] > 0 for r in res["rows"]),
        "truth_in_gt": float(np.mean([r["truth_in_gt"] for r in res["rows"]])),
        "by_eps": {},
    }
    ni = NS.index(res["n"]) if res["n"] in NS else None
    for f in EPS_FACTORS:
        k = f"eps{f}"
        oracle = np.array([r[k]["oracle"] for r in rows])
        out["by_eps"][k] = {
            "epsilon_m": res["epsilon_m"] * f,
            "member_mean": float(np.mean([r[k]["member_mean"] for r in rows])),
            "member_median": float(np.median([r[k]["member_median"] for r in rows])),
            "cv_mean": float(np.mean([r[k]["cv"] for r in rows])),
            "random64_mean": float(np.mean([r[k]["random64"] for r in rows])),
            "oracle_mean": oracle.mean(axis=0).tolist(),
            "oracle_min": oracle.min(axis=0).tolist(),
            "oracle_at_n_min": float(oracle[:, ni].min()) if ni is not None else None,
            "oracle_at_n_mean": float(oracle[:, ni].mean()) if ni is not None else None,
        }
    return out


def plot(summaries: list[dict[str, Any]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 4.2))
    for s in summaries:
        b = s["by_eps"]["eps1.0"]
        (line,) = ax.plot(
            NS, b["oracle_mean"], marker="o", label=f"{s['task']} (ε={s['epsilon_m']:g} m)"
        )
        ax.fill_between(NS, b["oracle_min"], b["oracle_mean"], color=line.get_color(), alpha=0.15)
    ax.axhline(0.95, color="grey", ls="--", lw=1)
    ax.axvline(summaries[0]["n"], color="grey", ls=":", lw=1)
    ax.set_xscale("log", base=2)
    ax.set_xlabel("N (hypotheses)")
    ax.set_ylabel("oracle coverage@N (mean; band down to min)")
    ax.set_ylim(0, 1.02)
    ax.legend(fontsize=8, loc="lower right")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _pct(x: float) -> str:
    return f"{100 * x:.1f} %"


def markdown(summaries: list[dict[str, Any]]) -> str:
    """The three calibration tables of docs/protocol.md from :func:`summarise` results."""
    lines = [
        "| task | ε [m] | \\|Γ*\\| median [min, max] | build s median / max | one member: mean / "
        "median | CV | random 64 | oracle@64 min / mean | oracle@128 min / mean | truth in Γ* |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for s in summaries:
        b = s["by_eps"]["eps1.0"]
        i64, i128 = NS.index(64), NS.index(128)
        truth = round(s["truth_in_gt"] * s["updates"])
        lines.append(
            f"| {s['task'].split('-')[0]} | {s['epsilon_m']:g} | {s['size_median']:.0f} "
            f"[{s['size_min']}, {s['size_max']}] | {s['build_s_median']:.2f} / "
            f"{s['build_s_max']:.2f} | {_pct(b['member_mean'])} / {_pct(b['member_median'])} | "
            f"{_pct(b['cv_mean'])} | {_pct(b['random64_mean'])} | {b['oracle_min'][i64]:.3f} / "
            f"{b['oracle_mean'][i64]:.3f} | {b['oracle_min'][i128]:.3f} / "
            f"{b['oracle_mean'][i128]:.3f} | {truth}/{s['updates']} |"
        )
    lines += [
        "",
        "| task | ε [m] | one member (mean) | CV | random 64 | oracle@64 mean | "
        "oracle@128 min / mean |",
        "|---|---|---|---|---|---|---|",
    ]
    for s in summaries:
        for f in EPS_FACTORS:
            b = s["by_eps"][f"eps{f}"]
            i64, i128 = NS.index(64), NS.index(128)
            lines.append(
                f"| {s['task'].split('-')[0]} | {b['epsilon_m']:.2f} (×{f:g}) | "
                f"{_pct(b['member_mean'])} | {_pct(b['cv_mean'])} | {_pct(b['random64_mean'])} | "
                f"{b['oracle_mean'][i64]:.3f} | {b['oracle_min'][i128]:.3f} / "
                f"{b['oracle_mean'][i128]:.3f} |"
            )
    lines += [
        "",
        "| task | " + " | ".join(f"N={n}" for n in NS) + " |",
        "|---|" + "---|" * len(NS),
    ]
    for s in summaries:
        b = s["by_eps"]["eps1.0"]
        row = " | ".join(f"{v:.3f}" for v in b["oracle_mean"])
        lines.append(f"| {s['task'].split('-')[0]} | {row} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--tasks", nargs="*", default=None)
    p.add_argument("--out", default="docs")
    p.add_argument(
        "--tables",
        nargs="+",
        default=None,
        metavar="JSON",
        help="print the markdown tables of these calibration.json files (merged in order, a later "
        "file's task replacing an earlier one's) and write the merge and its figure to --out",
    )
    a = p.parse_args(argv)
    out = Path(a.out) / "img"
    if a.tables:
        merged: dict[str, dict[str, Any]] = {}
        for f in a.tables:
            for s in json.loads(Path(f).read_text()):
                merged[s["task"]] = s
        summaries = sorted(merged.values(), key=lambda s: s["task"])
        out.mkdir(parents=True, exist_ok=True)
        (out / "calibration.json").write_text(json.dumps(summaries, indent=1))
        plot(summaries, out / "oracle_curve.png")
        print(markdown(summaries))
        return
    ids = a.tasks or [i.split("-")[0] for i in builtin_ids()]
    t0 = time.perf_counter()
    summaries = [summarise(calibrate_task(t, a.seeds)) for t in ids]
    out.mkdir(parents=True, exist_ok=True)
    (out / "calibration.json").write_text(json.dumps(summaries, indent=1))
    plot(summaries, out / "oracle_curve.png")
    for s in summaries:
        b = s["by_eps"]["eps1.0"]
        print(
            f"{s['task']}: ε={s['epsilon_m']:g} |Γ*| median {s['size_median']:.0f} "
            f"[{s['size_min']}, {s['size_max']}] build median {s['build_s_median']:.2f}s max "
            f"{s['build_s_max']:.2f}s member {b['member_mean']:.3f}/{b['member_median']:.3f} "
            f"cv {b['cv_mean']:.3f} rand64 {b['random64_mean']:.3f} oracle@N min "
            f"{b['oracle_at_n_min']:.3f} mean {b['oracle_at_n_mean']:.3f} truth in Γ* "
            f"{s['truth_in_gt']:.2f}"
        )
    print(f"total {time.perf_counter() - t0:.0f}s")
    print(markdown(summaries))


if __name__ == "__main__":
    main()
