"""The offline proposer's prior as versioned data (offline/prior-v1.yaml), its encounter reading
with explicit tolerances, and the controls its proposals carry."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import yaml

from trace_forecast import make_scenario
from trace_forecast.cli.propose_cmds import build_request
from trace_forecast.errors import ParseError
from trace_forecast.kinematics import invert, rollout
from trace_forecast.propose.backends import offline
from trace_forecast.propose.backends.offline.encounter import classify_encounter
from trace_forecast.propose.backends.offline.prior import (
    PRIOR,
    EncounterTolerances,
    load_prior,
    parse_prior,
)
from trace_forecast.propose.registry import make_proposer
from trace_forecast.sim.episode import make_episode
from trace_forecast.world.model import WorldModel

PRIOR_FILE = Path(offline.__file__).parent / "prior-v1.yaml"


def _raw() -> dict:
    return yaml.safe_load(PRIOR_FILE.read_text())


def test_the_shipped_prior_loads_and_is_the_one_in_use():
    p = load_prior("1")
    assert p is PRIOR and p.version == "1"
    assert offline.POOL_SIZE == p.pool.size
    assert offline.KERNEL_FRACTION == p.feedback.kernel_fraction
    assert p.encounter == EncounterTolerances(
        head_on_bearing_deg=20.0, reciprocal_deg=20.0, give_way_bearing_deg=112.5
    )


def test_family_weights_keep_the_families_order():
    from trace_forecast.propose.manoeuvres import FAMILIES

    # The draw order of the families is the prior's key order: it must be FAMILIES' order.
    assert list(PRIOR.families.base.model_dump()) == [f for f in FAMILIES if f != "imitate"]


@pytest.mark.parametrize(
    "edit, where",
    [
        (lambda r: r["pool"].update(sizes=3), "pool.sizes"),  # misspelt key
        (lambda r: r["feedback"].pop("edge_gain"), "feedback.edge_gain"),  # missing key
        (lambda r: r["sampling"].update(t_on=[0.0]), "sampling.t_on"),  # a range needs 2
        (lambda r: r["scene"].update(join_m="near"), "scene.join_m"),  # not a number
    ],
)
def test_a_bad_prior_is_a_clear_error_naming_the_key(edit, where):
    raw = _raw()
    edit(raw)
    with pytest.raises(ParseError, match=where.replace(".", r"\.")):
        parse_prior(yaml.safe_dump(raw), "test-prior.yaml")


def test_unknown_version_is_a_clear_error():
    with pytest.raises(ParseError, match="no offline prior version"):
        load_prior("999")


def test_every_number_of_the_file_is_read():
    """No number in the file is decoration: the model has exactly the file's keys."""

    def keys(d, prefix=""):
        for k, v in d.items():
            if isinstance(v, dict):
                yield from keys(v, f"{prefix}{k}.")
            else:
                yield f"{prefix}{k}"

    assert set(keys(_raw())) == set(keys(PRIOR.model_dump()))


def _at(bearing_deg: float, course_deg: float, rng_m: float = 100.0) -> np.ndarray:
    b = math.radians(bearing_deg)
    return np.array([rng_m * math.cos(b), rng_m * math.sin(b), math.radians(course_deg), 5.0])


def test_encounter_uses_the_tolerances_it_is_given():
    target = np.array([0.0, 0.0, 0.0, 5.0])  # heading east
    tol = PRIOR.encounter
    # Observer dead ahead on the reciprocal course: head-on.
    assert classify_encounter(target, _at(0.0, 180.0), tol).head_on
    # 19° off the bow: still head-on at 20°, not at 10°.
    assert classify_encounter(target, _at(19.0, 180.0), tol).head_on
    assert not classify_encounter(target, _at(21.0, 180.0), tol).head_on
    narrow = EncounterTolerances(
        head_on_bearing_deg=10.0, reciprocal_deg=20.0, give_way_bearing_deg=112.5
    )
    assert not classify_encounter(target, _at(19.0, 180.0), narrow).head_on
    # Not reciprocal (crossing course): not head-on even dead ahead.
    assert not classify_encounter(target, _at(0.0, 90.0), tol).head_on
    # Give way: observer to starboard (negative bearing) forward of 112.5° ...
    e = classify_encounter(target, _at(-60.0, 90.0), tol)
    assert e.give_way and not e.head_on
    assert e.bearing_rad == pytest.approx(math.radians(-60.0))
    assert e.range_m == pytest.approx(100.0)
    # ... not abaft it, and never to port.
    assert not classify_encounter(target, _at(-120.0, 90.0), tol).give_way
    assert not classify_encounter(target, _at(60.0, 270.0), tol).give_way
    wide = EncounterTolerances(
        head_on_bearing_deg=20.0, reciprocal_deg=20.0, give_way_bearing_deg=130.0
    )
    assert classify_encounter(target, _at(-120.0, 90.0), wide).give_way


@pytest.mark.parametrize("task, strategy", [("T2", "tot"), ("T4", "trace"), ("T5", "cot")])
def test_proposals_carry_the_controls_of_their_states(task, strategy):
    sc = make_scenario(task)
    req = build_request(sc, make_episode(sc, 0), 1, k=6, strategy=strategy)
    p = make_proposer("offline", seed=0).propose(req)
    K, T1, _ = p.trajectories.shape
    assert p.controls is not None and p.controls.shape == (K, T1 - 1, 2)
    assert p.controls.tobytes() == invert(p.trajectories, sc.dt_s).tobytes()
    assert p.controls_or_inverted(sc.dt_s) is p.controls
    # Feasible ones respect the limits, so rolling their controls out reproduces them.
    ok = WorldModel(sc).check(p.trajectories, t0_s=req.t0_s).feasible
    assert ok.any()
    again = rollout(p.trajectories[ok, 0], p.controls[ok], sc.dt_s, sc.limits)
    np.testing.assert_allclose(again[..., :2], p.trajectories[ok, :, :2], atol=1e-6)


def test_a_proposal_without_controls_inverts_on_demand():
    from trace_forecast.core import Proposal, Usage

    sc = make_scenario("T2")
    req = build_request(sc, make_episode(sc, 0), 0, k=3)
    p = make_proposer("offline", seed=0).propose(req)
    bare = replace(p, controls=None)
    assert bare.controls_or_inverted(sc.dt_s).tobytes() == p.controls.tobytes()
    empty = Proposal(np.zeros((0, 5, 4)), "", Usage(), "x")
    assert empty.controls_or_inverted(0.5).shape == (0, 4, 2)


def test_parsed_vlm_answers_carry_controls():
    from trace_forecast.propose.parse import parse_for_request

    sc = make_scenario("T2")
    req = build_request(sc, make_episode(sc, 0), 0, k=2, strategy="tot")
    x, y, h, v = req.node[-1]
    step = float(v) * sc.dt_s
    pts = [
        [float(x) + step * i * math.cos(h), float(y) + step * i * math.sin(h)]
        for i in range(req.horizon_steps + 1)
    ]
    answer = {"rationale": "straight", "trajectories": [{"label": "keep", "waypoints": pts}]}
    text = json.dumps(answer)
    parsed = parse_for_request(text, req)
    assert parsed.trajectories.shape[0] == 1
    assert parsed.controls.tobytes() == invert(parsed.trajectories, sc.dt_s).tobytes()
    none = parse_for_request("no json here", req)
    assert none.controls.shape == (0, req.horizon_steps, 2)
