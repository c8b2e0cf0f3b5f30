"""The trajectory FILE format (DESIGN.md), read in bounded memory and validated at the boundary.

A FILE is a JSON object ``{"t0_s": 0.0, "dt_s": 0.5, "trajectories": [[[x, y, heading, speed],
...], ...]}`` [m, m, rad, m/s]; rows may be ``[x, y]`` only. ``t0_s`` and ``dt_s`` are required and
finite (``dt_s > 0``); other top-level keys (``propose`` writes ``task``, ``usage``, ...) are
ignored; a repeated key is an error. Every trajectory is a list of at least 2 rows, all of length 2
or all of length 4, of finite JSON numbers (``true``, ``"1.5"``, ``null``, ``NaN`` and
``Infinity`` are errors, never read as numbers). Any problem is one :class:`TrajectoryFileError`
naming the file, the field path (``trajectories[3][7]``) and the fix.

The file is read in chunks (:data:`READ_CHUNK_BYTES`) and its trajectories are handed out in
batches of at most :data:`BATCH_ROWS` waypoints, so checking 10⁶ trajectories holds a few batches,
not the whole file as Python lists.
"""

from __future__ import annotations

import codecs
import json
import math
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Annotated, Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, Strict, ValidationError

from ..errors import TrajectoryFileError

READ_CHUNK_BYTES = 1 << 22  # 4 MiB of file text in memory at a time
BATCH_ROWS = 1 << 18  # waypoints per batch handed to the world model (8 MiB as (B, T, 4) float64)
_DECODER = json.JSONDecoder()
_WS = " \t\n\r"
_TAIL = 16  # an error this close to the end of the buffer may be a value cut by the chunk edge
_NUMERIC = b"0123456789eE+-.,[] \t\n\r"  # a well-formed trajectory's text holds only these


class TrajectoryFileHeader(BaseModel):
    """The scalar fields of a FILE (validated with pydantic; other keys are ignored)."""

    model_config = ConfigDict(extra="ignore", allow_inf_nan=False, frozen=True)

    t0_s: Annotated[float, Strict()]  # time of waypoint 0 [s]
    dt_s: Annotated[float, Strict(), Field(gt=0)]  # waypoint spacing [s]


@dataclass(frozen=True)
class TrajectoryBatch:
    """Consecutive trajectories of one FILE that share a shape: ``index[i]`` is the file position
    of ``array[i]``; ``array`` is ``(B, T, D)`` float64 with ``D`` 2 or 4."""

    index: np.ndarray
    array: np.ndarray


class _Reader:
    """A UTF-8 JSON text stream: whitespace, single characters and whole values, chunk by chunk."""

    def __init__(self, f: IO[bytes], path: str) -> None:
        self.f, self.path = f, path
        self.dec = codecs.getincrementaldecoder("utf-8-sig")()
        self.buf, self.pos, self.eof = "", 0, False
        self.bytes_read = 0
        self.lines_before = 0  # newlines in the text already dropped from buf

    def _more(self) -> None:
        chunk = self.f.read(READ_CHUNK_BYTES)
        try:
            text = self.dec.decode(chunk, final=not chunk)
        except UnicodeDecodeError as e:
            # e.object is what the decoder held: bytes left over from the last chunk + this one.
            at = self.bytes_read - (len(e.object) - len(chunk)) + e.start
            raise TrajectoryFileError(
                self.path,
                "<file>",
                f"not UTF-8 text (byte 0x{e.object[e.start]:02x} at offset {at}); a trajectory"
                " FILE is JSON text, see docs/world.md",
            ) from None
        self.bytes_read += len(chunk)
        self.eof = not chunk
        self.lines_before += self.buf.count("\n", 0, self.pos)
        self.buf = self.buf[self.pos :] + text
        self.pos = 0

    def where(self, pos: int | None = None) -> str:
        pos = self.pos if pos is None else pos
        line = self.lines_before + self.buf.count("\n", 0, pos) + 1
        col = pos - (self.buf.rfind("\n", 0, pos) + 1) + 1
        return f"line {line}, column {col}"

    def peek(self) -> str:
        """The next non-blank character ('' at the end of the file)."""
        while True:
            n = len(self.buf)
            while self.pos < n and self.buf[self.pos] in _WS:
                self.pos += 1
            if self.pos < n or self.eof:
                return self.buf[self.pos] if self.pos < n else ""
            self._more()

    def expect(self, chars: str, field: str, what: str) -> str:
        c = self.peek()
        if not c or c not in chars:
            got = "the end of the file" if not c else repr(c)
            raise TrajectoryFileError(
                self.path, field, f"expected {what} at {self.where()}, found {got}; {_FIX}"
            )
        self.pos += 1
        return c

    def value(self, field: str) -> tuple[Any, int, int]:
        """The next JSON value, with its start and end in ``buf`` (valid until the next call)."""
        self.peek()
        while True:
            try:
                obj, end = _DECODER.raw_decode(self.buf, self.pos)
            except json.JSONDecodeError as e:
                cut = e.pos >= len(self.buf) - _TAIL or e.msg.startswith("Unterminated string")
                if cut and not self.eof:
                    self._more()
                    continue
                raise TrajectoryFileError(
                    self.path, field, f"not valid JSON at {self.where(e.pos)}: {e.msg}; {_FIX}"
                ) from None
            except RecursionError:
                raise TrajectoryFileError(
                    self.path, field, "nested too deeply to be a trajectory"
                ) from None
            except ValueError as e:  # e.g. an integer of more than 4300 digits
                raise TrajectoryFileError(
                    self.path, field, f"a value cannot be read at {self.where()}: {e}"
                ) from None
            if end >= len(self.buf) and not self.eof:  # a number may go on in the next chunk
                self._more()
                continue
            start, self.pos = self.pos, end
            return obj, start, end


