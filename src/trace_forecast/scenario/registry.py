"""Built-in scenario ids, resolved lazily; scenario files loaded and validated at the boundary."""

from __future__ import annotations

import re
from dataclasses import dataclass
from functools import lru_cache
from importlib import resources
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from ..errors import ScenarioError
from .scenario import Scenario, check_start, shape_to_polygon
from .schema import ScenarioSpec
from .yaml_io import parse_yaml, read_yaml_file

_LOC_PART = re.compile(r"\[(\d+)\]|([^.\[\]]+)")
_ID = re.compile(r"^(?P<short>T\d+)-(?P<name>[a-z0-9-]+)-v(?P<version>\d+)$")


@dataclass(frozen=True)
class ScenarioInfo:
    """Cheap metadata of a built-in scenario (no geometry is built)."""

    id: str
    domain: str
    summary: str


def _builtin_files() -> dict[str, Any]:
    root = resources.files("trace_forecast.scenario") / "builtin"
    return {p.name[: -len(".yaml")]: p for p in root.iterdir() if p.name.endswith(".yaml")}


def builtin_ids() -> list[str]:
    """Full versioned ids of the built-in scenarios, sorted."""
    return sorted(_builtin_files())


def resolve_id(name: str) -> str:
    """A short id (``T3``) or full id (``T3-crossing-v1``) → the full id of the newest version."""
    ids = builtin_ids()
    if name in ids:
        return name
    matches = [i for i in ids if (m := _ID.match(i)) and m["short"].lower() == name.lower()]
    if not matches:
        raise ScenarioError(
            name,
            "id",
            f"no built-in scenario with this id; choose one of {', '.join(ids)} or pass a YAML path",
        )
    return max(matches, key=lambda i: int(_ID.match(i)["version"]))


def list_scenarios() -> list[ScenarioInfo]:
    """Id, domain and summary of every built-in scenario."""
    out = []
    for sid, path in sorted(_builtin_files().items()):
        data = parse_yaml(path.read_text(encoding="utf-8"), sid)
        out.append(ScenarioInfo(id=sid, domain=data["domain"], summary=data["summary"]))
    return out


def _format_loc(loc: tuple) -> str:
    s = ""
    for part in loc:
        if isinstance(part, int):
            s += f"[{part}]"
        elif part in ("polygon", "circle", "rect") and s:
            continue  # discriminator tags are noise in a field path
        else:
            s += ("." if s else "") + str(part)
    return s or "<root>"


def load_spec(data: dict[str, Any], source: str) -> ScenarioSpec:
    """Validate a parsed scenario mapping; raise one :class:`ScenarioError` naming the first bad field."""
    if not isinstance(data, dict):
        raise ScenarioError(source, "<root>", "a scenario file must be a YAML mapping")
    try:
        spec = ScenarioSpec.model_validate(data)
    except ValidationError as e:
        err = e.errors()[0]
        more = f" (and {e.error_count() - 1} more problems)" if e.error_count() > 1 else ""
        hint = err["msg"].removeprefix("Value error, ")
        loc = tuple(err["loc"])
        sub = (err.get("ctx") or {}).get("field")
        if sub:  # a model-level check names the field below the model it ran on
            loc += tuple(int(i) if i else k for i, k in _LOC_PART.findall(str(sub)))
        if err["type"] == "extra_forbidden":
            hint = "unknown field; check its spelling against docs/scenarios.md"
        elif err["type"] == "missing":
            hint = "required field is missing; add it"
        elif err["type"] in ("float_type", "int_type", "bool_type", "string_type"):
            hint += (
                f" (got {_show(err.get('input'))}; numbers are never read from booleans or strings)"
            )
        elif err["type"] == "finite_number":
            hint += " (.nan and .inf are not allowed); write a finite value"
        raise ScenarioError(source, _format_loc(loc), hint + more) from None
    _check_geometry(spec, source)
    return spec


def _show(v: Any) -> str:
    r = repr(v)
    return r if len(r) <= 40 else r[:37] + "..."


def _check_geometry(spec: ScenarioSpec, source: str) -> None:
    for layer in ("navigable", "obstacles", "restricted"):
        for i, shape in enumerate(getattr(spec.map, layer)):
            poly = shape_to_polygon(shape)
            if not poly.is_valid or poly.area <= 0:
                raise ScenarioError(
                    source,
                    f"map.{layer}[{i}]",
                    "polygon is invalid (self-intersecting or zero area); list its corners in order",
                )


def build_scenario(data: Any, source: str) -> Scenario:
    """A parsed scenario mapping → a validated, compiled :class:`Scenario` (schema, polygons, GeoJSON
    layers and the target's start are all checked here, before anything runs)."""
    sc = Scenario(load_spec(data, source), source=source)
    check_start(sc)
    return sc


@lru_cache(maxsize=64)
def _load_builtin(full_id: str) -> Scenario:
    path = _builtin_files()[full_id]
    return build_scenario(parse_yaml(path.read_text(encoding="utf-8"), full_id), full_id)


def load_scenario_file(path: str | Path) -> Scenario:
    """Load and validate a scenario YAML file (UTF-8; duplicate keys are errors)."""
    return build_scenario(read_yaml_file(path), str(path))


def make_scenario(
    name: str | Path, *, target_id: int | None = None, observer_id: int | None = None
) -> Scenario:
    """A scenario by built-in id (``"T3"`` or ``"T3-crossing-v1"``), by path to a YAML file, or by
    path to a CommonRoad XML file (``target_id`` / ``observer_id``: recorded vehicle ids, see
    :func:`trace_forecast.scenario.commonroad.load_commonroad`; only for such files)."""
    s = str(name)
    if s.lower().endswith(".xml"):
        from .commonroad import load_commonroad

        return load_commonroad(s, target_id=target_id, observer_id=observer_id)
    if target_id is not None or observer_id is not None:
        raise ScenarioError(
            s, "--target", "a target / observer id applies only to a CommonRoad .xml file"
        )
    if s.endswith((".yaml", ".yml")) or Path(s).exists():
        return load_scenario_file(s)
    return _load_builtin(resolve_id(s))
