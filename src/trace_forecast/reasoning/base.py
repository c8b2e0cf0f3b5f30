"""The common base of every forecasting strategy (CoT, GIoT, ToT, TRACE and the model-based baselines).

A strategy is asked once per measurement update for a set Γ† of at most N hypotheses from the update
time ``t0_s`` to the horizon. All strategies share the same slots and budgets:

* the generator (a :class:`~trace_forecast.core.Proposer`) with at most ``max_calls`` calls per update
  (``scenario.spec.evaluation.max_calls``);
* the world model (anything with ``check(batch, t0_s, observations=None) -> Verdict``);
* the output size N (``scenario.spec.evaluation.n_hypotheses``), reached by
  :func:`~trace_forecast.reasoning.selection.select_n`, which sees neither Γ* nor the true future.

What a strategy sees is exactly :class:`UpdateContext`: the scenario, the state estimate, the
observer's state and the observation history. Γ* and the true future never enter it.
"""

from __future__ import annotations

import time
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..core import FeedbackMemory, Observation, Proposal, ProposalRequest, StateEstimate, Usage
from ..errors import BudgetExceeded
from ..kinematics import invert
from .selection import select_n


@dataclass(frozen=True)
class UpdateContext:
    """Everything a strategy may use at one measurement update (never Γ* or the truth).

    Attributes:
        scenario: the compiled scenario (map, rules, limits, budgets).
        estimate: the target's estimated state ŝ(t0) with its uncertainty.
        observer_state: ``(4,)`` the observer's state at ``t0_s`` [x m, y m, heading rad, speed m/s].
        observations: the observation history Ω up to ``t0_s``.
        update_index: 1-based measurement update (M1..M5).
        seed: the strategy's seed for this update (sampling baselines, proposer seeds).
    """

    scenario: Any
    estimate: StateEstimate
    observer_state: np.ndarray
    observations: tuple[Observation, ...]
    update_index: int
    seed: int = 0

    @property
    def t0_s(self) -> float:
        return float(self.estimate.t_s)


@dataclass
class UpdateResult:
    """What a strategy returned at one update, with the counts the evaluation reports.

    Attributes:
        hypotheses: ``(n, T + 1, 4)`` the output Γ†, ``n <= N`` (feasible first, see select_n).
        feasible: ``(n,)`` F's verdict on each output (observations not used, same for all methods).
        generated: every trajectory the generator and the critic produced in this update (partial
            and full), each checked by F once.
        rejected: how many of ``generated`` F rejected.
        generator_valid: full-horizon trajectories produced by the generator itself (before any
            critic) that F accepts; for the model-based baselines, their feasible samples.
        calls: generator calls made (``<= max_calls``).
        tokens: generator tokens (input + output).
        generator_latency_s: the generator's own time, as its Usage reports it.
        wall_s: wall time of the whole update.
        own_s: ``wall_s - generator_latency_s``: the strategy's own work.
        rationale: the generator's last rationale (for figures and logs).
        extra: strategy-specific counts (e.g. TRACE's edge cases, pruned branches).
    """

    hypotheses: np.ndarray
    feasible: np.ndarray
    generated: int = 0
    rejected: int = 0
    generator_valid: int = 0
    calls: int = 0
    tokens: int = 0
    generator_latency_s: float = 0.0
    wall_s: float = 0.0
    own_s: float = 0.0
    rationale: str = ""
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def invalid_fraction(self) -> float:
        """Fraction of everything generated (generator + critic) that F rejected; 0 if nothing was."""
        return self.rejected / self.generated if self.generated else 0.0


