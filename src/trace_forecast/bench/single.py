"""``trace-forecast run``: one episode of one method, with a JSON of everything and a figure per update."""

from __future__ import annotations

import json
import math
from contextlib import nullcontext
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import GeneratorFailed, InputError, check_writable
from ..sim.episode import UpdateIndex
from .context import RunContext
from .episode import episode_inputs, ground_truths, run_method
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
    rerun: str | Path | None = None,
    mcap: str | Path | None = None,
    target: int | None = None,
    export_commonroad: str | Path | None = None,
    context: RunContext | None = None,
) -> dict[str, Any]:
    """Run one episode and (if ``out``) write ``out/run.json`` and ``out/update_M{i}.png``.

    ``rerun`` / ``mcap``: also record the run (map, agents, observations, the tree's proposals and
    counterfactuals with verdicts, output set, Γ* sample, truth, scalars) to a Rerun ``.rrd`` /
    Foxglove ``.mcap`` file (extras ``rerun`` / ``foxglove``, checked before anything runs).

    Returns the summary written to run.json: the configuration, the per-update metrics rows, the
    episode (observations, update times, behaviour) and per update the hypotheses with F's verdict,
    Γ*'s size and ε, and the generator's last rationale. run.json is strict JSON: a value that is
    not a number (no feasible hypothesis: no minADE; an empty Γ*: no coverage / oracle) is null.
    The method, proposer and seed are checked before anything is computed (InputError).

    ``target``: the recorded vehicle to forecast in a CommonRoad file (default: the file's
    default target, named in a log line). ``export_commonroad``: also write the file back with the
    last update's feasible hypotheses as the target's prediction (CommonRoad files only).
    ``context``: the invocation's :class:`~.context.RunContext` (VLM transcript, cache, limits).
    """
    check_run_options(method, vlm, seed)
    # Every path written at the end is checked now: a run (tokens spent) must not end in a
    # traceback because --out names a file.
    check_writable(out, "--out", "folder")
    for flag, path in (
        ("--export-commonroad", export_commonroad),
        ("--rerun", rerun),
        ("--mcap", mcap),
    ):
        check_writable(path, flag, "file")
    if rerun or mcap:
        from ..viz.recording import require_writers

        require_writers(rerun=rerun, mcap=mcap)
    tk = resolve_toolkit(toolkit)
    # With --target the default vehicle is not used: loading must not name it as the choice.
    with _choosing_target(target is not None):
        sc0 = tk.make_scenario(task)
    sc = _with_target(sc0, task, target, export_commonroad)
    episode = tk.make_episode(sc, seed)
    gts = ground_truths(sc, episode, tk)
    inputs = episode_inputs(task, seed, toolkit=tk, scenario=sc, episode=episode, gts=gts)
    tid = sc.target_id if getattr(sc, "recording", None) is not None else None
    res = run_method(inputs, method, vlm=vlm, base_url=base_url, keep=True, context=context)
    summary: dict[str, Any] = {
        "task": sc.id,
        "method": res.rows[0]["method"] if res.rows else method,
        "proposer": res.rows[0]["proposer"] if res.rows else vlm,
        "seed": seed,
        "target_id": tid,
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
                "tree": _tree_counts(rec.events),
            }
        )
    if rerun or mcap:
        from ..viz.recording import build_recording, record_run

        meta = {k: summary[k] for k in ("task", "method", "proposer", "seed")}
        recording = build_recording(sc, episode, res.records, gts, meta=meta)
        summary["recordings"] = record_run(recording, rerun=rerun, mcap=mcap)
    if export_commonroad:
        summary["export_commonroad"] = _export_last(sc, res, export_commonroad)
    if out:
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "run.json").write_text(dumps_json(summary, indent=1))
        if summary["figures"]:
            for rec, gt in zip(res.records, gts, strict=True):
                r = rec.result
                row = rec.row
                # viz counts updates from 0 like the episode; an evaluation figure may show the
                # truth (it is drawn after the method answered, never given to it).
                tk.render_scene(
                    sc,
                    episode=episode,
                    update_index=UpdateIndex.from_number(row["update"]).zero_based,
                    hypotheses=r.hypotheses,
                    verdicts=r.feasible,
                    ground_truth=gt.trajectories,
                    title=f"{sc.id} {row['method']} M{row['update']}: coverage "
                    f"{row['coverage']:.1%} (oracle@N {row['oracle_coverage']:.1%})",
                    show_truth=True,
                    out=out / f"update_M{row['update']}.png",
                )
    return summary


def _choosing_target(elsewhere: bool) -> Any:
    """A block in which a CommonRoad file's default target is not named (the caller picks one)."""
    if not elsewhere:
        return nullcontext()
    from ..scenario.commonroad import target_chosen_elsewhere

    return target_chosen_elsewhere()


def _with_target(sc: Any, task: str, target: int | None, export: Any) -> Any:
    """The scenario with ``--target`` applied; both options refused for non-recorded tasks."""
    if getattr(sc, "recording", None) is None:
        for flag, val in (("--target", target), ("--export-commonroad", export)):
            if val is not None:
                raise InputError(
                    f"{flag}: {task} is not a CommonRoad file; {flag} applies to recorded "
                    "traffic only (pass a .xml file)"
                )
        return sc
    from ..sim.recorded import scenario_for_run

    return scenario_for_run(sc, 0, sc.target_id if target is None else target)


def _export_last(sc: Any, res: Any, path: str | Path) -> str:
    """Write the CommonRoad file back with the last update's feasible hypotheses."""
    from ..export.commonroad import export_commonroad

    rec = res.records[-1]
    hyps = np.asarray(rec.result.hypotheses, float)[np.asarray(rec.result.feasible, bool)]
    if len(hyps) == 0:
        raise GeneratorFailed(
            f"--export-commonroad: the last update (M{rec.row['update']}) has no feasible "
            "hypothesis to export; try another method or seed"
        )
    return str(export_commonroad(sc, hyps, float(rec.context.t0_s), path))


def _tree_counts(events: list[Any]) -> list[dict[str, int]]:
    from ..viz.recording import tree_counts

    return tree_counts(events)


def check_run_options(method: str, vlm: str, seed: int) -> None:
    """Fail at once, naming the option, on a method, proposer or seed that cannot run."""
    from ..reasoning.registry import check_method, needs_proposer
    from .plan import check_proposer

    check_method(method, "--method")
    if needs_proposer(method):
        check_proposer(vlm, "--vlm")
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise InputError(f"--seed must be a whole number ≥ 0 (it seeds numpy), got {seed!r}")


def json_safe(o: Any) -> Any:
    """``o`` with numpy values as Python ones and every NaN / ±inf as None (JSON null)."""
    if isinstance(o, dict):
        return {str(k): json_safe(v) for k, v in o.items()}
    if isinstance(o, list | tuple):
        return [json_safe(v) for v in o]
    if isinstance(o, np.ndarray):
        return json_safe(o.tolist())
    if isinstance(o, np.generic):
        o = o.item()
    if isinstance(o, float):
        return o if math.isfinite(o) else None
    if o is None or isinstance(o, str | int | bool):
        return o
    return str(o)


def dumps_json(o: Any, **kw: Any) -> str:
    """Strict JSON (``allow_nan=False``) of :func:`json_safe` of ``o``."""
    return json.dumps(json_safe(o), allow_nan=False, **kw)
