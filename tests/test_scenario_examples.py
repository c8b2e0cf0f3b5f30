"""The user example in examples/: YAML + GeoJSON layers load, simulate and pass the world model."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import shapely

from trace_forecast.scenario.registry import make_scenario
from trace_forecast.sim.episode import make_episode

EXAMPLE = Path(__file__).parents[1] / "examples" / "pond-overtaking.yaml"


def test_example_layers_come_from_geojson_and_yaml():
    sc = make_scenario(EXAMPLE)
    assert sc.id == "pond-overtaking"
    # navigable only from GeoJSON; obstacles and restricted zones from both sources.
    assert sc.navigable.area > 20000
    assert len(sc.obstacles) == 2 and len(sc.restricted) == 3
    island = sc.obstacles[1]
    assert island.contains(shapely.Point(100, 95))


def test_example_episodes_are_feasible():
    from trace_forecast.world.model import WorldModel

    sc = make_scenario(EXAMPLE)
    wm = WorldModel(sc)
    for b in sc.spec.target.behaviours:
        ep = make_episode(sc, 0, behaviour=b.name)
        fut = [ep.true_future(i) for i in range(ep.n_updates)]
        for i, f in enumerate(fut):
            v = wm.check(f, t0_s=float(ep.update_times_s[i]), observations=ep.observations_until(i))
            assert v.feasible[0], (b.name, i, v.reasons)
        assert np.isfinite(ep.target).all()
