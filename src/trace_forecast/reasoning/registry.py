"""Strategy names → classes; :func:`make_strategy` builds one over shared slots."""

from __future__ import annotations

from typing import Any

from .base import Strategy

METHODS: tuple[str, ...] = ("cot", "giot", "tot", "trace", "cv", "ctrv", "uniform")
GENERATOR_METHODS = frozenset({"cot", "giot", "tot", "trace", "trace-nocritic", "trace-randcf"})
# Every name make_strategy accepts: the methods of a bench plus the explicit TRACE ablations:
# without the critic, and with its slot filled by random perturbations of the critic's size
# (critic/randcf.py, docs/critic.md).
ALL_METHODS: tuple[str, ...] = (*METHODS, "trace-nocritic", "trace-randcf")


def check_method(name: str, where: str = "--method") -> str:
    """``name`` if it is a strategy name, else :class:`~trace_forecast.errors.InputError` naming
    the valid ones (cheap: call it before any computation)."""
    if name not in ALL_METHODS:
        from ..errors import InputError

        raise InputError(
            f"{where}: unknown method {name!r}; choose one of {', '.join(ALL_METHODS)}"
        )
    return name


def make_strategy(
    name: str, *, world: Any, proposer: Any | None = None, critic: Any | None = None, **kw: Any
) -> Strategy:
    """Build a strategy by name.

    Args:
        name: one of :data:`ALL_METHODS` (the bench's methods, ``trace-nocritic``, ``trace-randcf``).
        world: the world model (``check(batch, t0_s, observations=None) -> Verdict``).
        proposer: the generator (needed by cot, giot, tot, trace).
        critic: the counterfactual critic (trace only; required there, see ``trace-nocritic``).
        **kw: strategy options (e.g. ``depth``, ``k`` for tot/trace).
    """
    from .cot import CoT
    from .ctrv import CTRV
    from .cv import ConstantVelocity
    from .giot import GIoT
    from .tot import ToT
    from .trace import TRACE
    from .uniform import UniformSampler

    if name in GENERATOR_METHODS and proposer is None:
        raise ValueError(f"method {name!r} needs a proposer (e.g. make_proposer('offline'))")
    if name == "trace":
        if critic is None:
            raise ValueError(
                "method 'trace' needs the critic (trace_forecast.critic.load_critic()); "
                "use 'trace-nocritic' to run the ablation explicitly"
            )
        if "companion" not in kw:
            from ..critic.randcf import RandomCounterfactuals

            # The learned critic's samples cluster (docs/critic.md); random ones of its size
            # (the trace-randcf slot) spread. trace uses both; the ablation has only the latter.
            kw["companion"] = RandomCounterfactuals(k=getattr(critic, "k", 8))
        return TRACE(world, proposer, critic, **kw)
    if name == "trace-nocritic":
        return TRACE(world, proposer, None, **kw)
    if name == "trace-randcf":
        from ..critic.randcf import RandomCounterfactuals

        # K as the shipped critic's (8): the same number of samples per parent and draw. A
        # critic passed here is ignored; only its K is taken.
        slot = RandomCounterfactuals(k=getattr(critic, "k", 8))
        return TRACE(world, proposer, slot, name="trace-randcf", **kw)
    table = {
        "cot": CoT,
        "giot": GIoT,
        "tot": ToT,
        "cv": ConstantVelocity,
        "ctrv": CTRV,
        "uniform": UniformSampler,
    }
    check_method(name, "method")
    return table[name](world, proposer, **kw)
