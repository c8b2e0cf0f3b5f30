"""Γ*: the lattice kernel is the kinematic model, members are feasible and start at a root,
the per-cell selection equals check-all-then-dedup, the cache returns identical arrays."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from trace_forecast import make_scenario
from trace_forecast.core import StateEstimate
from trace_forecast.evaluate.groundtruth import (
    _dedup_keys,
    _enumerate,
    _roll_segment,
    default_world,
    first_feasible_per_cell,
    gate_offsets,
    ground_truth,
    initial_roots,
    rollout_tree,
    segment_steps,
)
from trace_forecast.sim.episode import make_episode
from trace_forecast.sim.kinematics import arc_step


@pytest.fixture(scope="module")
def t4():
    sc = make_scenario("T4")
    return sc, make_episode(sc, 0).estimate(1)


@pytest.fixture(scope="module")
def t4_gt(t4):
    sc, est = t4
    return ground_truth(sc, est, use_cache=False)


def test_lattice_kernel_is_the_kinematic_model():
    # Each step of the numba kernel equals arc_step with curvature = level x the tightest legal
    # curvature at that step's mean speed (docs/protocol.md).
    sc = make_scenario("T4")
    lim = sc.limits
    rng = np.random.default_rng(0)
    n = 500
    start = np.c_[
        rng.uniform(-50, 50, (n, 2)), rng.uniform(-np.pi, np.pi, n), rng.uniform(0, 15, n)
    ]
    acc = rng.choice([-3.0, 0.0, 3.0], n)
    lev = rng.choice([-1.0, -0.5, 0.0, 0.5, 1.0], n)
    # A fixed curvature [1/m] (a lane's own curve) on some rows, as the lattice's lane controls.
    kabs = np.where(rng.random(n) < 0.3, rng.choice([-0.0382, 0.0382, 0.3], n), 0.0)
    lev = np.where(kabs != 0, 0.0, lev)
    out = _roll_segment(start, acc, lev, 6, sc.dt_s, lim, kabs)
    prev = start
    for k in range(6):
        vmean = np.maximum(0.5 * (prev[:, 3] + out[:, k, 3]), 1e-9)
        kap = lev * np.minimum(lim.max_curvature_1pm, lim.max_yaw_rate_radps / vmean) + kabs
        want = arc_step(prev, acc, kap, sc.dt_s, lim)
        np.testing.assert_allclose(out[:, k], want, atol=1e-12, rtol=0)
        prev = out[:, k]
    # Speeds stay in the limits, and a full-level turn at 10 m/s yaws at the 0.6 rad/s limit.
    assert out[..., 3].min() >= lim.min_speed_mps and out[..., 3].max() <= lim.max_speed_mps
    one = _roll_segment(np.array([[0.0, 0.0, 0.0, 10.0]]), np.zeros(1), np.ones(1), 4, 0.25, lim)
    assert one[0, -1, 2] == pytest.approx(0.6 * 1.0)


def test_segments_split_the_horizon():
    assert segment_steps(30, 5) == [6] * 5
    assert segment_steps(30, 4) == [8, 8, 7, 7]
    assert sum(segment_steps(31, 7)) == 31


def test_roots_span_the_observation_gate_clipped_to_limits(t4):
    # Headings and speeds over ± gate_sigmas · σ (the observation gate, 3 σ), not ± 1 σ.
    sc, est = t4
    lat = sc.spec.evaluation.lattice
    gate = sc.spec.observation.gate_sigmas
    r = initial_roots(sc, est, lat)
    assert len(r) == lat.heading_samples * lat.speed_samples
    np.testing.assert_allclose(r[:, :2], np.broadcast_to(est.state[:2], (len(r), 2)))
    assert r[:, 2].min() == pytest.approx(est.state[2] - gate * est.heading_sigma_rad)
    assert r[:, 2].max() == pytest.approx(est.state[2] + gate * est.heading_sigma_rad)
    assert r[:, 3].max() == pytest.approx(est.state[3] + gate * est.speed_sigma_mps)
    assert r[:, 3].min() == pytest.approx(est.state[3] - gate * est.speed_sigma_mps)
    fast = dataclasses.replace(est, state=np.r_[est.state[:3], sc.limits.max_speed_mps])
    assert initial_roots(sc, fast, lat)[:, 3].max() == sc.limits.max_speed_mps
    # Offsets place whole heading x speed blocks, position-major.
    off = np.array([[0.0, 0.0], [0.3, -0.2]])
    two = initial_roots(sc, est, lat, off)
    np.testing.assert_allclose(two[len(r) :, :2] - two[: len(r), :2], np.tile(off[1], (len(r), 1)))
    np.testing.assert_array_equal(two[len(r) :, 2:], r[:, 2:])


def test_first_feasible_per_cell_equals_check_all_then_dedup():
    rng = np.random.default_rng(3)
    for _ in range(20):
        n = int(rng.integers(1, 400))
        keys = rng.integers(0, 30, n)
        feas = rng.random(n) < rng.uniform(0.05, 0.9)
        calls = []

        def is_feasible(idx, feas=feas, calls=calls):
            calls.append(len(idx))
            return feas[idx]

        got = first_feasible_per_cell(keys, is_feasible)
        ok = np.flatnonzero(feas)
        want = np.sort([ok[keys[ok] == k][0] for k in np.unique(keys[ok])]).astype(int)
        np.testing.assert_array_equal(got, want)
        assert sum(calls) <= n  # never checks a candidate twice


def test_members_are_feasible_full_length_and_start_at_a_root(t4, t4_gt):
    sc, est = t4
    g = t4_gt
    assert len(g) > 500  # rich at the calibrated lattice (docs/protocol.md)
    assert g.trajectories.shape[1:] == (sc.n_steps + 1, 4)
    assert g.t0_s == pytest.approx(est.t_s) and g.epsilon_m == sc.spec.evaluation.epsilon_m
    v = default_world(sc).check(g.trajectories, g.t0_s)
    assert v.feasible.all()
    np.testing.assert_array_equal(g.trajectories[:, 0], g.roots[g.root_index])
    assert g.position_offset_m == (0.0, 0.0)
    # Deduplicated: no two members end in the same (x, y, heading, speed) cell.
    keys = _dedup_keys(g.trajectories[:, -1], sc.spec.evaluation.lattice)
    assert len(np.unique(keys)) == len(keys)
    assert g.level_sizes[-1] == len(g)


def test_deterministic_and_cache_hit_identical(t4, t4_gt, tmp_path):
    sc, est = t4
    again = ground_truth(sc, est, use_cache=False)
    np.testing.assert_array_equal(again.trajectories, t4_gt.trajectories)
    cold = ground_truth(sc, est, cache_dir=tmp_path)
    hot = ground_truth(sc, est, cache_dir=tmp_path)
    assert not cold.cached and hot.cached and hot.config_hash == cold.config_hash
    np.testing.assert_array_equal(hot.trajectories, cold.trajectories)
    np.testing.assert_array_equal(hot.roots, cold.roots)
    assert hot.build_seconds == cold.build_seconds and hot.level_sizes == cold.level_sizes
    # A different estimate is a different entry.
    moved = dataclasses.replace(est, state=est.state + np.r_[0.5, 0.0, 0.0, 0.0])
    assert ground_truth(sc, moved, cache_dir=tmp_path).config_hash != cold.config_hash
    # A corrupt entry is recomputed, not trusted.
    (f,) = [p for p in (tmp_path / "groundtruth").iterdir() if cold.config_hash in p.name]
    f.write_bytes(b"garbage")
    again = ground_truth(sc, est, cache_dir=tmp_path)
    assert not again.cached
    np.testing.assert_array_equal(again.trajectories, cold.trajectories)


def test_offroad_estimate_moves_to_the_nearest_consistent_position():
    # T4's southern edge of the paved shoulder is y = -6 m; a 1.8 m wide car centred at
    # y = -5.4 pokes 0.3 m off the road, so nothing from there is feasible. Γ* then starts from
    # the nearest position inside the 3-sigma observation gate that works.
    sc = make_scenario("T4")
    est = StateEstimate(
        t_s=2.0,
        state=np.array([60.0, -5.4, 0.0, 10.0]),
        position_sigma_m=0.3,
        heading_sigma_rad=0.02,
        speed_sigma_mps=0.3,
    )
    g = ground_truth(sc, est, use_cache=False)
    dx, dy = g.position_offset_m
    assert len(g) > 0 and dy > 0.29
    assert np.hypot(dx, dy) <= sc.spec.observation.gate_sigmas * 0.3 + 1e-9
    assert default_world(sc).check(g.trajectories, g.t0_s).feasible.all()
    off = gate_offsets(est, 3.0)
    assert tuple(off[0]) == (0.0, 0.0) and np.all(np.diff(np.hypot(*off.T)) >= -1e-12)


def test_custom_world_prunes_and_bypasses_the_cache(t4, tmp_path):
    sc, est = t4

    class Corridor:  # F = "stay in -2 m <= y <= 0 m" (no map, no rules)
        def feasible_mask(self, batch, t0_s):
            bad = (batch[..., 1] < -2.0) | (batch[..., 1] > 0.0)
            first = np.where(bad.any(axis=1), bad.argmax(axis=1), -1)
            return first < 0, first

    est_n = dataclasses.replace(est, state=np.r_[est.state[0], -1.0, est.state[2:]])
    g = ground_truth(sc, est_n, world=Corridor(), cache_dir=tmp_path)
    y = g.trajectories[..., 1]
    assert len(g) > 0 and (y >= -2.0).all() and (y <= 0.0).all()
    assert not (tmp_path / "groundtruth").exists()
    # The scenario's own (default) world model is the cached one.
    std = ground_truth(sc, est, world=default_world(sc), cache_dir=tmp_path)
    assert (tmp_path / "groundtruth").exists() and not std.cached
    assert ground_truth(sc, est, cache_dir=tmp_path).cached


def _entry(tmp_path, key):
    (f,) = [p for p in (tmp_path / "groundtruth").iterdir() if key in p.name]
    return f


def test_compact_cache_entry_regenerates_bit_identical_members(t4, t4_gt, tmp_path):
    sc, est = t4
    cold = ground_truth(sc, est, cache_dir=tmp_path)
    f = _entry(tmp_path, cold.config_hash)
    with np.load(f, allow_pickle=False) as z:
        assert "trajectories" not in z.files and "tree_control" in z.files
        assert z["tree_control"].dtype == np.uint8
    # A few bytes per member, not 31 x 4 float64 (992 bytes).
    assert f.stat().st_size < 16 * len(cold)
    hot = ground_truth(sc, est, cache_dir=tmp_path)
    assert hot.cached
    assert hot.trajectories.tobytes() == t4_gt.trajectories.tobytes()  # bit for bit
    assert (
        hot.trajectories.dtype == np.float64 and hot.trajectories.shape == t4_gt.trajectories.shape
    )
    np.testing.assert_array_equal(hot.root_index, t4_gt.root_index)
    assert hot.root_index.dtype == np.int64


def test_rollout_tree_is_the_enumeration_on_other_tasks():
    for sid in ("T2", "T5"):
        sc = make_scenario(sid)
        est = make_episode(sc, 1).estimate(2)
        lat = sc.spec.evaluation.lattice
        roots = initial_roots(sc, est, lat)
        leaves, ri, (parent, control), sizes = _enumerate(
            sc, roots, est.t_s, default_world(sc), lat
        )
        assert len(leaves) > 100
        again, ri2 = rollout_tree(sc, roots, sizes, parent, control, lat)
        assert again.tobytes() == leaves.tobytes()
        np.testing.assert_array_equal(ri2, ri)


def test_tampered_entry_is_recomputed_and_old_float64_entries_still_load(t4, t4_gt, tmp_path):
    sc, est = t4
    cold = ground_truth(sc, est, cache_dir=tmp_path)
    f = _entry(tmp_path, cold.config_hash)
    with np.load(f, allow_pickle=False) as z:
        data = {k: z[k] for k in z.files}
    # One control index changed: the regenerated members no longer match the fingerprint.
    bad = dict(data, tree_control=data["tree_control"].copy())
    i = len(bad["tree_control"]) - 1
    bad["tree_control"][i] = (int(bad["tree_control"][i]) + 1) % 3
    np.savez(f, **bad)
    again = ground_truth(sc, est, cache_dir=tmp_path)
    assert not again.cached and again.trajectories.tobytes() == t4_gt.trajectories.tobytes()
    # An entry in the previous format (float64 members, under the legacy name that code from
    # before compact entries reads) is still a hit.
    old = {k: v for k, v in data.items() if not k.startswith("tree_")}
    f.unlink()
    legacy = f.with_name(f.name.replace(".tree.npz", ".npz"))
    np.savez(legacy, **old, trajectories=t4_gt.trajectories, root_index=t4_gt.root_index)
    hit = ground_truth(sc, est, cache_dir=tmp_path)
    assert hit.cached and hit.trajectories.tobytes() == t4_gt.trajectories.tobytes()


def test_inexact_regeneration_falls_back_to_float64_entries(t4, t4_gt, tmp_path, monkeypatch):
    from trace_forecast.evaluate import _store

    sc, est = t4
    real = _store.rollout_tree

    def off_by_an_ulp(*a, **k):
        traj, ri = real(*a, **k)
        traj[0, -1, 0] = np.nextafter(traj[0, -1, 0], np.inf)
        return traj, ri

    monkeypatch.setattr(_store, "rollout_tree", off_by_an_ulp)
    cold = ground_truth(sc, est, cache_dir=tmp_path)
    with np.load(_entry(tmp_path, cold.config_hash), allow_pickle=False) as z:
        assert "trajectories" in z.files and "tree_control" not in z.files
    hot = ground_truth(sc, est, cache_dir=tmp_path)
    assert hot.cached and hot.trajectories.tobytes() == t4_gt.trajectories.tobytes()
