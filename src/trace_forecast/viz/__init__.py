"""Pictures: the scene renderer (also the VLM's input image). matplotlib is imported lazily."""


def render_scene(*args, **kwargs):
    from .render import render_scene as _render

    return _render(*args, **kwargs)


__all__ = ["render_scene"]
