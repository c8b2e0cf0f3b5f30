"""``trace-forecast run``: one episode of one method, with a JSON of everything and a figure per update."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from .episode import ground_truths, run_method_episode
from .toolkit import Toolkit, resolve_toolkit


def run_episode(
    task: str,
    *,
    method: str = "trace",
    vlm: str = "offline",
    seed: int = 0,
    out: str | Path | None = None,
    base_url: str | None = None,
    figures: bool = True,
    toolkit: Toolkit | str | None = None,
) -> dict[str, Any]:
    """Run one episode and (if ``out``) write ``out/run.json`` and ``out/update_M{i}.png``.

    Returns the summary written to run.json: the configuration, the per-update metrics rows, the
    episode (observations, update times, behaviour) and per update the hypotheses with F's verdict,
    Γ*'s size and ε, and the generator's last rationale.
    """
    tk = resolve_toolkit(toolkit)
    sc = tk.make_scenario(task)
    episode = tk.make_episode(sc, seed)
    gts = ground_truths(sc, episode, tk)
    res = run_method_episode(
        task, method, seed, vlm=vlm, base_url=base_url, toolkit=tk, gts=gts, keep=True
    )
    summary: dict[str, Any] = {
        "task": sc.id,
        "method": res.rows[0]["method"] if res.rows else method,
        "proposer": res.rows[0]["proposer"] if res.rows else vlm,
        "seed": seed,
        "dt_s": sc.dt_s,
        "horizon_s": sc.horizon_s,
        "n_hypotheses": int(sc.spec.evaluation.n_hypotheses),
        "max_calls": int(sc.spec.evaluation.max_calls),
        "episode": {
            "behaviour": str(getattr(episode, "behaviour", "")),
            "rare": bool(getattr(episode, "rare", False)),
            "update_times_s": [float(t) for t in episode.update_times_s],
            "observations": [
                {"t_s": o.t_s, "xy": list(o.xy), "sigma_m": o.sigma_m} for o in episode.observations
            ],
        },
        "updates": res.rows,
        "hypotheses": [],
        "figures": bool(figures and out and tk.render_scene is not None),
    }
    for rec in res.records:
        r = rec.result
        summary["hypotheses"].append(
            {
                "update": rec.row["update"],
                "t0_s": rec.context.t0_s,
                "estimate": np.asarray(rec.context.estimate.state).tolist(),
                "trajectories": np.round(r.hypotheses, 4).tolist(),
                "feasible": r.feasible.tolist(),
                "rationale": r.rationale,
                "extra": r.extra,
            }
        )
    if out:
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "run.json").write_text(json.dumps(summary, default=_default, indent=1))
        if summary["figures"]:
            for rec, gt in zip(res.records, gts, strict=True):
                r = rec.result
                row = rec.row
                # viz counts updates from 0 like the episode; an evaluation figure may show the
                # truth (it is drawn after the method answered, never given to it).
                tk.render_scene(
                    sc,
                    episode=episode,
                    update_index=row["update"] - 1,
                    hypotheses=r.hypotheses,
                    verdicts=r.feasible,
                    ground_truth=gt.trajectories,
                    title=f"{sc.id} {row['method']} M{row['update']}: coverage "
                    f"{row['coverage']:.1%} (oracle@N {row['oracle_coverage']:.1%})",
                    show_truth=True,
                    out=out / f"update_M{row['update']}.png",
                )
    return summary


def _default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)