_FIX = 'write {"t0_s": 0.0, "dt_s": ..., "trajectories": [[[x, y, heading, speed], ...], ...]}'


def _events(f: IO[bytes], path: str) -> Iterator[tuple[str, Any]]:
    """``("key", (name, value))`` for each top-level scalar field and ``("traj", (i, array))``
    for each trajectory, in file order; raises on the first problem."""
    r = _Reader(f, path)
    if r.peek() == "":
        raise TrajectoryFileError(path, "<file>", f"the file is empty; {_FIX}")
    r.expect("{", "<root>", "a JSON object '{'")
    seen: set[str] = set()
    if r.peek() == "}":
        r.pos += 1
    else:
        while True:
            key, _, _ = r.value("<root>")
            if not isinstance(key, str):
                raise TrajectoryFileError(path, "<root>", f"object keys must be strings; {_FIX}")
            if key in seen:
                raise TrajectoryFileError(
                    path, key, "this key appears twice; keep one (JSON readers disagree on which)"
                )
            seen.add(key)
            r.expect(":", key, "':'")
            if key == "trajectories":
                yield from _trajectories(r, path)
            else:
                yield "key", (key, r.value(key)[0])
            if r.expect(",}", "<root>", "',' or '}'") == "}":
                break
    if r.peek() != "":
        raise TrajectoryFileError(
            path, "<root>", f"unexpected text after the object at {r.where()}; {_FIX}"
        )
    if "trajectories" not in seen:
        raise TrajectoryFileError(path, "trajectories", f"required field is missing; {_FIX}")


def _trajectories(r: _Reader, path: str) -> Iterator[tuple[str, Any]]:
    if r.peek() != "[":
        obj = r.value("trajectories")[0]
        raise TrajectoryFileError(
            path, "trajectories", f"must be a list of trajectories, got {_kind(obj)}; {_FIX}"
        )
    r.pos += 1
    if r.peek() == "]":
        r.pos += 1
        return
    i = 0
    while True:
        field = f"trajectories[{i}]"
        obj, start, end = r.value(field)
        yield "traj", (i, _as_array(obj, r.buf, start, end, path, field))
        if r.expect(",]", "trajectories", "',' or ']' after a trajectory") == "]":
            return
        i += 1


def _as_array(obj: Any, buf: str, start: int, end: int, path: str, field: str) -> np.ndarray:
    """One trajectory as ``(T, D)`` float64; a :class:`TrajectoryFileError` at its first bad part."""
    try:  # only numbers and brackets (no bool, str, null, NaN): C-speed, ~1 ns per character
        plain = not buf[start:end].encode("ascii").translate(None, _NUMERIC)
    except UnicodeEncodeError:
        plain = False
    if plain:
        try:
            a = np.asarray(obj, dtype=np.float64)
        except ValueError:  # ragged rows
            a = None
        if (
            a is not None
            and a.ndim == 2
            and a.shape[0] >= 2
            and a.shape[1] in (2, 4)
            and np.isfinite(a).all()
        ):
            return a
    raise TrajectoryFileError(path, *_first_problem(obj, field))


def _first_problem(obj: Any, field: str) -> tuple[str, str]:
    """(field path, reason) of the first thing wrong with a trajectory that failed the fast check."""
    rows_fix = "each trajectory is a list of >= 2 rows [x, y] or [x, y, heading, speed]"
    if not isinstance(obj, list):
        return field, f"must be a list of rows, got {_kind(obj)}; {rows_fix}"
    if len(obj) < 2:
        return field, f"has {len(obj)} row(s); {rows_fix}"
    width = None
    for k, row in enumerate(obj):
        here = f"{field}[{k}]"
        if not isinstance(row, list) or len(row) not in (2, 4):
            got = f"{len(row)} values" if isinstance(row, list) else _kind(row)
            return here, f"must be a row of 2 or 4 numbers, got {got}; {rows_fix}"
        if width is not None and len(row) != width:
            return here, f"has {len(row)} values but row 0 has {width}; give every row one width"
        width = len(row)
        for j, v in enumerate(row):
            if isinstance(v, bool) or not isinstance(v, int | float):
                return (
                    f"{here}[{j}]",
                    f"must be a number, got {_kind(v)}; write it as a JSON number",
                )
            if not math.isfinite(v):
                return (
                    f"{here}[{j}]",
                    f"must be finite, got {v!r}; NaN and Infinity are not allowed",
                )
    return field, f"is not a usable trajectory; {rows_fix}"  # pragma: no cover - fast path agrees


