"""Lazy package attributes: the public names import their module on first use.

Keeps ``import trace_forecast`` (and its subpackages) cheap: torch, shapely-heavy compilers and the
VLM clients load only when a name that needs them is read.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from importlib import import_module
from typing import Any


def lazy_getattr(
    package: str, table: Mapping[str, str], namespace: dict[str, Any]
) -> Callable[[str], Any]:
    """A module-level ``__getattr__`` for ``package``.

    ``table`` maps a public name to ``"module:attribute"`` (absolute), or to a submodule name of
    ``package`` holding an attribute of the same name. The value is cached in ``namespace`` (the
    package's ``globals()``), so each name is resolved once.
    """

    def __getattr__(name: str) -> Any:
        target = table.get(name)
        if target is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        mod, _, attr = target.partition(":")
        if not attr:
            mod, attr = f"{package}.{mod}", name
        value = getattr(import_module(mod), attr)
        namespace[name] = value
        return value

    return __getattr__
