"""Pictures and recordings: the scene renderer (also the VLM's input image), the printable grid
(Fig. 4), and Rerun / MCAP recordings of runs (docs/viewers.md). matplotlib, rerun-sdk and mcap
are imported only when a picture or a file is made."""

from typing import Any

_LAZY = {
    "render_scene": "render",
    "render_grid": "render",
    "build_recording": "recording",
    "Recording": "recording",
    "Entity": "recording",
}


def render_scene(*args, **kwargs):
    from .render import render_scene as _render

    return _render(*args, **kwargs)


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        from importlib import import_module

        return getattr(import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["Entity", "Recording", "build_recording", "render_grid", "render_scene"]
