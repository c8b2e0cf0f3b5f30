"""trace-forecast: forecast what a robot we do not control may do next (TRACE, tree-of-thought
reasoning and counterfactual exploration).

Public API::

    from trace_forecast import make_scenario, WorldModel
    sc = make_scenario("T3")
    v = WorldModel(sc).check(batch, t0_s=0.0)
"""

from __future__ import annotations

from ._lazy import lazy_getattr

__version__ = "0.1.0"

# name -> "module:attribute"; resolved on first use so `import trace_forecast` stays light.
_LAZY = {
    "make_scenario": "trace_forecast.scenario.registry:make_scenario",
    "list_scenarios": "trace_forecast.scenario.registry:list_scenarios",
    "Scenario": "trace_forecast.scenario.scenario:Scenario",
    "WorldModel": "trace_forecast.world.model:WorldModel",
    "Verdict": "trace_forecast.core:Verdict",
    "rollout": "trace_forecast.kinematics:rollout",
    "make_episode": "trace_forecast.sim.episode:make_episode",
    "ground_truth": "trace_forecast.evaluate.groundtruth:ground_truth",
    "coverage": "trace_forecast.evaluate.metrics:coverage",
    "make_proposer": "trace_forecast.propose.registry:make_proposer",
    "judge_traffic": "trace_forecast.world.traffic:judge_traffic",
    "load_commonroad": "trace_forecast.scenario.commonroad:load_commonroad",
    "export_commonroad": "trace_forecast.export.commonroad:export_commonroad",
}

__all__ = sorted(_LAZY)


__getattr__ = lazy_getattr(__name__, _LAZY, globals())


def __dir__() -> list[str]:
    return sorted(list(globals()) + __all__)
