"""CLI commands of the critic stage: ``critic train`` and ``critic eval`` (thin over library calls)."""

from __future__ import annotations

from pathlib import Path

import typer

from ..critic.config import RECIPE
from .main import app

critic_app = typer.Typer(
    help="The counterfactual critic N_φ: train it, evaluate it.", no_args_is_help=True
)
app.add_typer(critic_app, name="critic")


@critic_app.command("train")
def train(
    steps: int = typer.Option(2000, help="optimiser steps"),
    seed: int = typer.Option(0, help="seed of the data and the initialisation"),
    out: Path = typer.Option(Path("critic-run"), "--out", help="checkpoint directory"),
    resume: bool = typer.Option(False, help="continue from DIR/train_state.pt"),
    threads: int = typer.Option(0, help="torch CPU threads (0: torch's default)"),
    variants: int = typer.Option(6, help="randomised variants per task family"),
    noise_dim: int = typer.Option(
        RECIPE["noise_dim"], help="per-head latent noise width (0: deterministic heads)"
    ),
    road_margin: float = typer.Option(
        RECIPE["road_margin_frac"],
        help="surrogate clearance on roads, fraction of the footprint width",
    ),
    batch_div: float = typer.Option(
        0.0, help="weight of the across-the-batch spread in L_div (0: per-parent diversity only)"
    ),
    group_batches: float = typer.Option(
        0.0, help="fraction of batches drawn from one update's parents"
    ),
    hinge_linear: float = typer.Option(
        RECIPE["hinge_linear"],
        help="linear part of L_feas's hinges (0: squared hinges only, the earlier loss)",
    ),
    noise_only_heads: bool = typer.Option(
        False, help="K exchangeable draws of the noise branch instead of K fixed heads + noise"
    ),
    fit_match: bool = typer.Option(
        False, help="pair verified targets and heads one to one in the fit term"
    ),
    fit_weight: float = typer.Option(1.0, help="weight of the fit to verified alternatives"),
    fit_targets: str = typer.Option(
        "perturbations",
        help="the fit term's targets: perturbations (random, filtered by F) or lattice (members "
        "of each training variant's own Γ*; training only)",
    ),
    beta: float = typer.Option(0.1, help="weight of L_div"),
    constraint_encoder: str = typer.Option(
        RECIPE["constraint_encoder"],
        help="minilm (rule texts through the sentence encoder, extra `text`) or rule_ids",
    ),
    json_out: bool = typer.Option(False, "--json", help="print a JSON summary"),
) -> None:
    """Train the critic on randomised variants of the five tasks; writes critic.pt + critic.json.

    With --json, stdout holds only the JSON summary; progress goes to stderr (a bar on a
    terminal, a plain line every ~5 % of the steps in a pipe or log file)."""
    _at_least(("--steps", steps, 1), ("--seed", seed, 0), ("--variants", variants, 1))
    from ..errors import check_writable

    check_writable(out, "--out", "folder")  # before the data build, not after it
    import contextlib
    import sys

    from ..critic.config import recipe
    from ..critic.train import train_critic
    from ..errors import InputError

    try:  # an option the config refuses (an unknown encoder or target source): one clear error
        cfg = recipe(
            noise_dim=noise_dim,
            road_margin_frac=road_margin,
            batch_div_weight=batch_div,
            group_batch_frac=group_batches,
            hinge_linear=hinge_linear,
            noise_only_heads=noise_only_heads,
            fit_match=fit_match,
            fit_weight=fit_weight,
            fit_targets=fit_targets,
            beta=beta,
            constraint_encoder=constraint_encoder,
        )
    except ValueError as e:
        raise InputError(f"critic train: {e}; see `trace-forecast critic train --help`") from None
    # --json: stdout is the summary alone. Everything training prints (rich's progress on its
    # global console, which writes to whatever sys.stdout is at the time) goes to stderr.
    quiet = contextlib.redirect_stdout(sys.stderr) if json_out else contextlib.nullcontext()
    with quiet:
        if json_out:
            print(
                f"critic train: building the training data ({variants} variants per task "
                f"family), then {steps} steps",
                flush=True,
            )
        res = train_critic(
            cfg=cfg,
            steps=steps,
            seed=seed,
            out_dir=out,
            resume=resume,
            threads=threads or None,
            n_variants=variants,
            progress=True,
        )
    last = res["history"][-1] if res["history"] else [steps, float("nan")] * 2
    summary = {
        "out_dir": res["out_dir"],
        "steps": steps,
        "seconds": round(res["seconds"], 1),
        "device": res["device"],
        "final_loss": last[1],
    }
    from ..bench.single import dumps_json

    typer.echo(
        dumps_json(summary) if json_out else f"wrote {out}/critic.pt and critic.json: {summary}"
    )


def _at_least(*checks: tuple[str, int, int]) -> None:
    """One clear InputError for the first option below its minimum."""
    from ..errors import InputError

    for name, value, low in checks:
        if value < low:
            raise InputError(f"{name} must be at least {low}, got {value}")


@critic_app.command("eval")
def evaluate(
    episodes: int = typer.Option(3, help="held-out episodes per task"),
    tasks: str = typer.Option("T1,T2,T3,T4,T5", help="comma-separated task ids"),
    checkpoint: Path = typer.Option(None, "--checkpoint", help="checkpoint dir (default: shipped)"),
    seed: int = typer.Option(0, help="seed of the baseline's perturbations"),
    split: str = typer.Option(
        "test",
        help="test: the built-in tasks, seeds 500…; val: the same geometry, other episodes; "
        "val-variants: randomised geometry (choices are made on the val splits)",
    ),
    backtrack: int = typer.Option(
        2, help="offset scales tried per head, screened by the surrogate (1: the network alone)"
    ),
    json_out: bool = typer.Option(False, "--json", help="print JSON per task"),
) -> None:
    """Accept rate and novel coverage per sample of the critic vs a random-perturbation baseline."""
    _at_least(("--episodes", episodes, 1), ("--seed", seed, 0), ("--backtrack", backtrack, 1))
    from ..critic.evaluate import evaluate_critic
    from ..critic.inference import load_critic

    res = evaluate_critic(
        load_critic(checkpoint, backtrack=backtrack),
        tasks=tuple(t.strip() for t in tasks.split(",") if t.strip()),
        episodes=episodes,
        seed=seed,
        split=split,
    )
    if json_out:
        from ..bench.single import dumps_json

        typer.echo(dumps_json(res, indent=2))
        return
    from rich.table import Table

    tab = Table(title="critic vs random perturbation (same parents, same number of samples)")
    for col in (
        "task",
        "accept",
        "novel/sample",
        "base accept",
        "base novel/sample",
        "ratio",
        "dist m",
    ):
        tab.add_column(col)
    for task, r in res.items():
        ratio = r["novel_ratio_vs_baseline"]
        tab.add_row(
            task,
            f"{r['accept_rate']:.2f}",
            f"{r['novel_coverage_per_sample']:.3f}",
            f"{r['baseline_accept_rate']:.2f}",
            f"{r['baseline_novel_coverage_per_sample']:.3f}",
            "inf" if ratio is None else f"{ratio:.1f}x",
            f"{r['mean_distance_m']:.1f}",
        )
    from .console import print_wide

    print_wide(tab)
