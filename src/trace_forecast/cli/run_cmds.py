"""CLI commands of the run stage: ``run`` (one episode) and ``bench`` (tasks × methods × runs)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from .main import app
from .recording import (
    CACHE_HELP,
    RETRIES_HELP,
    TIMEOUT_HELP,
    TRANSCRIPT_HELP,
    report_bench_generator,
    report_generator,
    run_context,
)

# The strategy registry's names (reasoning/registry.py all_methods(); a test keeps them equal).
# Written out so that `--help` does not import the reasoning package; the check reads the registry.
METHOD_NAMES_HELP = "cot|giot|tot|trace|cv|ctrv|uniform|trace-nocritic|trace-randcf"
RERUN_HELP = "also record the run to this Rerun .rrd file (extra: rerun)"
MCAP_HELP = "also record the run to this MCAP file for Foxglove (extra: foxglove)"


def _split(values: list[str] | None) -> tuple[str, ...] | None:
    """``--tasks T1 --tasks T2`` or ``--tasks T1,T2`` → ("T1", "T2")."""
    if not values:
        return None
    return tuple(v for item in values for v in item.split(",") if v)


@app.command()
def run(
    task: Annotated[str, typer.Argument(help="scenario id (T1..T5), YAML or CommonRoad XML path")],
    method: Annotated[str, typer.Option(help=METHOD_NAMES_HELP)] = "trace",
    vlm: Annotated[
        str, typer.Option(help="proposer: offline, openai:MODEL, anthropic:MODEL")
    ] = "offline",
    seed: Annotated[int, typer.Option(help="episode seed")] = 0,
    out: Annotated[
        Path | None, typer.Option(help="output folder (default runs/TASK-METHOD-seedS)")
    ] = None,
    base_url: Annotated[str | None, typer.Option(help="OpenAI-compatible API root")] = None,
    no_critic: Annotated[
        bool, typer.Option("--no-critic", help="run TRACE without the critic")
    ] = False,
    figures: Annotated[bool, typer.Option(help="write update_M*.png")] = True,
    as_json: Annotated[bool, typer.Option("--json", help="print run.json to stdout")] = False,
    transcript: Annotated[Path | None, typer.Option(help=TRANSCRIPT_HELP)] = None,
    vlm_cache: Annotated[Path | None, typer.Option(help=CACHE_HELP)] = None,
    timeout_s: Annotated[float | None, typer.Option("--timeout-s", help=TIMEOUT_HELP)] = None,
    retries: Annotated[int | None, typer.Option("--retries", help=RETRIES_HELP)] = None,
    rerun: Annotated[Path | None, typer.Option(help=RERUN_HELP)] = None,
    mcap: Annotated[Path | None, typer.Option(help=MCAP_HELP)] = None,
    target: Annotated[
        int | None, typer.Option(help="CommonRoad file: the recorded vehicle id to forecast")
    ] = None,
    export_commonroad: Annotated[
        Path | None,
        typer.Option(help="CommonRoad file: write it back with the forecast as the prediction"),
    ] = None,
) -> None:
    """Run one episode of a method; print a summary, write DIR/run.json and DIR/update_M*.png."""
    from ..bench.single import run_episode
    from ..viz.recording import require_writers

    require_writers(rerun=rerun, mcap=mcap)  # before anything runs: a missing extra fails at once
    context = run_context(transcript, vlm_cache, timeout_s, retries)  # checked (exit 3) first

    if no_critic and method == "trace":
        method = "trace-nocritic"
    out = out or Path("runs") / f"{Path(task).stem}-{method}-seed{seed}"
    summary = run_episode(
        task,
        method=method,
        vlm=vlm,
        seed=seed,
        out=out,
        base_url=base_url,
        figures=figures,
        rerun=rerun,
        mcap=mcap,
        target=target,
        export_commonroad=export_commonroad,
        context=context,
    )
    if as_json:
        from ..bench.single import dumps_json

        typer.echo(dumps_json(summary))
    else:
        _print_summary(summary, out)
    # Exit 4 if an update failed entirely (every generator call failed); a note if some calls did.
    report_generator(summary["updates"], str(out / "run.json"))


def _print_summary(summary: dict, out: Path) -> None:
    from rich import box
    from rich.table import Table
    from rich.text import Text

    rows = summary["updates"]
    t = Table(
        # Text, not str: a task path or a proposer spec holding "[...]" is not rich markup.
        title=Text(
            f"{summary['task']} · {summary['method']} · proposer {summary['proposer']} · "
            f"seed {summary['seed']}"
            + (f" · target {summary['target_id']}" if summary.get("target_id") is not None else "")
        ),
        box=box.SIMPLE,
        padding=(0, 1),
    )
    cols = [
        ("update", "M", "M{}"),
        ("coverage", "cov", "{:.1%}"),
        ("oracle_coverage", "oracle@N", "{:.1%}"),
        ("coverage_over_oracle", "cov/or", "{:.2f}"),
        ("invalid_fraction", "invalid", "{:.0%}"),
        ("generator_valid", "gen ok", "{}"),
        ("hit", "hit", "{}"),
        ("min_ade_m", "ADE m", "{:.1f}"),
        ("min_fde_m", "FDE m", "{:.1f}"),
        ("calls", "calls", "{}"),
        ("tokens", "tokens", "{}"),
        ("own_seconds", "own ms", "{:.0f}"),
        ("gt_size", "|Γ*|", "{}"),
    ]
    for _, head, _f in cols:
        t.add_column(head, justify="right")
    for r in rows:
        cells = []
        for c, _h, f in cols:
            v = r.get(c)
            v = v * 1e3 if c == "own_seconds" and v is not None else v
            cells.append("" if v is None else f.format(v))
        t.add_row(*cells)
    from .console import print_wide

    print_wide(t)
    # Plain echo: a path may hold "[...]", which rich would read as markup.
    typer.echo(
        f"wrote {out / 'run.json'}" + (" and update_M*.png" if summary.get("figures") else "")
    )
    for kind, path in summary.get("recordings", {}).items():
        typer.echo(f"recorded {kind}: {path}")
    if summary.get("export_commonroad"):
        typer.echo(
            f"wrote {summary['export_commonroad']} (the forecast as the target's prediction)"
        )


@app.command()
def bench(
    tasks: Annotated[
        list[str] | None, typer.Option(help="scenario ids (repeat or comma-separate)")
    ] = None,
    methods: Annotated[
        list[str] | None, typer.Option(help="methods (repeat or comma-separate)")
    ] = None,
    runs: Annotated[int, typer.Option(help="seeded runs per task")] = 10,
    vlm: Annotated[str, typer.Option(help="proposer of the generator methods")] = "offline",
    out: Annotated[Path, typer.Option(help="output folder")] = Path("runs/bench"),
    executor: Annotated[str, typer.Option(help="local (process pool) or ray")] = "local",
    address: Annotated[str | None, typer.Option(help="Ray cluster address to join")] = None,
    workers: Annotated[int | None, typer.Option(help="worker processes (default: cores)")] = None,
    base_url: Annotated[str | None, typer.Option(help="OpenAI-compatible API root")] = None,
    figures: Annotated[bool, typer.Option(help="write the PNG figures")] = True,
    transcript: Annotated[Path | None, typer.Option(help=TRANSCRIPT_HELP)] = None,
    vlm_cache: Annotated[Path | None, typer.Option(help=CACHE_HELP)] = None,
    timeout_s: Annotated[float | None, typer.Option("--timeout-s", help=TIMEOUT_HELP)] = None,
    retries: Annotated[int | None, typer.Option("--retries", help=RETRIES_HELP)] = None,
    record: Annotated[
        str | None,
        typer.Option(help="record this TASK:METHOD:RUN (e.g. T2:trace:0) to --rerun/--mcap"),
    ] = None,
    rerun: Annotated[Path | None, typer.Option(help=RERUN_HELP)] = None,
    mcap: Annotated[Path | None, typer.Option(help=MCAP_HELP)] = None,
) -> None:
    """Tasks × methods × seeded runs; resumable (DIR/results.sqlite); writes CSV, tables, figures."""
    import os

    from ..bench.runner import DEFAULT_TASKS, BenchConfig, run_bench
    from ..reasoning.registry import METHODS

    # Methods and proposer are checked here (BenchConfig), before any scenario is loaded.
    cfg = BenchConfig(
        tasks=_split(tasks) or DEFAULT_TASKS,
        methods=_split(methods) or METHODS,
        runs=runs,
        vlm=vlm,
        out=str(out),
        executor=executor,
        workers=(os.cpu_count() or 1) if workers is None else workers,
        address=address,
        base_url=base_url,
        figures=figures,
    )
    rec_request, rec_files = _bench_record(record, rerun, mcap, tasks, methods, runs)
    # Checked (exit 3) before anything runs; handed to every worker with its job.
    context = run_context(transcript, vlm_cache, timeout_s, retries, rec_request)
    path = run_bench(cfg, context=context)
    typer.echo(
        f"wrote {path / 'results.csv'}, {path / 'table1_coverage.md'}, {path / 'table2_invalid.md'}"
    )
    typer.echo((path / "table1_coverage.md").read_text())
    _bench_recorded(record, rec_files)
    report_bench_generator(path)  # exit 4 if an update failed entirely (results.csv marks it)


def _bench_record(
    record: str | None,
    rerun: Path | None,
    mcap: Path | None,
    tasks: list[str] | None,
    methods: list[str] | None,
    runs: int,
) -> tuple[Any, list[Path]]:
    """Check ``--record`` against the bench (before it runs); the request for its workers (a
    :class:`~trace_forecast.bench.context.RecordRequest`, None without --record) and the files."""
    from ..errors import InputError
    from ..viz.recording import parse_record_spec, request_recording, require_writers

    if record is None:
        if rerun or mcap:
            raise InputError(
                "bench: --rerun/--mcap record one run; name it with --record TASK:METHOD:RUN"
            )
        return None, []
    if not (rerun or mcap):
        raise InputError(f"--record {record}: give --rerun FILE.rrd and/or --mcap FILE.mcap")
    require_writers(rerun=rerun, mcap=mcap)
    from ..errors import check_writable

    check_writable(rerun, "--rerun", "file")
    check_writable(mcap, "--mcap", "file")
    task, method, run = parse_record_spec(record)
    from ..bench.runner import DEFAULT_TASKS
    from ..reasoning.registry import METHODS
    from ..scenario.commonroad import target_chosen_elsewhere
    from ..scenario.registry import make_scenario

    with target_chosen_elsewhere():  # only the ids are read here
        ids = {make_scenario(t).id for t in (_split(tasks) or DEFAULT_TASKS)}
        sid = make_scenario(task).id
    if sid not in ids or method not in (_split(methods) or METHODS) or not 0 <= run < runs:
        raise InputError(
            f"--record {record}: not one of this bench's runs (tasks {sorted(ids)}, methods "
            f"{list(_split(methods) or METHODS)}, runs 0..{runs - 1})"
        )
    for f in (rerun, mcap):
        if f is not None and f.exists():
            f.unlink()  # a file left from before must not pass for this bench's recording
    req = request_recording(sid, method, run, rerun=rerun, mcap=mcap)
    return req, [f for f in (rerun, mcap) if f is not None]


def _bench_recorded(record: str | None, files: list[Path]) -> None:
    from ..errors import InputError

    missing = [f for f in files if not f.exists()]
    if missing:
        raise InputError(
            f"--record {record}: that run was already stored in this bench folder, so it did not "
            "run again and nothing was recorded; record it with `trace-forecast run TASK --method "
            "METHOD --seed RUN --rerun/--mcap FILE` (the same episode) or bench into a fresh --out"
        )
    for f in files:
        typer.echo(f"recorded {record}: {f}")