class Strategy(ABC):
    """Base class: holds the slots and budgets, counts calls and checks, and cuts outputs to N.

    Subclasses implement :meth:`_forecast` and return full-horizon candidates ``(M, T + 1, 4)``
    (with F's verdict if they already have it); the base records counts and selects N. Stateful strategies (TRACE) override
    :meth:`reset`, which the episode runner calls before M1.
    """

    name: str = "base"
    uses_generator: bool = True

    def __init__(self, world: Any, proposer: Any | None = None) -> None:
        self.world = world
        self.proposer = proposer
        self._acc: dict[str, Any] = {}

    # --- lifecycle ------------------------------------------------------------------------
    def reset(self) -> None:  # noqa: B027 - stateless strategies need no reset; stateful ones override
        """Forget everything from a previous episode."""

    def update(self, ctx: UpdateContext) -> UpdateResult:
        """Forecast at one measurement update; budgets are enforced here and in :meth:`_propose`."""
        sc = ctx.scenario
        n_out = int(sc.spec.evaluation.n_hypotheses)
        self._acc = {
            "calls": 0,
            "tokens": 0,
            "latency": 0.0,
            "generated": 0,
            "rejected": 0,
            "generator_valid": 0,
            "rationale": "",
            "extra": {},
        }
        start = time.perf_counter()
        cands, feas = self._forecast(ctx)
        if len(cands) == 0:
            cands, feas = np.empty((0, sc.n_steps + 1, 4)), np.zeros(0, bool)
        elif feas is None:
            feas = self.check(cands, ctx.t0_s).feasible
        # A strategy may rank some candidates first (TRACE: the generator's best-supported ones).
        idx = select_n(cands, feas, n_out, lead=self._acc.get("lead"))
        hyps, feas = cands[idx], feas[idx]
        wall = time.perf_counter() - start
        a = self._acc
        return UpdateResult(
            hypotheses=hyps,
            feasible=np.asarray(feas, bool),
            generated=a["generated"],
            rejected=a["rejected"],
            generator_valid=a["generator_valid"],
            calls=a["calls"],
            tokens=a["tokens"],
            generator_latency_s=a["latency"],
            wall_s=wall,
            own_s=max(wall - a["latency"], 0.0),
            rationale=a["rationale"],
            extra=dict(a["extra"]),
        )

    @abstractmethod
    def _forecast(self, ctx: UpdateContext) -> tuple[np.ndarray, np.ndarray | None]:
        """Full-horizon candidates ``(M, T + 1, 4)`` and F's verdict on them (None: base checks)."""
        ...

    # --- shared helpers -------------------------------------------------------------------
    def check(self, batch: np.ndarray, t0_s: float, observations: Any = None):
        """F on a batch (empty batches allowed)."""
        return self.world.check(batch, t0_s, observations=observations)

    def feasible(self, batch: np.ndarray, t0_s: float) -> np.ndarray:
        """F's verdict alone, ``(B,)`` bool: the world model's fast path where it has one
        (``feasible_mask``: the same verdicts, each trajectory's checks stopping at its first
        violation, no reason lists), else :meth:`check`. For the samples only counted, not shown."""
        batch = np.asarray(batch, float)
        fast = getattr(self.world, "feasible_mask", None)
        if fast is None or len(batch) == 0:
            return np.asarray(self.check(batch, t0_s).feasible, bool)
        return np.asarray(fast(batch, t0_s)[0], bool)

    def count_generated(self, verdict_feasible: np.ndarray) -> None:
        """Record trajectories produced by the generator or critic and F's verdicts on them."""
        f = np.asarray(verdict_feasible, bool)
        self._acc["generated"] += int(f.size)
        self._acc["rejected"] += int((~f).sum())

    def _propose(
        self,
        ctx: UpdateContext,
        *,
        node: np.ndarray,
        k: int,
        horizon_steps: int,
        strategy: str,
        round_index: int,
        memory: FeedbackMemory | None = None,
        previous: np.ndarray | None = None,
        final_n: int = 0,
        final_given: int = 0,
    ) -> Proposal:
        """One generator call, counted against ``max_calls``; raises BudgetExceeded past it.
        ``previous``, ``final_n``, ``final_given``: see :class:`~trace_forecast.core.ProposalRequest`."""
        sc = ctx.scenario
        if self.proposer is None:
            raise ValueError(f"strategy {self.name!r} needs a proposer; pass one to make_strategy")
        if self._acc["calls"] >= self.max_calls(sc):
            raise BudgetExceeded(
                f"{self.name}: generator call budget of {self.max_calls(sc)} per update is spent"
            )
        req = ProposalRequest(
            scenario=sc,
            estimate=ctx.estimate,
            observer_state=np.asarray(ctx.observer_state, float),
            observations=tuple(ctx.observations),
            node=np.asarray(node, float),
            t0_s=ctx.t0_s,
            k=int(k),
            horizon_steps=int(horizon_steps),
            strategy=strategy,
            memory=memory,
            round_index=int(round_index),
            # A different seed per call so repeated expansions of similar nodes can differ.
            seed=int(ctx.seed) * 1000 + self._acc["calls"],
            previous=None if previous is None else np.asarray(previous, float),
            final_n=int(final_n),
            final_given=int(final_given),
        )
        prop = self.proposer.propose(req)
        u: Usage = prop.usage
        self._acc["calls"] += 1
        self._acc["tokens"] += int(u.tokens)
        self._acc["latency"] += float(u.latency_s)
        if prop.rationale:
            self._acc["rationale"] = prop.rationale
        return prop

    def calls_left(self, sc: Any) -> int:
        return self.max_calls(sc) - self._acc["calls"]

    @staticmethod
    def max_calls(sc: Any) -> int:
        return int(sc.spec.evaluation.max_calls)

    @staticmethod
    def initial_state(ctx: UpdateContext) -> np.ndarray:
        """The root node ``(1, 4)``: the estimate."""
        return np.asarray(ctx.estimate.state, float).reshape(1, 4)


def extend(prefix: np.ndarray, children: np.ndarray, steps: int) -> np.ndarray:
    """Append continuations to one prefix: ``prefix (T0, 4)``, ``children (K, steps + 1, 4)`` whose
    first row is the prefix's last → ``(K, T0 + steps, 4)`` (``K = 0`` allowed)."""
    children = np.asarray(children, float)
    if children.size == 0:
        return np.empty((0, len(prefix) + steps, 4))
    head = np.broadcast_to(prefix[None], (len(children), *prefix.shape))
    return np.concatenate([head, children[:, 1 : steps + 1]], axis=1)


def controls_of(traj: np.ndarray, dt_s: float) -> np.ndarray:
    """The arc model's inverse on states: ``(B, T, 4)`` → ``(B, T - 1, 2)`` [accel m/s², curvature 1/m].

    :func:`trace_forecast.kinematics.invert` under its historical name here (used to re-root a
    trajectory at a new start state with the same manoeuvre).
    """
    return invert(traj, dt_s)
