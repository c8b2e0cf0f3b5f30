"""World model on the built-in tasks: the simulated truth is always feasible."""

from __future__ import annotations

import pytest

from trace_forecast.scenario.registry import builtin_ids, make_scenario
from trace_forecast.sim import episode
from trace_forecast.world import WorldModel


@pytest.mark.parametrize("sid", builtin_ids())
def test_true_trajectories_are_feasible(sid):
    sc = make_scenario(sid)
    wm = WorldModel(sc)
    for seed in range(10):
        ep = episode.make_episode(sc, seed)
        v = wm.check(ep.target, t0_s=float(ep.times_s[0]), observations=ep.observations)
        assert v.feasible[0], (seed, ep.behaviour, v.reasons[0], v.first_violation_step[0])
        for u in range(ep.n_updates):
            k = ep.update_step(u)
            v = wm.check(
                ep.true_future(u), t0_s=float(ep.times_s[k]), observations=ep.observations_until(u)
            )
            assert v.feasible[0], (seed, u, ep.behaviour, v.reasons[0])
