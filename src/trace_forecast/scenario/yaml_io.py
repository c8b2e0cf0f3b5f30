"""Reading scenario YAML safely: UTF-8 only, ``yaml.safe_load`` semantics, duplicate keys rejected.

PyYAML's ``safe_load`` keeps the last of two equal keys in a mapping, so a file that sets
``dt_s`` twice silently means the second value. :class:`StrictSafeLoader` refuses that and names
the line of the repeated key; every scenario file (built-in or user) goes through
:func:`read_yaml_file` / :func:`parse_yaml`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from ..errors import ScenarioError


class DuplicateKeyError(yaml.constructor.ConstructorError):
    """A mapping repeats a key (raised by :class:`StrictSafeLoader`)."""


class StrictSafeLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` that raises on a repeated key in any mapping (with the line)."""

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict[Any, Any]:
        seen: dict[Any, Any] = {}
        for key_node, _ in node.value:
            if key_node.tag == "tag:yaml.org,2002:merge":
                continue  # `<<: *anchor` merges are resolved (and may override) by flatten_mapping
            key = self.construct_object(key_node, deep=deep)
            try:
                first = seen.get(key)
            except TypeError:
                first = None  # an unhashable key: the base class reports it
            if first is not None:
                raise DuplicateKeyError(
                    "while constructing a mapping",
                    node.start_mark,
                    f"duplicate key {key!r} (first set on line {first.line + 1})",
                    key_node.start_mark,
                )
            try:
                seen[key] = key_node.start_mark
            except TypeError:
                pass
        return super().construct_mapping(node, deep=deep)


def parse_yaml(text: str, source: str) -> Any:
    """Parse YAML text with :class:`StrictSafeLoader`; one :class:`ScenarioError` naming the line."""
    try:
        return yaml.load(text, Loader=StrictSafeLoader)  # safe: a SafeLoader subclass
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}" if mark else "<yaml>"
        problem = getattr(e, "problem", None) or str(e)
        fix = (
            "remove one of the two entries"
            if isinstance(e, DuplicateKeyError)
            else "fix the syntax there (indentation, brackets, quotes)"
        )
        raise ScenarioError(source, where, f"not valid YAML: {problem}; {fix}") from None
    except RecursionError:
        raise ScenarioError(source, "<yaml>", "nesting is too deep; flatten the file") from None
    except (ValueError, OverflowError) as e:  # a 5000-digit integer, a date like 2001-13-45
        raise ScenarioError(source, "<yaml>", f"a value cannot be read: {e}") from None


def decode_text(raw: bytes, source: str) -> str:
    """Bytes of a scenario file as text: UTF-8 (an optional BOM is dropped) or one clear error."""
    if not raw.strip():
        raise ScenarioError(source, "<file>", "the file is empty; write a scenario mapping")
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        line = raw[: e.start].count(b"\n") + 1
        raise ScenarioError(
            source,
            f"line {line}",
            f"not UTF-8 text (byte 0x{raw[e.start]:02x} at offset {e.start}); save the file as"
            " UTF-8 (a binary or Latin-1 file is not a scenario)",
        ) from None


def read_yaml_file(path: str | Path) -> Any:
    """Read and parse a YAML file (UTF-8, no duplicate keys); errors are :class:`ScenarioError`."""
    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError as e:
        raise ScenarioError(str(p), "<file>", f"cannot read the file: {e.strerror}") from e
    return parse_yaml(decode_text(raw, str(p)), str(p))
