"""The command line: a thin layer over the library functions (each command module registers its own)."""

from __future__ import annotations

import typer

app = typer.Typer(
    name="trace-forecast",
    help="Forecast what a target robot may do next: TRACE and its baselines.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_show_locals=False,
)


def _register() -> None:
    # Each stage owns its commands; importing a module adds them to `app`.
    from . import (
        check_cmds,  # noqa: F401
        critic_cmds,  # noqa: F401
        gt_cmds,  # noqa: F401
        propose_cmds,  # noqa: F401
        run_cmds,  # noqa: F401
        world_cmds,  # noqa: F401
    )


_register()


def main() -> None:
    from ..errors import TraceError

    try:
        app()
    except TraceError as e:
        from rich.console import Console

        Console(stderr=True).print(f"[bold red]error:[/] {e}")
        raise SystemExit(2) from None


@app.command()
def version() -> None:
    """Print the installed version."""
    from .. import __version__

    typer.echo(__version__)
