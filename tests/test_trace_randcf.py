"""trace-randcf: the critic slot filled by random control perturbations of the critic's size."""

from __future__ import annotations

import numpy as np
import pytest

from trace_forecast.critic import randcf
from trace_forecast.critic.randcf import (
    RandomCounterfactuals,
    calibrate_sigma,
    displacement_m,
    sigma_for,
)
from trace_forecast.reasoning import make_strategy
from trace_forecast.reasoning.registry import ALL_METHODS, GENERATOR_METHODS
from trace_forecast.scenario.registry import make_scenario
from trace_forecast.sim.kinematics import rollout


@pytest.fixture(scope="module")
def sc():
    return make_scenario("T2")


def _parents(sc, n=6):
    from trace_forecast.sim.episode import make_episode

    rng = np.random.default_rng(0)
    start = np.repeat(np.asarray(make_episode(sc, 0).estimate(0).state, float)[None], n, 0)
    u = np.zeros((n, sc.n_steps, 2))
    u[..., 1] = rng.uniform(-0.1, 0.1, (n, 1)) * sc.limits.max_curvature_1pm
    return rollout(start, u, sc.dt_s, sc.limits)


def test_registered_beside_trace():
    assert "trace-randcf" in ALL_METHODS and "trace-randcf" in GENERATOR_METHODS


def test_samples_start_at_the_parent_and_are_deterministic(sc):
    p = _parents(sc)
    slot = RandomCounterfactuals(k=8)
    cf = slot.counterfactuals(sc, p, 0.0, (), draws=2)
    assert cf.shape == (len(p), 16, p.shape[1], 4)
    np.testing.assert_allclose(cf[:, :, 0], np.repeat(p[:, None, 0], 16, axis=1))
    np.testing.assert_array_equal(cf, slot.counterfactuals(sc, p, 0.0, (), draws=2))
    assert not np.allclose(cf, slot.counterfactuals(sc, p, 1.0, (), draws=2))  # other call


def test_size_grows_with_sigma_and_uses_the_rule(sc):
    p = _parents(sc)
    small = displacement_m(p, RandomCounterfactuals(8, sigma=0.05).counterfactuals(sc, p, 0.0))
    big = displacement_m(p, RandomCounterfactuals(8, sigma=0.5).counterfactuals(sc, p, 0.0))
    assert big.mean() > 2 * small.mean()
    assert sigma_for(sc) == randcf.SIGMA_BY_FAMILY["T2"]
    rule = RandomCounterfactuals(8).counterfactuals(sc, p, 0.0)
    fixed = RandomCounterfactuals(8, sigma=randcf.SIGMA_BY_FAMILY["T2"]).counterfactuals(sc, p, 0.0)
    np.testing.assert_array_equal(rule, fixed)


class _SizedCritic:
    """A stand-in critic whose samples are random perturbations at a known σ (other draws)."""

    k = 8

    def __init__(self, sigma):
        self.slot = RandomCounterfactuals(self.k, sigma=sigma)

    def counterfactuals(self, scenario, parents, t0_s, observations=()):
        return self.slot.counterfactuals(scenario, parents, t0_s + 123.0, observations)


def test_calibration_matches_the_critics_mean_displacement():
    # The rule: σ such that the random mean |δ| equals the critic's on the same parents. A
    # critic that is itself a random perturbation at σ0 must get σ ≈ σ0 back.
    res = calibrate_sigma(_SizedCritic(0.2), tasks=("T2",), episodes=1, updates=(0,))["T2"]
    assert res["random_mean_delta_m"] == pytest.approx(res["critic_mean_delta_m"], rel=1e-3)
    assert res["sigma"] == pytest.approx(0.2, rel=0.15)


def test_trace_randcf_uses_the_random_slot_only(sc):
    from test_reasoning_fakes import FakeProposer, FakeWorld

    s = make_strategy("trace-randcf", world=FakeWorld(sc), proposer=FakeProposer())
    assert s.name == "trace-randcf"
    assert isinstance(s.critic, RandomCounterfactuals) and s.companion is None
    t = make_strategy("trace", world=FakeWorld(sc), proposer=FakeProposer(), critic=object())
    assert isinstance(t.companion, RandomCounterfactuals)  # trace: the critic plus the same slot
