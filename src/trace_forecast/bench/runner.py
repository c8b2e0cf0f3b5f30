"""The bench: tasks × methods × seeded runs, resumable, on a local process pool or on Ray.

Unit of work: one job per (task, run) computes Γ* of its five updates once, in memory, and runs every
pending method on that episode, storing each finished (task, method, run) in ``DIR/results.sqlite``
at once (one transaction each). A killed bench loses only the methods in progress; restarted, it
skips everything stored, so every (task, method, run) is stored exactly once.

Before any worker starts, the tasks, methods and proposer are validated and resolved
(:mod:`.plan`) and the folder is locked (:class:`~.procs.StoreLock`): a bad name fails in the
driver with its own message, a second bench on the same folder fails at once. Pool workers die
with the bench (:func:`~.procs.watch_parent`); on an error the pool's workers are terminated.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from ..errors import InputError, check_writable
from ..reasoning.registry import METHODS, check_method
from .context import RunContext
from .plan import BenchPlan, RunKey, check_proposer, make_plan, proposer_key, resolve_tasks
from .procs import StoreLock, watch_parent
from .store import ResultStore
from .toolkit import DEFAULT_TOOLKIT, resolve_toolkit

DEFAULT_TASKS: tuple[str, ...] = ("T1", "T2", "T3", "T4", "T5")
# Sanity bounds on the sizes a typo can blow up: the plan holds one key per (task, method, run),
# and a fork pool starts all its workers at once.
MAX_RUNS = 10_000
MAX_WORKERS = 256


@dataclass(frozen=True)
class BenchConfig:
    """Everything that defines a bench; printed into ``DIR/config.json`` and the store's meta.

    Attributes:
        tasks: scenario ids.
        methods: strategy names.
        runs: seeded runs per task (seeds ``0 .. runs-1``).
        vlm: proposer spec of the generator methods.
        out: output folder.
        executor: ``local`` (process pool) or ``ray``.
        workers: worker processes (default: the machine's cores).
        address: a Ray cluster to join (``ray`` only; default: start a local instance).
        base_url: OpenAI-compatible endpoint for the proposer.
        toolkit: ``"module:attribute"`` naming the stages (tests swap in fakes).
        figures: write the PNG figures (needs matplotlib).
        updates: score only the first updates of each episode (short smoke benches and tests);
            None: all of them (M1..M5). Part of the stored runs' identity (:mod:`.plan`).

    Invalid values raise :class:`~trace_forecast.errors.InputError` naming the option; task ids
    are checked by :func:`run_bench` (it loads them).
    """

    tasks: tuple[str, ...] = DEFAULT_TASKS
    methods: tuple[str, ...] = METHODS
    runs: int = 10
    vlm: str = "offline"
    out: str = "runs/bench"
    executor: str = "local"
    workers: int = field(default_factory=lambda: os.cpu_count() or 1)
    address: str | None = None
    base_url: str | None = None
    toolkit: str = DEFAULT_TOOLKIT
    figures: bool = True
    updates: int | None = None

    def __post_init__(self) -> None:
        if self.executor not in ("local", "ray"):
            raise InputError(f"--executor must be 'local' or 'ray', got {self.executor!r}")
        for name, most in (("runs", MAX_RUNS), ("workers", MAX_WORKERS)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise InputError(f"--{name} must be a whole number of at least 1, got {v!r}")
            if v > most:
                raise InputError(
                    f"--{name} {v} is above the limit of {most}; "
                    + (
                        "a bench that size would take days; run fewer seeds"
                        if name == "runs"
                        else "more processes than that only contend for the cores and memory"
                    )
                )
        if self.updates is not None and self.updates < 1:
            raise InputError(f"updates must be at least 1 (or None for all), got {self.updates}")
        if not self.methods:
            raise InputError("--methods: no method given; name at least one (e.g. --methods cv)")
        for m in self.methods:
            check_method(m, "--methods")
        check_proposer(self.vlm, "--vlm")
        # Repeats would run (and count) a method or task twice; keep the first of each.
        object.__setattr__(self, "methods", tuple(dict.fromkeys(self.methods)))
        object.__setattr__(self, "tasks", tuple(dict.fromkeys(self.tasks)))

    def proposer_key(self, method: str) -> str:
        """The proposer a method's results are stored under (``none`` for model-based ones)."""
        return proposer_key(self.vlm, method)


# --- the job (module-level so a process pool or Ray can ship it by reference) --------------------
def group_job(
    task: str,
    task_key: str,
    run: int,
    methods: list[tuple[str, str, str, dict]],
    cfg: dict[str, Any],
    store_path: str | None,
) -> list[tuple[str, list[dict]]]:
    """One (task, run): Γ* of its updates once, then every listed method on that episode.

    Γ* (often 10⁵ trajectories per update) stays in this process: shipping it to other jobs would
    cost more than computing it. Where the worker sees the driver's disk (local executors) it
    stores each finished method itself, so a kill loses only the method in progress; the driver
    stores the returned rows again (a no-op for the ones already there) for remote workers.

    ``task`` is what make_scenario loads, ``task_key`` its canonical id (stored and shown);
    ``methods`` lists ``(method, proposer, variant, identity)``; ``cfg["context"]`` is the
    bench's :class:`~.context.RunContext` (pickled with the job).
    """
    from .episode import episode_inputs, run_method

    tk = resolve_toolkit(cfg["toolkit"])
    # Scenario (a recorded file: its run-th vehicle), episode, world model and Γ*, once.
    inputs = episode_inputs(task, run, toolkit=tk, n_updates=cfg.get("updates"))
    store = ResultStore(store_path) if store_path else None
    out = []
    for m, proposer, var, ident in methods:
        rows = run_method(
            inputs, m, vlm=cfg["vlm"], base_url=cfg["base_url"], context=cfg.get("context")
        ).rows
        for r in rows:
            r["task"] = task_key
        if store is not None:
            store.add(task_key, m, proposer, run, rows, var, ident)
        out.append((m, rows))
    return out


class _Inline:
    """workers=1: run the jobs one after the other in this process (deterministic, debuggable)."""

    def results(self, fn: Any, jobs: dict[Any, tuple]) -> Iterator[tuple[Any, Any]]:
        for key, args in jobs.items():
            yield key, fn(*args)

    def shutdown(self, cancel: bool = False) -> None:
        pass


def _as_completed(submit: Any, fn: Any, jobs: dict[Any, tuple]) -> Iterator[tuple[Any, Any]]:
    futs = {submit(fn, *args): key for key, args in jobs.items()}
    while futs:
        done, _ = wait(list(futs), return_when=FIRST_COMPLETED)
        for f in done:
            yield futs.pop(f), f.result()


class _Pool(ProcessPoolExecutor):
    def results(self, fn: Any, jobs: dict[Any, tuple]) -> Iterator[tuple[Any, Any]]:
        return _as_completed(self.submit, fn, jobs)

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False, cancel: bool = False):
        # On an error or Ctrl-C the jobs in flight are abandoned: stop their workers now rather
        # than let them compute (and spend VLM calls) for a bench that is over.
        procs = list((getattr(self, "_processes", None) or {}).values()) if cancel else []
        super().shutdown(wait=wait and not cancel, cancel_futures=cancel_futures or cancel)
        for p in procs:
            p.terminate()
        for p in procs:
            p.join(timeout=5)


