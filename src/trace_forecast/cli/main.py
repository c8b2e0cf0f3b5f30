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
        traffic_cmds,  # noqa: F401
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
    except OSError as e:
        # A path the file system refuses (a file where a folder must be, no permission) is the
        # user's to fix: one line, exit 3. The commands check their output paths first
        # (errors.check_writable); this catches what no check foresaw.
        if getattr(e, "filename", None) is None:
            raise
        print_error(f"{e.filename}: {e.strerror or e}; check the path, or pass another one")
        raise SystemExit(3) from None


def print_error(e: BaseException | str) -> None:
    """One ``error: ...`` line on stderr. The text is printed as it is, never read as rich markup:
    ``[x, y]``, ``[s]``, a path holding ``[/]`` or ending in a backslash come out unchanged."""
    from rich.console import Console
    from rich.text import Text

    from ..propose.redact import redact  # a server may have echoed a key into the message

    line = Text.assemble(("error:", "bold red"), " ", redact(str(e)))
    Console(stderr=True, soft_wrap=True, highlight=False).print(line)


@app.command()
def version() -> None:
    """Print the installed version."""
    from .. import __version__

    typer.echo(__version__)
