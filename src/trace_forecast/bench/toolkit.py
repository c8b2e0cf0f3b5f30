"""The stages an episode run composes, gathered in one injectable object.

The runner never imports a stage directly: it asks a :class:`Toolkit`. The default one resolves the
real modules lazily (so ``import trace_forecast.bench`` stays light); tests hand in fakes. A toolkit is
named by a ``"module:attribute"`` string when it must cross a process boundary (process pool, Ray):
each worker resolves the name itself instead of unpickling closures.
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import import_module
from typing import Any

DEFAULT_TOOLKIT = "trace_forecast.bench.toolkit:default_toolkit"


@dataclass(frozen=True)
class Toolkit:
    """Factories of every stage the runner needs.

    Attributes:
        make_scenario: ``name -> Scenario``.
        world_model: ``scenario -> world`` with ``check(batch, t0_s, observations=None) -> Verdict``.
        make_episode: ``(scenario, seed) -> Episode``.
        ground_truth: ``(scenario, estimate, cache_dir) -> GroundTruth`` (``.trajectories``,
            ``.epsilon_m``, ``.seconds``).
        make_proposer: ``(spec, base_url, seed) -> Proposer``; given ``context=`` (a
            :class:`~.context.RunContext`) too where the run's context sets proposer options.
        load_critic: ``() -> Critic`` (raises MissingExtra without torch).
        metrics: a module-like object with ``coverage``, ``oracle_curve``, ``first_cover_index``,
            ``hit``, ``min_ade_fde`` (evaluate.metrics).
        render_scene: the figure renderer (``viz.render.render_scene``) or None.
        render_grid: the printable grid of scenes (``viz.render.render_grid``, Fig. 4) or None.
    """

    make_scenario: Any
    world_model: Any
    make_episode: Any
    ground_truth: Any
    make_proposer: Any
    load_critic: Any
    metrics: Any
    render_scene: Any = None
    render_grid: Any = None


def _world_model(sc: Any) -> Any:
    from ..world.model import WorldModel

    return WorldModel(sc)


def _make_episode(sc: Any, seed: int) -> Any:
    from ..sim.episode import make_episode

    return make_episode(sc, seed)


def _ground_truth(sc: Any, estimate: Any, cache_dir: Any = None) -> Any:
    from ..evaluate.groundtruth import ground_truth

    # Without a cache_dir nothing is cached: one Γ* entry can be ~10² MB, and the bench keeps Γ*
    # in memory for the methods of its (task, run) instead.
    if cache_dir is None:
        return ground_truth(sc, estimate, use_cache=False)
    return ground_truth(sc, estimate, cache_dir=cache_dir)


def _make_proposer(
    spec: str, base_url: str | None = None, seed: int = 0, context: Any = None
) -> Any:
    from ..propose.registry import make_proposer

    kw: dict[str, Any] = {"seed": seed, "context": context}
    if base_url:
        kw["base_url"] = base_url
    return make_proposer(spec, **kw)


def _load_critic() -> Any:
    from ..errors import require

    torch = require("torch", "critic", "the TRACE counterfactual critic")
    # The critic is a small network called on batches of ~10²: intra-op threads only add
    # synchronisation, and on a busy machine they thrash (measured on the 2-core dev box with one
    # other job: TRACE's own time per update 1.4-2.1 s with torch's default threads, 77-83 ms with
    # one). Bench workers are separate processes, so one thread each is also the right share.
    torch.set_num_threads(1)
    from ..critic import load_critic

    return load_critic()


def _render_scene(*args: Any, **kw: Any) -> bytes:
    from ..viz.render import render_scene

    return render_scene(*args, **kw)


def _render_grid(*args: Any, **kw: Any) -> bytes:
    from ..viz.render import render_grid

    return render_grid(*args, **kw)


class _LazyMetrics:
    def __getattr__(self, name: str) -> Any:
        return getattr(import_module("trace_forecast.evaluate.metrics"), name)


def default_toolkit() -> Toolkit:
    """The real stages, imported on first use."""
    from ..scenario.registry import make_scenario

    return Toolkit(
        make_scenario=make_scenario,
        world_model=_world_model,
        make_episode=_make_episode,
        ground_truth=_ground_truth,
        make_proposer=_make_proposer,
        load_critic=_load_critic,
        metrics=_LazyMetrics(),
        render_scene=_render_scene,
        render_grid=_render_grid,
    )


_RESOLVED: dict[str, Toolkit] = {}


def resolve_toolkit(name: str | Toolkit | None) -> Toolkit:
    """A toolkit object, or the ``"module:attribute"`` factory (called once per process) naming one."""
    if isinstance(name, Toolkit):
        return name
    name = name or DEFAULT_TOOLKIT
    if name not in _RESOLVED:
        mod, attr = name.split(":")
        obj = getattr(import_module(mod), attr)
        _RESOLVED[name] = obj() if callable(obj) and not isinstance(obj, Toolkit) else obj
    return _RESOLVED[name]
