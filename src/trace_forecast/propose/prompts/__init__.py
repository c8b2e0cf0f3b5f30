"""Prompts as versioned data: ``{cot,giot,tot,trace}.yaml``, each with ``version``, ``system``, ``user``.

Templates use :class:`string.Template` placeholders (``$context``, ``$k``, ...), not ``str.format``,
so the JSON examples in them need no brace escaping. A prompt may also have ``stages``: one
template per stage of a strategy (GIoT: ``start``, ``iterate``, ``conclude``, ``final``,
``final_more``); the request's stage (the field ``stage``) picks one, rendered into
``$stage_text`` of ``user``. A changed text is a new ``version``: the version is part of every
cache key and transcript line, so answers to an older text are never served for the new one.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache
from importlib import resources
from string import Template

import yaml

from ...errors import ParseError

STRATEGIES = ("cot", "giot", "tot", "trace")


@dataclass(frozen=True)
class Prompt:
    """One prompt file: its name (the strategy), version, the two templates and, optionally, one
    template per stage (rendered into ``$stage_text``)."""

    name: str
    version: str
    system: str
    user: str
    stages: dict[str, str] = field(default_factory=dict)

    def render(self, **fields: object) -> tuple[str, str]:
        """``(system, user)`` with every ``$field`` substituted; a missing field is an error."""
        try:
            if self.stages:
                stage = fields["stage"]
                if stage not in self.stages:
                    raise ParseError(
                        f"prompt {self.name} v{self.version} has no stage {stage!r}; its stages: "
                        f"{', '.join(self.stages)}"
                    )
                text = Template(self.stages[str(stage)]).substitute(fields).strip()
                fields = {**fields, "stage_text": text}
            return (
                Template(self.system).substitute(fields),
                Template(self.user).substitute(fields),
            )
        except KeyError as e:
            raise ParseError(
                f"prompt {self.name} v{self.version} needs the field {e.args[0]!r}; "
                "pass it to Prompt.render"
            ) from None


@lru_cache(maxsize=16)
def load_prompt(name: str) -> Prompt:
    """The prompt of a strategy (``cot``, ``giot``, ``tot`` or ``trace``) from the package data."""
    if name not in STRATEGIES:
        raise ParseError(f"no prompt for strategy {name!r}; choose one of {', '.join(STRATEGIES)}")
    path = resources.files("trace_forecast.propose.prompts") / f"{name}.yaml"
    data = yaml.safe_load(path.read_text(encoding="utf-8"))
    missing = [k for k in ("version", "system", "user") if k not in (data or {})]
    if missing:
        raise ParseError(f"prompt file {name}.yaml lacks {', '.join(missing)}")
    stages = data.get("stages") or {}
    if not isinstance(stages, dict) or not all(isinstance(v, str) for v in stages.values()):
        raise ParseError(f"prompt file {name}.yaml: stages must map stage names to templates")
    return Prompt(
        name=name,
        version=str(data["version"]),
        system=data["system"],
        user=data["user"],
        stages={str(k): v for k, v in stages.items()},
    )
