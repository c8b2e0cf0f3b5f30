"""What the VLM commands share: recording (``--transcript``, ``--vlm-cache``), the call limits
(``--timeout-s``, ``--retries``) and the exit code 4 when the generator failed.

The options become one :class:`~trace_forecast.bench.context.RunContext` (:func:`run_context`),
validated before anything runs and passed explicitly to the run, the bench (and its workers,
pickled with their jobs) and every proposer they make. Nothing is written to ``os.environ``.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

TRANSCRIPT_HELP = "append every VLM call to this JSONL transcript (replay with --vlm replay:FILE)"
CACHE_HELP = "on-disk VLM response cache directory (a repeated request costs nothing)"
TIMEOUT_HELP = (
    "seconds one VLM request may take (default 60); a timed-out request is retried at most once"
)
RETRIES_HELP = (
    "retries of a failed VLM request on 5xx, 429 or connection errors, 0-10 (default 3; "
    "timeouts: at most 1)"
)


def run_context(
    transcript: Path | None,
    vlm_cache: Path | None,
    timeout_s: float | None,
    retries: int | None,
    record: Any = None,
) -> Any:
    """The :class:`~trace_forecast.bench.context.RunContext` of a command's options; a bad
    ``--timeout-s`` / ``--retries`` is an InputError (exit 3) here, before anything runs."""
    from ..bench.context import RunContext

    return RunContext.from_options(
        transcript=transcript,
        vlm_cache=vlm_cache,
        timeout_s=timeout_s,
        retries=retries,
        record=record,
    )


def _counts(text: Any) -> Counter:
    """``"backend.timeout=2,parse.empty=1"`` (a row's ``failures``) → a Counter."""
    out: Counter = Counter()
    for part in str(text or "").split(","):
        code, _, n = part.partition("=")
        if code and n.strip().isdigit():
            out[code] += int(n)
    return out


def _flag(v: Any) -> bool:
    return str(v).strip() not in ("", "0", "0.0", "False", "None", "nan")


def check_generator(rows: Iterable[Mapping[str, Any]], where: str) -> str:
    """Raise GeneratorFailed (exit 4) if any update row failed entirely; else return a note on
    the failed calls of partial successes (``""`` if none failed).

    ``rows``: update rows (run.json's ``updates`` or results.csv's rows, values as text or numbers)
    with the ``generator_failed``, ``failed_calls``, ``failures`` and ``generator_error`` columns.
    """
    from ..errors import GeneratorFailed
    from ..propose.failures import format_counts

    # Only updates of generator methods can fail this way (model-based rows say proposer "none").
    rows = [r for r in rows if str(r.get("proposer", "")) != "none"]
    failed = [r for r in rows if _flag(r.get("generator_failed"))]
    codes: Counter = Counter()
    for r in rows:
        codes += _counts(r.get("failures"))
    n_calls = sum(int(float(r.get("failed_calls") or 0)) for r in rows)
    last = next((str(r["generator_error"]) for r in reversed(rows) if r.get("generator_error")), "")
    if failed:
        raise GeneratorFailed(
            f"{len(failed)} of {len(rows)} generator updates failed: every generator call failed "
            f"({format_counts(dict(codes)) or 'the generator was down'}); they are recorded as "
            f"failed (generator_failed=1, no coverage) in {where}. Last failure: {last}"
        )
    if n_calls:
        return (
            f"note: {n_calls} generator calls failed ({format_counts(dict(codes))}); the other "
            f"calls of those updates answered. Last failure: {last}"
        )
    return ""


def report_generator(rows: Iterable[Mapping[str, Any]], where: str) -> None:
    """:func:`check_generator`, printing its note (partial failures) on stderr."""
    import typer

    note = check_generator(rows, where)
    if note:
        from ..propose.redact import redact

        typer.echo(redact(note), err=True)


def report_bench_generator(out: Path) -> None:
    """:func:`report_generator` over the bench's ``DIR/results.csv`` (the rows its tables show)."""
    import csv

    path = Path(out) / "results.csv"
    if not path.exists():
        return
    with path.open(newline="", encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    report_generator(rows, str(path))
