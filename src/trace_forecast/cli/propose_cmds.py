"""CLI commands of the propose stage: ``trace-forecast propose``.

A thin layer over :func:`build_request` and :func:`run_propose`, which notebooks and the
adaptation benchmark call too.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import typer

from .main import app
from .recording import (
    CACHE_HELP,
    RETRIES_HELP,
    TIMEOUT_HELP,
    TRANSCRIPT_HELP,
    run_context,
)


def build_request(
    scenario: Any,
    episode: Any,
    update_index: int,
    *,
    k: int = 8,
    strategy: str = "tot",
    memory: Any = None,
    round_index: int = 0,
    seed: int = 0,
):
    """The :class:`~trace_forecast.core.ProposalRequest` for update ``update_index`` of an episode.

    The node is the single estimated state, moved to the nearest legal position inside the
    observation gate like every method's start (``observe.estimate.legal_start``), the horizon the
    scenario's full ``n_steps``, the observations those received up to the update time.
    """
    from ..core import ProposalRequest
    from ..observe.estimate import legal_start

    est = legal_start(scenario, episode.estimate(update_index))
    t0 = float(est.t_s)
    obs = tuple(episode.observations_until(update_index))
    return ProposalRequest(
        scenario=scenario,
        estimate=est,
        observer_state=np.asarray(scenario.observer.states(t0), dtype=float),
        observations=obs,
        node=np.asarray(est.state, dtype=float)[None],
        t0_s=t0,
        k=int(k),
        horizon_steps=scenario.n_steps,
        strategy=strategy,
        memory=memory,
        round_index=round_index,
        seed=seed,
    )


def run_propose(
    task: str,
    *,
    vlm: str = "offline",
    base_url: str | None = None,
    k: int = 8,
    seed: int = 0,
    update: int = 0,
    strategy: str = "tot",
    out: Path | None = None,
    render: bool = True,
    timeout_s: float | None = None,
    retries: int | None = None,
    context: Any = None,
) -> dict[str, Any]:
    """Propose ``k`` hypotheses for one update of a seeded episode and judge them.

    Returns the result as a dict in the DESIGN.md FILE format (``t0_s``, ``dt_s``,
    ``trajectories``) plus ``task``, ``seed``, ``update``, ``proposer``, ``rationale``, ``usage``,
    ``dropped`` (unusable trajectories of the answer by code) and ``verdicts`` (the world model's,
    one per trajectory). Writes it to ``out`` (and a picture of the proposals with their verdicts
    to ``out`` with suffix ``.png``).

    ``timeout_s`` [s] / ``retries``: per-attempt timeout and retries (None: ``context``'s, else
    the environment's, else the defaults, see :func:`~trace_forecast.propose.registry.call_limits`).
    ``context``: a :class:`~trace_forecast.bench.context.RunContext` (transcript, VLM cache).

    Raises GeneratorFailed (exit code 4) when the call failed (``backend.*``, ``parse.empty``) or
    no trajectory could be read from the answer; nothing is written then.
    """
    from ..errors import TraceError
    from ..propose.failures import failed_codes
    from ..propose.registry import make_proposer
    from ..scenario.registry import make_scenario
    from ..sim.episode import make_episode
    from ..world.model import WorldModel

    sc = make_scenario(task)
    ep = make_episode(sc, seed)
    n_up = len(ep.update_times_s)
    if not 0 <= update < n_up:
        raise TraceError(
            f"--update {update} is out of range: this episode has updates 0..{n_up - 1} (M1..M{n_up})"
        )
    proposer = make_proposer(
        vlm,
        base_url=base_url,
        seed=seed,
        timeout_s=timeout_s,
        max_retries=retries,
        context=context,
    )
    req = build_request(sc, ep, update, k=k, strategy=strategy, seed=seed)
    prop = proposer.propose(req)
    failed = failed_codes(prop.dropped)
    if failed or len(prop.trajectories) == 0:
        raise _generator_failed(proposer, prop, failed)
    traj = np.asarray(prop.trajectories, dtype=float).reshape(-1, req.horizon_steps + 1, 4)
    verdicts = WorldModel(sc).check(traj, t0_s=req.t0_s) if len(traj) else None
    u = prop.usage
    result: dict[str, Any] = {
        "task": sc.id,
        "seed": seed,
        "update": update,
        "t0_s": req.t0_s,
        "dt_s": sc.dt_s,
        # Full precision: JSON floats round-trip exactly, so `check` on this file re-judges
        # the very trajectories judged here (issue 11 item 5; docs/world.md, "Tolerances").
        "trajectories": traj.tolist(),
        "proposer": prop.proposer,
        "rationale": prop.rationale,
        "usage": {
            "calls": u.calls,
            "input_tokens": u.input_tokens,
            "output_tokens": u.output_tokens,
            "tokens": u.tokens,
            "latency_s": round(u.latency_s, 4),
            "cost_usd": u.cost_usd,
            "cache_hits": u.cache_hits,
        },
        "dropped": dict(prop.dropped),
        "verdicts": verdicts.to_json() if verdicts is not None else [],
    }
    if out is not None:
        out = Path(out)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(result, indent=1))
        if render:
            result["image"] = _render(
                sc, ep, update, traj, verdicts, out.with_suffix(".png"), prop.proposer
            )
    return result


def _generator_failed(proposer: Any, prop: Any, failed: list[str]) -> Exception:
    """GeneratorFailed for a call that failed or whose answer held no usable trajectory."""
    from ..errors import GeneratorFailed
    from ..propose.failures import format_counts

    last = getattr(proposer, "last_failure", None)
    if failed and last is not None:
        return GeneratorFailed(last.message)
    drops = format_counts(prop.dropped) or "no trajectories in it"
    return GeneratorFailed(
        f"{prop.proposer} answered, but no usable trajectory could be read from it ({drops}); "
        "record the raw answer with --transcript FILE to see it, and use a model that follows "
        "the JSON answer format (docs/vlm.md)"
    )


def _render(sc, ep, update: int, traj, verdicts, png: Path, proposer: str) -> str | None:
    """Draw the proposals with their verdicts; returns the PNG path (None if viz is unavailable)."""
    try:
        from ..viz.render import render_scene
    except ImportError:
        typer.echo("note: trace_forecast.viz.render is not available; no picture written", err=True)
        return None
    render_scene(
        sc,
        episode=ep,
        update_index=update,
        hypotheses=traj,
        verdicts=verdicts,
        title=f"{sc.id} M{update + 1}: {len(traj)} proposals by {proposer}",
        out=str(png),
    )
    return str(png)


@app.command()
def propose(
    task: str = typer.Argument(..., help="built-in task id (T1..T5) or a scenario YAML path"),
    vlm: str = typer.Option("offline", "--vlm", help="offline | openai:MODEL | anthropic:MODEL"),
    base_url: str | None = typer.Option(None, "--base-url", help="OpenAI-compatible endpoint URL"),
    k: int = typer.Option(8, "--k", min=1, help="how many hypotheses to ask for"),
    seed: int = typer.Option(0, "--seed", help="episode and proposer seed"),
    update: int = typer.Option(0, "--update", min=0, help="measurement update index, 0 = M1"),
    strategy: str = typer.Option("tot", "--strategy", help="prompt: cot | giot | tot | trace"),
    out: Path | None = typer.Option(
        None, "-o", "--out", help="output JSON (default propose-TASK.json)"
    ),
    as_json: bool = typer.Option(False, "--json", help="print the result JSON instead of a table"),
    transcript: Path | None = typer.Option(None, "--transcript", help=TRANSCRIPT_HELP),
    vlm_cache: Path | None = typer.Option(None, "--vlm-cache", help=CACHE_HELP),
    timeout_s: float | None = typer.Option(None, "--timeout-s", help=TIMEOUT_HELP),
    retries: int | None = typer.Option(None, "--retries", help=RETRIES_HELP),
) -> None:
    """Ask a proposer for hypotheses at one update of a seeded episode; judge them; save and draw.

    Exits with code 4 when the generator failed (error status, reset, timeout, an empty answer)
    or its answer held no usable trajectory.
    """
    from ..bench.plan import check_proposer

    check_proposer(vlm, "--vlm")  # a typo fails here, naming the registered proposers
    context = run_context(transcript, vlm_cache, timeout_s, retries)  # checked (exit 3) first
    out = out or Path(f"propose-{Path(task).stem}.json")
    from ..errors import check_writable

    check_writable(out, "--out", "file")
    check_writable(out.with_suffix(".png"), "--out (its picture)", "file")
    res = run_propose(
        task,
        vlm=vlm,
        base_url=base_url,
        k=k,
        seed=seed,
        update=update,
        strategy=strategy,
        out=out,
        context=context,
    )
    if as_json:
        typer.echo(json.dumps({k_: v for k_, v in res.items() if k_ != "trajectories"}, indent=1))
        return
    from rich.console import Console
    from rich.table import Table
    from rich.text import Text

    from ..propose.failures import format_counts

    con = Console()
    tab = Table(title=Text(f"{res['task']} update M{update + 1}, proposer {res['proposer']}"))
    for col in ("#", "feasible", "reasons", "first violation"):
        tab.add_column(col)
    for i, v in enumerate(res["verdicts"]):
        tab.add_row(
            str(i),
            "yes" if v["feasible"] else "no",
            ", ".join(v["reasons"]),
            str(v["first_violation_step"]) if v["first_violation_step"] >= 0 else "",
        )
    con.print(tab)
    n_ok = sum(v["feasible"] for v in res["verdicts"])
    con.print(
        f"accepted {n_ok}/{len(res['verdicts'])}; calls {res['usage']['calls']}, tokens {res['usage']['tokens']}"
    )
    if res["dropped"]:
        con.print(Text(f"dropped from the answer: {format_counts(res['dropped'])}"))
    con.print(Text(res["rationale"]))  # model text: never read as rich markup
    con.print(Text(f"wrote {out}" + (f" and {res['image']}" if res.get("image") else "")))