class _Ray:
    """Ray: the same jobs as remote tasks; ``ObjectRef.future()`` gives concurrent futures."""

    def __init__(self, cfg: BenchConfig) -> None:
        from ..errors import require

        ray = require("ray", "ray", "the ray executor")
        self.ray = ray
        self._tmp = None
        env = {
            "env_vars": {
                "PYTHONPATH": os.pathsep.join(
                    [p for p in (os.environ.get("PYTHONPATH", ""), os.getcwd()) if p]
                )
            }
        }
        if not ray.is_initialized():
            if cfg.address:
                ray.init(address=cfg.address, runtime_env=env, log_to_driver=False)
            else:
                # A short temp dir: Ray's unix socket paths must stay under ~107 characters.
                self._tmp = tempfile.mkdtemp(prefix="ray", dir="/tmp")
                ray.init(
                    num_cpus=cfg.workers,
                    _temp_dir=self._tmp,
                    include_dashboard=False,
                    runtime_env=env,
                    log_to_driver=False,
                )
            self._owns = True
        else:
            self._owns = False
        self._remote = {}

    def submit(self, fn: Any, *args: Any) -> Future:
        if fn not in self._remote:
            self._remote[fn] = self.ray.remote(fn)
        return self._remote[fn].remote(*args).future()

    def results(self, fn: Any, jobs: dict[Any, tuple]) -> Iterator[tuple[Any, Any]]:
        return _as_completed(self.submit, fn, jobs)

    def shutdown(self, cancel: bool = False) -> None:
        if self._owns:
            self.ray.shutdown()


