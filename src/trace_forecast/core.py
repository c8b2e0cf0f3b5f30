"""The core contracts, in one place: read this module first.

Shapes and units used everywhere:

* a trajectory batch is a float array ``(B, T, 4)``: ``x [m], y [m], heading [rad], speed [m/s]``
  on a fixed time grid ``t0_s + k * dt_s``; positions in the scenario's map frame (x east, y north,
  heading counter-clockwise from +x);
* a state is ``(4,)`` in the same layout.

The stages of the data flow meet only through the types below: a :class:`Proposer` (a VLM backend
or the offline proposer) answers a :class:`ProposalRequest` with a :class:`Proposal`; a
:class:`Critic` turns parents into counterfactuals; the world model returns a :class:`Verdict`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

# Reason codes the world model emits; they are also what the feedback loop tells the generator.
REASONS: dict[str, str] = {
    "kin.speed": "speed above the maximum (or below the minimum)",
    "kin.accel": "acceleration or deceleration above the limit",
    "kin.curvature": "turn tighter than the minimum turning radius",
    "kin.yaw_rate": "turning faster than the maximum yaw rate",
    "kin.heading": "heading not along the direction of motion (sideways or reversing)",
    "map.collision": "footprint touches an obstacle",
    "map.offroad": "footprint leaves the navigable region",
    "map.restricted": "footprint enters a restricted zone",
    "road.wrong_way": "driving against the travel direction of the lane",
    "road.oncoming_lane": "in the oncoming lane longer than an overtaking manoeuvre allows",
    "colreg.r9": "narrow channel: not keeping to the starboard side",
    "colreg.r13": "overtaking: not keeping out of the way of the vessel being overtaken",
    "colreg.r14": "head-on: not altering course to starboard / not passing port to port",
    "colreg.r15": "crossing, give-way: crossing ahead of the stand-on vessel",
    "colreg.r17": "crossing, stand-on: altering course to port for a vessel on the port side",
    "sep.observer": "closer to the observer than the minimum separation",
    "sep.agent": "footprint touches another recorded vehicle's footprint (recorded traffic)",
    "obs.inconsistent": "contradicts an observation (outside its gate)",
    "parse.invalid": "the generator's output could not be used (non-finite, off-map, malformed)",
    # Counted in Proposal.dropped, never in a Verdict: why a generator's answer yielded fewer trajectories.
    "parse.malformed": "the answer held no usable JSON trajectory list",
    "parse.truncated": "the answer was cut off; trajectories after the cut were lost",
    "parse.nonfinite": "a trajectory had non-finite waypoints",
    "parse.offmap": "a trajectory left the map's bounds",
    "parse.extra": "more trajectories than asked; the surplus was dropped",
    "backend.timeout": "the generator did not answer in time (after retries)",
    "backend.connection": "the generator could not be reached (after retries)",
    "backend.status": "the generator's server answered with an error status (after retries)",
    "parse.empty": "the generator answered with nothing (empty, null or blank); a failed call",
    "backend.invalid": "the generator's server sent something that is not an API response",
}


@dataclass(frozen=True)
class Verdict:
    """The world model's judgement of a batch of B trajectories.

    Attributes:
        feasible: ``(B,)`` bool, True where every step satisfies F.
        first_violation_step: ``(B,)`` int, the first waypoint index at which any check fails, -1
            where feasible.
        reasons: B lists of reason codes (keys of :data:`REASONS`), empty where feasible.
    """

    feasible: np.ndarray
    first_violation_step: np.ndarray
    reasons: list[list[str]]

    def __len__(self) -> int:
        return len(self.feasible)

    def to_json(self) -> list[dict[str, Any]]:
        return [
            {"feasible": bool(f), "reasons": list(r), "first_violation_step": int(s)}
            for f, r, s in zip(self.feasible, self.reasons, self.first_violation_step, strict=True)
        ]


@dataclass(frozen=True)
class Observation:
    """One sparse measurement Ω(t) of the target: a noisy position at time ``t_s``."""

    t_s: float
    xy: tuple[float, float]  # [m]
    sigma_m: float  # position noise std [m]


@dataclass(frozen=True)
class StateEstimate:
    """The target's approximate state ŝ(t) derived from the observations up to ``t_s``.

    ``state`` is [x m, y m, heading rad, speed m/s]; the sigmas are 1-std uncertainties.
    """

    t_s: float
    state: np.ndarray
    position_sigma_m: float
    heading_sigma_rad: float
    speed_sigma_mps: float


@dataclass(frozen=True)
class Usage:
    """What producing a proposal cost."""

    calls: int = 0
    input_tokens: int = 0
    output_tokens: int = 0
    latency_s: float = 0.0
    cost_usd: float = 0.0
    cache_hits: int = 0

    @property
    def tokens(self) -> int:
        return self.input_tokens + self.output_tokens

    def __add__(self, o: Usage) -> Usage:
        return Usage(
            self.calls + o.calls,
            self.input_tokens + o.input_tokens,
            self.output_tokens + o.output_tokens,
            self.latency_s + o.latency_s,
            self.cost_usd + o.cost_usd,
            self.cache_hits + o.cache_hits,
        )


@dataclass(frozen=True, eq=False)
class FeedbackExample:
    """One example in the feedback memory, shown to the generator in the next round.

    ``kind``: ``feasible`` (accepted hypothesis), ``rejected`` (implausible, with ``reasons``), or
    ``edge_case`` (a counterfactual the critic found and the world model accepted, which the
    generator had missed).

    Compared by identity (``eq=False``): a generated ``==`` would compare the trajectory arrays
    elementwise and raise on truth-testing; use :meth:`same_content` to compare contents.
    """

    kind: str
    trajectory: np.ndarray  # (T, 4)
    reasons: tuple[str, ...] = ()
    note: str = ""

    def same_content(self, other: FeedbackExample) -> bool:
        """True when both have the same kind, reasons, note and trajectory (shape and values)."""
        a, b = np.asarray(self.trajectory), np.asarray(other.trajectory)
        return (
            (self.kind, tuple(self.reasons), self.note)
            == (other.kind, tuple(other.reasons), other.note)
            and a.shape == b.shape
            and bool(np.array_equal(a, b))
        )


@dataclass
class FeedbackMemory:
    """Examples accumulated across rounds and updates; bounded so a prompt stays small."""

    examples: list[FeedbackExample] = field(default_factory=list)
    max_per_kind: int = 8

    def add(self, ex: FeedbackExample) -> None:
        """Append ``ex``; past ``max_per_kind`` examples of its kind the oldest of them goes."""
        self.examples.append(ex)
        same = [i for i, e in enumerate(self.examples) if e.kind == ex.kind]
        if len(same) > self.max_per_kind:
            del self.examples[same[0]]  # by position: never by ``==`` on examples

    def of_kind(self, kind: str) -> list[FeedbackExample]:
        return [e for e in self.examples if e.kind == kind]


@dataclass(frozen=True)
class ProposalRequest:
    """What the generator is asked: continue ``node`` with ``k`` segments of ``horizon_steps`` steps.

    Attributes:
        scenario: the :class:`~trace_forecast.scenario.scenario.Scenario` (map, rules, limits).
        estimate: the target's estimated state at ``t0_s`` with its uncertainty.
        observer_state: the observer's state at ``t0_s``; its plan is in ``scenario.observer``.
        observations: the observation history Ω up to now.
        node: ``(T0, 4)`` the partial trajectory to expand (its last row is where to continue from;
            a single row means "start from the estimate").
        t0_s: time of ``node[0]`` [s]; waypoints follow on ``scenario.dt_s``.
        k: how many continuations.
        horizon_steps: how many dt steps each continuation has.
        strategy: ``cot`` | ``giot`` | ``tot`` | ``trace`` (selects the prompt).
        memory: the feedback memory (may be empty).
        round_index: which round/iteration of the strategy this is (0-based).
        seed: for backends that sample.
        previous: ``(K, horizon_steps + 1, 4)`` the strategy's previous answer that this call
            continues (GIoT: the last iteration's trajectories, or the part of the final set
            already given), or None. Shown to the generator by the prompts that use it (GIoT);
            proposers may ignore it (the offline proposer does).
        final_n: the size N of the final set this call delivers part of (GIoT's concluding
            calls); 0 for a call that does not conclude (GIoT's guided iterations, every other
            strategy).
        final_given: how many of the final set earlier calls gave already; where it is > 0,
            ``previous`` holds exactly them and this call is asked for the next ``k``.
    """

    scenario: Any
    estimate: StateEstimate
    observer_state: np.ndarray
    observations: tuple[Observation, ...]
    node: np.ndarray
    t0_s: float
    k: int
    horizon_steps: int
    strategy: str = "tot"
    memory: FeedbackMemory | None = None
    round_index: int = 0
    seed: int = 0
    previous: np.ndarray | None = None
    final_n: int = 0
    final_given: int = 0


@dataclass(frozen=True)
class Proposal:
    """The generator's answer.

    Attributes:
        trajectories: ``(K, horizon_steps + 1, 4)``: each starts at ``node[-1]`` and continues it;
            K may be smaller than asked (unparseable ones are dropped and counted).
        rationale: the generator's reasoning text.
        usage: calls, tokens, latency.
        proposer: name of the proposer, e.g. ``offline`` or ``openai:gpt-4o``.
        dropped: reason code → how many proposed trajectories were unusable.
        controls: ``(K, horizon_steps, 2)`` [acceleration m/s², curvature 1/m] per step, the
            controls of :attr:`trajectories` under the one kinematic model
            (:mod:`trace_forecast.kinematics`, ``invert``); rolled out from
            ``trajectories[:, 0]`` under limits they respect they reproduce the trajectories (an
            infeasible proposal's exceed the limits, which ``rollout`` would clip). Filled by the offline proposer and the VLM parse path
            (by inversion of the followed sketch); None (another proposer) means "invert on
            demand": :meth:`controls_or_inverted`.
    """

    trajectories: np.ndarray
    rationale: str
    usage: Usage
    proposer: str
    dropped: dict[str, int] = field(default_factory=dict)
    controls: np.ndarray | None = None

    def controls_or_inverted(self, dt_s: float) -> np.ndarray:
        """``(K, horizon_steps, 2)`` [acceleration m/s², curvature 1/m]: :attr:`controls`, or
        where a proposer left it None the inversion of :attr:`trajectories`
        (:func:`trace_forecast.kinematics.invert`, the same values a filled field holds)."""
        if self.controls is not None:
            return self.controls
        from .kinematics import invert

        t = np.asarray(self.trajectories, float)
        return invert(t, dt_s) if t.ndim == 3 else np.empty((0, 0, 2))


@runtime_checkable
class Proposer(Protocol):
    """The generator slot: VLM backends and the offline proposer implement this."""

    name: str

    def propose(self, request: ProposalRequest) -> Proposal:
        """Answer one request. Must not raise on a bad model answer: drop and count instead."""
        ...


@runtime_checkable
class Critic(Protocol):
    """The counterfactual critic N_φ: parents in, K counterfactuals per parent out."""

    def counterfactuals(
        self, scenario: Any, parents: np.ndarray, t0_s: float, observations: tuple[Observation, ...]
    ) -> np.ndarray:
        """``parents (B, T, 4)`` → ``(B, K, T, 4)`` counterfactuals Ξ* = Ξ + δ (unfiltered)."""
        ...


def as_batch(traj: np.ndarray) -> np.ndarray:
    """Validate a trajectory batch ``(B, T, 4)`` of finite floats and return it as float64."""
    a = np.asarray(traj, dtype=float)
    if a.ndim == 2:
        a = a[None]
    if a.ndim != 3 or a.shape[2] != 4 or a.shape[1] < 2:
        from .errors import TrajectoryError

        raise TrajectoryError(
            f"a trajectory batch must be (B, T>=2, 4) [x, y, heading, speed], got shape {a.shape}"
        )
    return a