def _kind(v: Any) -> str:
    if isinstance(v, bool) or v is None:
        return json.dumps(v)
    if isinstance(v, str):
        return f"the string {json.dumps(v[:30])}"
    return {dict: "an object", list: "a list"}.get(type(v), repr(v))


def _header(data: dict[str, Any], path: str, t0_s: float | None) -> TrajectoryFileHeader:
    data = dict(data)
    if t0_s is not None:  # an override (CLI --t0) stands in for the file's t0_s
        t0_s = _finite(t0_s, path)
        data.setdefault("t0_s", t0_s)
    try:
        h = TrajectoryFileHeader.model_validate(data)
    except ValidationError as e:
        err = e.errors()[0]
        name = str(err["loc"][0]) if err["loc"] else "<root>"
        fix = {
            "missing": "required field is missing; add it (the time of waypoint 0 [s] for t0_s,"
            " the scenario's dt_s for dt_s)",
            "finite_number": f"must be a finite number, got {err.get('input')!r}",
            "float_type": f"must be a number, got {_kind(err.get('input'))}",
        }.get(err["type"], err["msg"])
        raise TrajectoryFileError(path, name, fix) from None
    if t0_s is not None:
        h = TrajectoryFileHeader(t0_s=t0_s, dt_s=h.dt_s)
    return h


def _finite(t: Any, path: str) -> float:
    if isinstance(t, bool) or not isinstance(t, int | float) or not math.isfinite(t):
        raise TrajectoryFileError(path, "--t0", f"must be a finite time [s], got {t!r}")
    return float(t)


def _open(path: str | Path) -> IO[bytes]:
    try:
        return Path(path).open("rb")
    except OSError as e:
        raise TrajectoryFileError(str(path), "<file>", f"cannot read the file: {e.strerror}") from e


def read_header(path: str | Path, t0_s: float | None = None) -> TrajectoryFileHeader:
    """``t0_s`` and ``dt_s`` of a FILE (reads on to the end only if they follow the trajectories,
    and validates the whole file on the way)."""
    data: dict[str, Any] = {}
    with _open(path) as f:
        for kind, item in _events(f, str(path)):
            if kind == "key":
                data[item[0]] = item[1]
            elif ("t0_s" in data or t0_s is not None) and "dt_s" in data:
                break  # the header came first (as every writer here puts it): stop reading
    return _header(data, str(path), t0_s)


def iter_batches(
    path: str | Path, t0_s: float | None = None, max_rows: int = BATCH_ROWS
) -> tuple[TrajectoryFileHeader, Iterator[TrajectoryBatch]]:
    """The validated header and the FILE's trajectories as batches of one shape each, in file order
    within a shape, at most ``max_rows`` waypoints per batch (bounded memory for any file size).

    The header is checked before any trajectory is handed out; a problem further down the file
    raises :class:`TrajectoryFileError` when the iterator reaches it.
    """
    header = read_header(path, t0_s)

    def gen() -> Iterator[TrajectoryBatch]:
        groups: dict[tuple[int, int], tuple[list[int], list[np.ndarray]]] = {}
        rows = 0
        with _open(path) as f:
            for kind, item in _events(f, str(path)):
                if kind != "traj":
                    continue
                i, a = item
                idx, arrs = groups.setdefault(a.shape, ([], []))
                idx.append(i)
                arrs.append(a)
                rows += a.shape[0]
                if rows >= max_rows:
                    yield from _flush(groups)
                    rows = 0
        yield from _flush(groups)

    return header, gen()


def _flush(groups: dict) -> Iterator[TrajectoryBatch]:
    for idx, arrs in groups.values():
        yield TrajectoryBatch(np.asarray(idx, dtype=np.int64), np.stack(arrs))
    groups.clear()


def read_trajectory_file(
    path: str | Path, t0_s: float | None = None
) -> tuple[TrajectoryFileHeader, list[np.ndarray]]:
    """The whole FILE in memory: its header and one ``(T, D)`` array per trajectory, in order."""
    header, batches = iter_batches(path, t0_s)
    out: dict[int, np.ndarray] = {}
    for b in batches:
        out.update(zip(b.index.tolist(), b.array, strict=True))
    return header, [out[i] for i in range(len(out))]


def write_trajectory_file(
    path: str | Path, t0_s: float, dt_s: float, trajectories: np.ndarray, **extra: Any
) -> None:
    """Write a FILE at full float64 precision (``repr`` round-trips exactly); ``extra`` keys
    (JSON-serialisable) are written after ``t0_s`` and ``dt_s``."""
    doc = {"t0_s": float(t0_s), "dt_s": float(dt_s), **extra}
    doc["trajectories"] = np.asarray(trajectories, dtype=np.float64).tolist()
    Path(path).write_text(json.dumps(doc, allow_nan=False))
