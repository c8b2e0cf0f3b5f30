"""What one command invocation hands every stage it runs, explicitly: :class:`RunContext`.

The CLI builds one from its options (``--transcript``, ``--vlm-cache``, ``--timeout-s``,
``--retries``, ``bench --record``), validated before anything runs, and passes it down: to
:func:`~trace_forecast.bench.single.run_episode`, :func:`~trace_forecast.bench.runner.run_bench`
(whose worker processes receive it pickled with their job) and from there to
:func:`~trace_forecast.propose.registry.make_proposer`. Nothing travels in ``os.environ``; the
environment variables a *user* sets (README: ``TRACE_FORECAST_VLM_TRANSCRIPT``,
``TRACE_FORECAST_VLM_CACHE``, ...) are still read by ``make_proposer`` where the context leaves a
setting unset.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any


@dataclass(frozen=True)
class RecordRequest:
    """``bench --record TASK:METHOD:RUN``: record that one episode to these files.

    Attributes:
        task: the scenario's canonical id; ``method``, ``run``: the episode's.
        rerun / mcap: absolute paths of the ``.rrd`` / ``.mcap`` files (None: not asked for).
    """

    task: str
    method: str
    run: int
    rerun: str | None = None
    mcap: str | None = None

    def matches(self, scenario_id: str, method: str, run: int) -> bool:
        return (self.task, self.method, int(self.run)) == (scenario_id, method, int(run))

    def as_dict(self) -> dict[str, Any]:
        """The form :func:`~trace_forecast.viz.recording.write_requested` reads."""
        return {
            "task": self.task,
            "method": self.method,
            "run": int(self.run),
            "rerun": self.rerun,
            "mcap": self.mcap,
        }


@dataclass(frozen=True)
class RunContext:
    """Settings of one invocation that are not part of any result (frozen, picklable).

    Attributes:
        transcript: JSONL file every VLM call is appended to (absolute path) or None.
        vlm_cache: on-disk VLM response cache directory (absolute path) or None.
        timeout_s: per-attempt VLM timeout [s] or None (``make_proposer``'s default).
        retries: retries of a failed VLM attempt (0..10) or None (the default).
        record: the bench episode to record (:class:`RecordRequest`) or None.
    """

    transcript: str | None = None
    vlm_cache: str | None = None
    timeout_s: float | None = None
    retries: int | None = None
    record: RecordRequest | None = None

    @classmethod
    def from_options(
        cls,
        *,
        transcript: str | Path | None = None,
        vlm_cache: str | Path | None = None,
        timeout_s: float | None = None,
        retries: int | None = None,
        record: RecordRequest | None = None,
    ) -> RunContext:
        """Validate the CLI's options (InputError naming the option, exit 3) and create the
        transcript's folder and the cache folder, so a worker never races to make them."""
        from ..errors import check_writable
        from ..propose.retry import check_retries, check_timeout_s

        check_writable(transcript, "--transcript", "file")
        check_writable(vlm_cache, "--vlm-cache", "folder")
        t = c = None
        if transcript is not None:
            p = Path(transcript)
            p.parent.mkdir(parents=True, exist_ok=True)
            t = str(p.resolve())
        if vlm_cache is not None:
            p = Path(vlm_cache)
            p.mkdir(parents=True, exist_ok=True)
            c = str(p.resolve())
        return cls(
            transcript=t,
            vlm_cache=c,
            timeout_s=None if timeout_s is None else check_timeout_s(timeout_s, "--timeout-s"),
            retries=None if retries is None else check_retries(retries, "--retries"),
            record=record,
        )

    def proposer_kwargs(self) -> dict[str, Any]:
        """The :func:`~trace_forecast.propose.registry.make_proposer` arguments this context
        sets (only those it sets: the rest keep make_proposer's own defaults)."""
        kw = {
            "transcript": self.transcript,
            "cache_dir": self.vlm_cache,
            "timeout_s": self.timeout_s,
            "max_retries": self.retries,
        }
        return {k: v for k, v in kw.items() if v is not None}

    def record_for(self, scenario_id: str, method: str, run: int) -> RecordRequest | None:
        """The record request if it names this episode, else None."""
        r = self.record
        return r if r is not None and r.matches(scenario_id, method, run) else None