def _executor(cfg: BenchConfig, n_jobs: int) -> Any:
    if cfg.executor == "ray":
        return _Ray(cfg)
    if cfg.workers == 1:
        return _Inline()
    import multiprocessing as mp

    ctx = mp.get_context("fork" if os.name == "posix" else "spawn")
    # A fork pool starts every worker up front: never more of them than there are jobs.
    return _Pool(
        max_workers=max(1, min(cfg.workers, n_jobs)),
        mp_context=ctx,
        initializer=watch_parent,
        initargs=(os.getpid(),),
    )


def pending(cfg: BenchConfig, store: ResultStore, plan: BenchPlan | None = None) -> list[RunKey]:
    """The keys of the bench not yet in the store, in a stable order."""
    done = store.done()
    return [k for k in (plan or make_plan(cfg)).keys if tuple(k) not in done]


def run_bench(
    cfg: BenchConfig,
    *,
    stop_after: int | None = None,
    progress: bool = True,
    report: bool = True,
    context: RunContext | None = None,
) -> Path:
    """Run (or resume) a bench and write its outputs; returns ``DIR``.

    Args:
        cfg: the bench.
        context: the invocation's settings that are not part of any result (VLM transcript,
            cache, timeout, retries; ``--record``), handed to every worker.
        stop_after: stop (KeyboardInterrupt) once at least this many runs were stored (checked
            when a (task, run) job returns): simulates a kill.
        progress: show a rich progress bar with ETA.
        report: write results.csv, tables and figures at the end.
    """
    # Everything a worker could fail on by name is checked here, before any computation.
    check_writable(cfg.out, "--out", "folder")
    plan = make_plan(cfg, resolve_tasks(cfg.tasks, cfg.toolkit, cfg.runs))
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    with StoreLock(out):
        store = ResultStore(out / "results.sqlite")
        store.set_meta("config", asdict(cfg))
        store.set_meta("tasks", {t.key: t.arg for t in plan.tasks})
        _run_pending(cfg, plan, store, stop_after, progress, context or RunContext())
        if report:
            from .report import write_report

            write_report(cfg, store, plan)
    return out


def _run_pending(
    cfg: BenchConfig,
    plan: BenchPlan,
    store: ResultStore,
    stop_after: int | None,
    progress: bool,
    context: RunContext,
) -> None:
    todo = pending(cfg, store, plan)
    by_group: dict[tuple[str, int], list[tuple[str, str, str, dict]]] = {}
    for k in todo:
        ident = plan.identities[(k.task, k.method)]
        by_group.setdefault((k.task, k.run), []).append((k.method, k.proposer, k.variant, ident))
    cfgd = {
        "vlm": cfg.vlm,
        "base_url": cfg.base_url,
        "toolkit": cfg.toolkit,
        "updates": cfg.updates,
        "context": context,
    }
    # Remote Ray workers cannot see this disk; local ones (pool, inline, local Ray) can.
    store_path = None if (cfg.executor == "ray" and cfg.address) else str(store.path)
    jobs = {(t, r): (plan.arg(t), t, r, ms, cfgd, store_path) for (t, r), ms in by_group.items()}
    ex = _executor(cfg, len(jobs)) if todo else _Inline()
    stored = 0
    bar = _Progress(len(todo), progress)
    try:
        for (t, r), result in ex.results(group_job, jobs):
            specs = {m: (p, v, i) for m, p, v, i in by_group[(t, r)]}
            for m, rows in result:
                p, v, ident = specs[m]
                store.add(t, m, p, r, rows, v, ident)
                stored += 1
                bar.advance(f"{t} {m} run {r}")
            if stop_after is not None and stored >= stop_after:
                raise KeyboardInterrupt(f"stop_after={stop_after}")
    except BaseException:
        ex.shutdown(cancel=True)
        bar.close()
        raise
    bar.close()
    ex.shutdown()


class _Progress:
    def __init__(self, total: int, enabled: bool) -> None:
        self.p = None
        if enabled and total:
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                Progress,
                TextColumn,
                TimeElapsedColumn,
                TimeRemainingColumn,
            )

            self.p = Progress(
                TextColumn("{task.description}"),
                BarColumn(),
                MofNCompleteColumn(),
                TimeElapsedColumn(),
                TextColumn("ETA"),
                TimeRemainingColumn(),
            )
            self.p.start()
            self.task = self.p.add_task("bench", total=total)

    def advance(self, what: str) -> None:
        if self.p:
            from rich.markup import escape  # a task may be a path holding "[/]"

            self.p.update(self.task, advance=1, description=f"bench [dim]{escape(what)}[/]")

    def close(self) -> None:
        if self.p:
            self.p.stop()
