"""Multi-agent separation on recorded traffic: footprints (oriented rectangles) checked against shapely."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pytest
import shapely

from trace_forecast.scenario.commonroad import load_commonroad
from trace_forecast.scenario.scenario import footprint_corners
from trace_forecast.world.agents import agent_arrays, agent_bits
from trace_forecast.world.kernels import CODES
from trace_forecast.world.model import WorldModel
from trace_forecast.world.traffic import recorded_world_config

US101 = Path(__file__).parent / "data" / "commonroad" / "USA_US101-4_1_T-1.xml"
AGENT = 1 << CODES.index("sep.agent")
OBSERVER = 1 << CODES.index("sep.observer")

logging.getLogger("trace_forecast.scenario.commonroad").setLevel(logging.ERROR)


@pytest.fixture(scope="module")
def sc():
    return load_commonroad(US101, target_id=427, observer_id=442)


def _random_batch(sc, t0_s: float, B: int, T: int, seed: int) -> np.ndarray:
    """Trajectories scattered around the agents present at t0_s (many near-contacts)."""
    rng = np.random.default_rng(seed)
    st, _, _, _ = agent_arrays(sc, t0_s, T)
    centres = st[:, 0, :2][np.isfinite(st[:, 0, 0])]
    base = centres[rng.integers(len(centres), size=B)] + rng.normal(0, 3.0, (B, 2))
    h = rng.uniform(-np.pi, np.pi, B)
    k = np.arange(T)
    traj = np.empty((B, T, 4))
    traj[:, :, 0] = base[:, :1] + 0.3 * k * np.cos(h)[:, None]
    traj[:, :, 1] = base[:, 1:] + 0.3 * k * np.sin(h)[:, None]
    traj[:, :, 2] = h[:, None]
    traj[:, :, 3] = 3.0
    return traj


def _shapely_contacts(sc, traj, t0_s, shrink_m: float):
    """Per trajectory: the first waypoint at which its footprint intersects an agent's (each
    rectangle shrunk by ``shrink_m`` on every side first), and which kind of agent."""
    B, T = traj.shape[:2]
    st, hl, hw, codes = agent_arrays(sc, t0_s, T)
    L, W = sc.footprint
    bits = np.zeros(B, dtype=np.int64)
    first = np.full(B, T)
    for b in range(B):
        for k in range(T):
            me = shapely.Polygon(footprint_corners(traj[b, k], L - 2 * shrink_m, W - 2 * shrink_m))
            for a in range(len(st)):
                if not np.isfinite(st[a, k, 0]):
                    continue
                other = shapely.Polygon(
                    footprint_corners(st[a, k], 2 * hl[a] - 2 * shrink_m, 2 * hw[a] - 2 * shrink_m)
                )
                if me.intersects(other):
                    bits[b] |= codes[a]
                    first[b] = min(first[b], k)
    return bits, first


def test_separation_matches_shapely_exactly_without_margin(sc):
    t0 = 3.0
    traj = _random_batch(sc, t0, 300, 6, seed=1)
    L, W = sc.footprint
    bits, first = agent_bits(sc, traj, t0, L / 2, W / 2, 0.0, np.full(300, 6))
    ref_bits, ref_first = _shapely_contacts(sc, traj, t0, 0.0)
    assert 30 < (ref_bits != 0).sum() < 270  # both outcomes are well represented
    assert (ref_bits & OBSERVER).any()  # the observer (a recorded vehicle) is among them
    np.testing.assert_array_equal(bits, ref_bits)
    np.testing.assert_array_equal(first, ref_first)


def test_overlap_tolerance_is_bounded_by_shapely(sc):
    # With a tolerated overlap d: disjoint footprints never count, footprints that still
    # intersect after shrinking both by d always do.
    t0, d = 5.0, 0.25
    traj = _random_batch(sc, t0, 300, 4, seed=2)
    L, W = sc.footprint
    bits, _ = agent_bits(sc, traj, t0, L / 2, W / 2, -d, np.full(300, 4))
    touching, _ = _shapely_contacts(sc, traj, t0, 0.0)
    deep, _ = _shapely_contacts(sc, traj, t0, d)
    assert (bits & ~touching).sum() == 0
    assert (deep & ~bits).sum() == 0
    assert (touching != deep).any()  # the band between the two exists in this sample


def test_world_model_flags_agents_and_spares_close_real_neighbours(sc):
    wm = WorldModel(sc, recorded_world_config())
    rec = sc.recording
    t0 = 2.0
    k0 = round(t0 / rec.dt_s)
    near = [v for v in rec.vehicles if v.id not in (427, 442) and v.t0_step <= k0 <= v.last_step]
    v = near[0]
    s = v.states[k0 - v.t0_step]
    on_top = np.array([s, s])[None]  # sitting on a recorded vehicle for two waypoints
    on_top[0, 1, :2] += 0.3 * np.array([np.cos(s[2]), np.sin(s[2])])
    on_top[0, :, 3] = 3.0
    verdict = wm.check(on_top, t0_s=t0)
    assert "sep.agent" in verdict.reasons[0] and verdict.first_violation_step[0] == 0
    # The real target's own recorded track, beside and behind other cars, is accepted.
    tgt = rec.vehicle(427)
    ok = wm.check(tgt.states[None], t0_s=tgt.t0_step * rec.dt_s)
    assert ok.feasible[0], ok.reasons
    # ... though centres come closer than a 5 m circle would allow.
    st, _, _, _ = agent_arrays(sc, tgt.t0_step * rec.dt_s, tgt.n_steps)
    gaps = np.hypot(*(st[:, :, :2] - tgt.states[None, :, :2]).transpose(2, 0, 1))
    assert np.nanmin(gaps) < 5.0
    # The fast path gives the same verdicts and first steps as the full check.
    batch = _random_batch(sc, t0, 200, 6, seed=3)
    full = wm.check(batch, t0_s=t0)
    m, f = wm.feasible_mask(batch, t0_s=t0)
    assert any("sep.agent" in r for r in full.reasons)
    np.testing.assert_array_equal(m, full.feasible)
    np.testing.assert_array_equal(f, full.first_violation_step)
