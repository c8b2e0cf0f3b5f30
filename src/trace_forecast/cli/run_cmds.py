"""CLI commands of the run stage: ``run`` (one episode) and ``bench`` (tasks × methods × runs)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from .main import app
from .recording import CACHE_HELP, TRANSCRIPT_HELP, record_vlm


def _split(values: list[str] | None) -> tuple[str, ...] | None:
    """``--tasks T1 --tasks T2`` or ``--tasks T1,T2`` → ("T1", "T2")."""
    if not values:
        return None
    return tuple(v for item in values for v in item.split(",") if v)


@app.command()
def run(
    task: Annotated[str, typer.Argument(help="scenario id (T1..T5) or YAML path")],
    method: Annotated[
        str, typer.Option(help="cot|giot|tot|trace|trace-nocritic|cv|ctrv|uniform")
    ] = "trace",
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
) -> None:
    """Run one episode of a method; print a summary, write DIR/run.json and DIR/update_M*.png."""
    from ..bench.single import run_episode

    record_vlm(transcript, vlm_cache)

    if no_critic and method == "trace":
        method = "trace-nocritic"
    out = out or Path("runs") / f"{Path(task).stem}-{method}-seed{seed}"
    summary = run_episode(
        task, method=method, vlm=vlm, seed=seed, out=out, base_url=base_url, figures=figures
    )
    if as_json:
        typer.echo(json.dumps(summary, default=str))
        return
    _print_summary(summary, out)


def _print_summary(summary: dict, out: Path) -> None:
    from rich import box
    from rich.console import Console
    from rich.table import Table

    rows = summary["updates"]
    t = Table(
        title=f"{summary['task']} · {summary['method']} · proposer {summary['proposer']} · "
        f"seed {summary['seed']}",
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
    con = Console()
    con.width = max(con.width, 110)  # the table is wide; let a narrow or non-tty console wrap it
    con.print(t)
    con.print(
        f"wrote {out / 'run.json'}" + (" and update_M*.png" if summary.get("figures") else "")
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
) -> None:
    """Tasks × methods × seeded runs; resumable (DIR/results.sqlite); writes CSV, tables, figures."""
    import os

    record_vlm(transcript, vlm_cache)

    from ..bench.runner import DEFAULT_TASKS, BenchConfig, run_bench
    from ..reasoning.registry import METHODS

    cfg = BenchConfig(
        tasks=_split(tasks) or DEFAULT_TASKS,
        methods=_split(methods) or METHODS,
        runs=runs,
        vlm=vlm,
        out=str(out),
        executor=executor,
        workers=workers or os.cpu_count() or 1,
        address=address,
        base_url=base_url,
        figures=figures,
    )
    path = run_bench(cfg)
    typer.echo(
        f"wrote {path / 'results.csv'}, {path / 'table1_coverage.md'}, {path / 'table2_invalid.md'}"
    )
    typer.echo((path / "table1_coverage.md").read_text())
