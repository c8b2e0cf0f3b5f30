"""What a bench invocation asks for, resolved and validated before any work starts.

A stored run is identified by ``(task, method, proposer, variant, run)``:

* ``task``: the scenario's canonical id (``T1`` and ``T1-head-on-v1`` are one task);
* ``proposer``: the ``--vlm`` spec for generator methods, ``none`` for model-based ones;
* ``variant``: a short hash of everything else a row depends on (:func:`identity`): the scenario's
  content, the toolkit, the number of updates, the endpoint (generator methods) and the critic's
  weights (``trace``). Rows made under another configuration are never resumed into, averaged with
  or reported beside the current ones.

The report reads exactly the keys :func:`make_plan` lists for the invocation (tasks × methods ×
runs ``0..runs-1`` × proposer × variant), so a folder holding other runs cannot change a table.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

from ..errors import InputError
from ..reasoning.registry import needs_critic, needs_proposer
from .toolkit import DEFAULT_TOOLKIT, resolve_toolkit


class RunKey(NamedTuple):
    """The identity of one stored (task, method, run)."""

    task: str
    method: str
    proposer: str
    variant: str
    run: int


@dataclass(frozen=True)
class TaskRef:
    """One task of a bench.

    Attributes:
        key: the canonical id stored and shown (the scenario's own id, e.g. ``T1-head-on-v1``).
        arg: what a worker passes to ``make_scenario`` (the full id, or an absolute file path).
        sha256: hash of the scenario's validated content.
    """

    key: str
    arg: str
    sha256: str


@dataclass(frozen=True)
class BenchPlan:
    """The resolved bench: its tasks, every key it asks for, and each key's identity."""

    tasks: tuple[TaskRef, ...]
    keys: tuple[RunKey, ...]
    identities: dict[tuple[str, str], dict[str, Any]]
    toolkit: str = DEFAULT_TOOLKIT

    def arg(self, task_key: str) -> str:
        return next(t.arg for t in self.tasks if t.key == task_key)


def _sha(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()


def _scenario_sha(sc: Any) -> str:
    spec = getattr(sc, "spec", None)
    dump = getattr(spec, "model_dump_json", None)
    text = dump() if callable(dump) else repr(spec)
    if getattr(sc, "recording", None) is not None:
        # A recorded file's run i forecasts its i-th eligible vehicle: the variant (part of every
        # stored key) names that list, so a stored run always means the same target_id.
        from ..sim.recorded import eligible_ids

        text += "|targets=" + ",".join(map(str, eligible_ids(sc)))
    return _sha(text)


def resolve_tasks(
    tasks: tuple[str, ...], toolkit: Any = None, runs: int | None = None
) -> tuple[TaskRef, ...]:
    """Load every task once (a bad id or file raises its ScenarioError here, in the driver, with
    the known ids) and map each to its canonical id; aliases of one scenario collapse into one.
    ``runs``: a recorded file must have that many eligible vehicles (run i forecasts the i-th), or
    its ScenarioError is raised here, before any run starts rather than at run i."""
    if not tasks:
        raise InputError("--tasks: no task given; name at least one (e.g. --tasks T1)")
    from ..scenario.commonroad import target_chosen_elsewhere

    tk = resolve_toolkit(toolkit)
    out: dict[str, TaskRef] = {}
    for t in tasks:
        # A recorded file's run i forecasts its i-th eligible vehicle, not the default target.
        with target_chosen_elsewhere():
            sc = tk.make_scenario(t)
        if runs and getattr(sc, "recording", None) is not None:
            from ..sim.recorded import target_for_run

            target_for_run(sc, int(runs) - 1)  # the last run's vehicle must exist
        key = str(sc.id)
        p = Path(str(t))
        arg = str(p.resolve()) if p.is_file() else key
        ref = TaskRef(key=key, arg=arg, sha256=_scenario_sha(sc))
        old = out.get(key)
        if old is not None and old.sha256 != ref.sha256:
            raise InputError(
                f"--tasks: {old.arg} and {t} are two different scenarios with the same id "
                f"{key!r}; give one of them another id so their rows cannot mix"
            )
        out.setdefault(key, ref)
    return tuple(out.values())


def check_proposer(spec: str, where: str = "--vlm") -> str:
    """``spec`` if its proposer prefix is registered (and names a model or file), else InputError."""
    from ..propose.registry import registered

    prefix, _, arg = spec.partition(":")
    known = registered()
    forms = ", ".join(
        p if p == "offline" else f"{p}:{'FILE' if p == 'replay' else 'MODEL'}" for p in known
    )
    if prefix not in known:
        raise InputError(f"{where}: unknown proposer {spec!r}; use one of: {forms}")
    if prefix != "offline" and not arg:
        raise InputError(
            f"{where}: {spec!r} needs a {'file' if prefix == 'replay' else 'model'}: {forms}"
        )
    if prefix == "replay" and not Path(arg).is_file():
        raise InputError(
            f"{where}: replay transcript {arg!r} is not a file; record one with --transcript"
        )
    return spec


def proposer_key(vlm: str, method: str) -> str:
    """The proposer a method's rows are stored under (``none`` for model-based methods)."""
    return vlm if needs_proposer(method) else "none"


def shipped_critic_sha() -> str | None:
    """The recorded sha256 of the shipped critic weights (read from critic.json; no torch)."""
    from ..critic.inference import default_checkpoint_dir

    try:
        return json.loads((default_checkpoint_dir() / "critic.json").read_text())["weights_sha256"]
    except (OSError, ValueError, KeyError):
        return None


def identity(cfg: Any, method: str, task: TaskRef, critic_sha: str | None) -> dict[str, Any]:
    """Everything besides (task, method, proposer, run) that one stored run's rows depend on."""
    ident: dict[str, Any] = {
        "scenario_sha256": task.sha256,
        "toolkit": cfg.toolkit,
        "updates": cfg.updates,
    }
    if needs_proposer(method):
        # Hashed: an endpoint may carry credentials in its userinfo or query.
        ident["base_url_sha256"] = _sha(cfg.base_url) if cfg.base_url else None
    if needs_critic(method):
        ident["critic_weights_sha256"] = critic_sha
    return ident


def variant(ident: dict[str, Any]) -> str:
    return _sha(json.dumps(ident, sort_keys=True))[:16]


def make_plan(cfg: Any, tasks: tuple[TaskRef, ...] | None = None) -> BenchPlan:
    """The keys a bench configuration asks for (tasks resolved and validated here)."""
    refs = tasks if tasks is not None else resolve_tasks(cfg.tasks, cfg.toolkit, cfg.runs)
    critic = (
        shipped_critic_sha()
        if cfg.toolkit == DEFAULT_TOOLKIT and any(needs_critic(m) for m in cfg.methods)
        else None
    )
    idents = {(t.key, m): identity(cfg, m, t, critic) for t in refs for m in cfg.methods}
    keys = tuple(
        RunKey(t.key, m, proposer_key(cfg.vlm, m), variant(idents[(t.key, m)]), r)
        for t in refs
        for r in range(cfg.runs)
        for m in cfg.methods
    )
    return BenchPlan(refs, keys, idents, cfg.toolkit)
