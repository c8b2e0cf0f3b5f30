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
        print_error(e)
        raise SystemExit(e.exit_code) from None
    except KeyboardInterrupt:
        print_error("interrupted; partial results are kept on disk")
        raise SystemExit(130) from None


def print_error(e: BaseException | str) -> None:
    """One ``error: ...`` line on stderr. The text is escaped: ``[x, y]``, ``[s]`` or a path holding
    ``[/]`` are printed as they are, never read as rich markup."""
    from rich.console import Console
    from rich.markup import escape

    Console(stderr=True, soft_wrap=True).print(f"[bold red]error:[/] {escape(str(e))}")


@app.command()
def version() -> None:
    """Print the installed version."""
    from .. import __version__

    typer.echo(__version__)
