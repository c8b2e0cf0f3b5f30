"""Strategy names → classes, with what each needs; :func:`make_strategy` builds one over shared slots.

One registry, read by everything that names a strategy: the CLI's choices and :func:`check_method`,
the bench's plan (which methods get a proposer, which a critic) and :func:`make_strategy`. Like the
proposer registry (``propose/registry.py``) an entry is a ``"module:Class"`` string, imported only
when the strategy is built, so naming or checking a method imports no strategy module.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Any

from .base import Strategy


@dataclass(frozen=True)
class StrategySpec:
    """One registered strategy.

    Attributes:
        name: what ``--method`` / ``--methods`` take and results.csv's ``method`` column shows.
        entry_point: ``"module:Class"``; the class is called ``Class(world, proposer, **kw)``, or
            ``Class(world, proposer, critic, **kw)`` where ``takes_critic``.
        needs_proposer: a generator method (its rows name the proposer; ``--vlm`` is checked).
        needs_critic: the counterfactual critic must be given (``make_strategy`` refuses None).
        takes_critic: the constructor takes the critic slot (``trace-nocritic`` passes None).
        in_bench: part of the default ``bench --methods`` (:data:`METHODS`).
        random_slot: the critic slot holds random control perturbations of the critic's size
            instead (``trace-randcf``; critic/randcf.py).
        random_companion: such random perturbations run beside the critic (``trace``).
    """

    name: str
    entry_point: str
    needs_proposer: bool
    needs_critic: bool = False
    takes_critic: bool = False
    in_bench: bool = True
    random_slot: bool = False
    random_companion: bool = False


_REGISTRY: dict[str, StrategySpec] = {}


def register_strategy(spec: StrategySpec) -> None:
    """Add a strategy. Registering the same spec again is harmless; another spec under a taken
    name is an error (it would silently swap what a stored result means)."""
    old = _REGISTRY.get(spec.name)
    if old is not None and old != spec:
        raise ValueError(f"strategy {spec.name!r} is already registered as {old.entry_point}")
    _REGISTRY[spec.name] = spec


for _spec in (
    StrategySpec("cot", "trace_forecast.reasoning.cot:CoT", needs_proposer=True),
    StrategySpec("giot", "trace_forecast.reasoning.giot:GIoT", needs_proposer=True),
    StrategySpec("tot", "trace_forecast.reasoning.tot:ToT", needs_proposer=True),
    StrategySpec(
        "trace",
        "trace_forecast.reasoning.trace:TRACE",
        needs_proposer=True,
        needs_critic=True,
        takes_critic=True,
        random_companion=True,
    ),
    StrategySpec("cv", "trace_forecast.reasoning.cv:ConstantVelocity", needs_proposer=False),
    StrategySpec("ctrv", "trace_forecast.reasoning.ctrv:CTRV", needs_proposer=False),
    StrategySpec(
        "uniform", "trace_forecast.reasoning.uniform:UniformSampler", needs_proposer=False
    ),
    # The explicit TRACE ablation: the same class with no critic; not in the default bench.
    StrategySpec(
        "trace-nocritic",
        "trace_forecast.reasoning.trace:TRACE",
        needs_proposer=True,
        takes_critic=True,
        in_bench=False,
    ),
    # The in-loop ablation of the learned critic: its slot filled by random perturbations of the
    # critic's size (the size rule: critic/randcf.py, docs/critic.md); not in the default bench.
    StrategySpec(
        "trace-randcf",
        "trace_forecast.reasoning.trace:TRACE",
        needs_proposer=True,
        takes_critic=True,
        in_bench=False,
        random_slot=True,
    ),
):
    register_strategy(_spec)


def strategy_spec(name: str, where: str = "--method") -> StrategySpec:
    """The registered spec of ``name``, else InputError naming the valid ones (see check_method)."""
    spec = _REGISTRY.get(name)
    if spec is None:
        from ..errors import InputError

        raise InputError(
            f"{where}: unknown method {name!r}; choose one of {', '.join(all_methods())}"
        )
    return spec


def all_methods() -> tuple[str, ...]:
    """Every name :func:`make_strategy` accepts, in registration order."""
    return tuple(_REGISTRY)


def bench_methods() -> tuple[str, ...]:
    """The methods of a default bench (registration order)."""
    return tuple(n for n, s in _REGISTRY.items() if s.in_bench)


def generator_methods() -> frozenset[str]:
    """The methods that call the generator (and so need ``--vlm``)."""
    return frozenset(n for n, s in _REGISTRY.items() if s.needs_proposer)


def needs_proposer(name: str) -> bool:
    """Whether ``name`` is a generator method (False for unknown names: check_method first)."""
    spec = _REGISTRY.get(name)
    return spec is not None and spec.needs_proposer


def needs_critic(name: str) -> bool:
    """Whether ``name`` must be given the counterfactual critic."""
    spec = _REGISTRY.get(name)
    return spec is not None and spec.needs_critic


# The built-in names (snapshots of the registry at import; the functions above see later
# registrations too). Public API: kept for callers that import them.
METHODS: tuple[str, ...] = bench_methods()
GENERATOR_METHODS: frozenset[str] = generator_methods()
ALL_METHODS: tuple[str, ...] = all_methods()


def check_method(name: str, where: str = "--method") -> str:
    """``name`` if it is a strategy name, else :class:`~trace_forecast.errors.InputError` naming
    the valid ones (cheap: call it before any computation)."""
    strategy_spec(name, where)
    return name


def make_strategy(
    name: str, *, world: Any, proposer: Any | None = None, critic: Any | None = None, **kw: Any
) -> Strategy:
    """Build a strategy by name.

    Args:
        name: a registered name (:func:`all_methods`: :data:`METHODS`, ``trace-nocritic``,
            ``trace-randcf``).
        world: the world model (``check(batch, t0_s, observations=None) -> Verdict``).
        proposer: the generator (needed by the generator methods: cot, giot, tot, trace).
        critic: the counterfactual critic (trace only; required there, see ``trace-nocritic``).
        **kw: strategy options (e.g. ``depth``, ``k`` for tot/trace).
    """
    spec = strategy_spec(name, "method")
    if spec.needs_proposer and proposer is None:
        raise ValueError(f"method {name!r} needs a proposer (e.g. make_proposer('offline'))")
    if spec.needs_critic and critic is None:
        raise ValueError(
            f"method {name!r} needs the critic (trace_forecast.critic.load_critic()); "
            "use 'trace-nocritic' to run the ablation explicitly"
        )
    module, _, attr = spec.entry_point.partition(":")
    cls = getattr(importlib.import_module(module), attr)
    if not spec.takes_critic:
        return cls(world, proposer, **kw)
    slot = critic if spec.needs_critic else None
    if spec.random_slot or spec.random_companion:
        from ..critic.randcf import RandomCounterfactuals

        # Random perturbations of the critic's size (critic/randcf.py), K as the critic's (8):
        # the same number of samples per parent and draw; of a critic passed, only its K is taken.
        rand = RandomCounterfactuals(k=getattr(critic, "k", 8))
        if spec.random_slot:
            slot = rand
            kw.setdefault("name", name)
        if spec.random_companion:
            # The learned critic's samples cluster (docs/critic.md); random ones of its size
            # spread: trace uses both, trace-randcf the random ones only.
            kw.setdefault("companion", rand)
    return cls(world, proposer, slot, **kw)
