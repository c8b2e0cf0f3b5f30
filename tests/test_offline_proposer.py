"""The offline proposer: its contract, determinism, prior, and how it reads its feedback memory.

These tests need only the scenarios and the episode simulator; the world model is not used here
(tests/test_offline_adaptation.py judges with it).
"""

from __future__ import annotations

import ast
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from trace_forecast.cli.propose_cmds import build_request
from trace_forecast.core import FeedbackExample, FeedbackMemory, Proposer
from trace_forecast.propose.backends.offline import OfflineProposer, kernel
from trace_forecast.propose.manoeuvres import invert_controls
from trace_forecast.scenario.registry import make_scenario
from trace_forecast.sim.episode import make_episode
from trace_forecast.sim.kinematics import rollout

TASKS = ["T1", "T2", "T3", "T4", "T5"]


def _request(task: str, seed: int = 0, update: int = 0, **kw):
    sc = make_scenario(task)
    ep = make_episode(sc, seed)
    return build_request(sc, ep, update, seed=seed, **kw)


def _max_gap(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Pairwise max-over-time position gap ``(len(a), len(b))`` [m]."""
    return np.max(np.linalg.norm(a[:, None, :, :2] - b[None, :, :, :2], axis=3), axis=2)


@pytest.mark.parametrize("task", TASKS)
def test_contract_shape_start_usage(task):
    req = _request(task, k=8, strategy="tot")
    prop = OfflineProposer(seed=1).propose(req)
    assert isinstance(OfflineProposer(), Proposer)
    assert prop.proposer == "offline"
    assert prop.trajectories.shape == (8, req.horizon_steps + 1, 4)
    assert np.all(np.isfinite(prop.trajectories))
    # Every hypothesis continues the node exactly.
    np.testing.assert_array_equal(prop.trajectories[:, 0], np.broadcast_to(req.node[-1], (8, 4)))
    assert prop.usage.calls == 1 and prop.usage.tokens == 0
    assert "Proposed (tot)" in prop.rationale
    assert prop.dropped == {}


def test_deterministic_per_seed_and_request():
    req = _request("T3", k=6)
    a = OfflineProposer(seed=5).propose(req)
    b = OfflineProposer(seed=5).propose(req)
    np.testing.assert_array_equal(a.trajectories, b.trajectories)
    assert a.rationale == b.rationale
    c = OfflineProposer(seed=6).propose(req)
    assert not np.array_equal(a.trajectories, c.trajectories)
    d = OfflineProposer(seed=5).propose(replace(req, round_index=1))
    assert not np.array_equal(a.trajectories, d.trajectories)


def test_continues_a_partial_node_with_short_segments():
    """ToT asks for short continuations of a partial trajectory: start at its last row."""
    req = _request("T4", k=4)
    first = OfflineProposer(seed=0).propose(replace(req, horizon_steps=6))
    node = first.trajectories[0]
    prop = OfflineProposer(seed=0).propose(replace(req, node=node, horizon_steps=6, k=5))
    assert prop.trajectories.shape == (5, 7, 4)
    np.testing.assert_array_equal(prop.trajectories[:, 0], np.broadcast_to(node[-1], (5, 4)))


def test_cot_is_the_single_typical_manoeuvre():
    """CoT: one trajectory, the same whatever the seed; on a straight lane: keep lane and speed."""
    req = _request("T4", k=8, strategy="cot")
    a = OfflineProposer(seed=0).propose(req)
    b = OfflineProposer(seed=99).propose(req)
    assert a.trajectories.shape[0] == 1
    np.testing.assert_array_equal(a.trajectories, b.trajectories)
    tr = a.trajectories[0]
    v0 = req.node[-1, 3]
    assert np.all(np.abs(tr[:, 3] - v0) < 0.05 * v0 + 1e-9)  # speed kept
    # T4's eastbound lane: centre line y = -1.75 m, 3.5 m wide; the path stays in it.
    assert np.all(np.abs(tr[:, 1] + 1.75) < 1.75)
    assert "keep lane/course and speed" in a.rationale


def test_cot_head_on_alters_to_starboard():
    """T1 head-on (Rule 14): the rule-typical single answer is a turn to starboard (clockwise)."""
    prop = OfflineProposer(seed=0).propose(_request("T1", k=1, strategy="cot"))
    dh = np.unwrap(prop.trajectories[0, :, 2])
    assert dh[-1] - dh[0] < -np.radians(10)
    assert "alter course to starboard" in prop.rationale


def test_prior_favours_keeping_speed_and_path():
    """Most proposals keep roughly the start speed (a VLM's typical answer), not all."""
    req = _request("T4", k=16)
    tr = np.concatenate([OfflineProposer(seed=s).propose(req).trajectories for s in range(4)])
    dv = np.abs(tr[:, -1, 3] - req.node[-1, 3]) / req.node[-1, 3]
    kept, big = np.mean(dv < 0.1), np.mean(dv > 0.3)
    assert 0.35 < kept < 0.95
    assert 0.0 < big < kept  # keeping speed is the commonest answer; big changes do occur


def _kin_violation_rate(trajs: np.ndarray, sc) -> float:
    """Closed-form kinematic check (the arc model's inverse) against the scenario's limits."""
    lim = sc.limits
    u = np.stack([invert_controls(t, sc.dt_s) for t in trajs])
    v = trajs[:, :, 3]
    vmean = 0.5 * (v[:, 1:] + v[:, :-1])
    bad = (
        (np.abs(u[..., 1]) > lim.max_curvature_1pm * (1 + 1e-6))
        | (np.abs(u[..., 1]) * vmean > lim.max_yaw_rate_radps * (1 + 1e-6))
        | (u[..., 0] > lim.max_accel_mps2 * (1 + 1e-6))
        | (-u[..., 0] > lim.max_decel_mps2 * (1 + 1e-6))
        | (v[:, 1:] > lim.max_speed_mps * (1 + 1e-6))
    )
    return float(np.mean(bad.any(axis=1)))


def test_kinematic_rejections_shrink_the_turn_and_speed_range():
    """Reason codes kin.* in the memory make it respect the stated limits."""
    sc = make_scenario("T1")
    fresh, taught = [], []
    for seed in range(3):
        req = _request("T1", seed=seed, k=48)
        p0 = OfflineProposer(seed=seed).propose(req).trajectories
        fresh.append(p0)
        mem = FeedbackMemory()
        for t in p0[:8]:  # the reasons, not the examples' shapes, carry this lesson
            mem.add(FeedbackExample("rejected", t, ("kin.curvature",)))
        taught.append(OfflineProposer(seed=seed).propose(replace(req, memory=mem)).trajectories)
    r_fresh = _kin_violation_rate(np.concatenate(fresh), sc)
    r_taught = _kin_violation_rate(np.concatenate(taught), sc)
    assert r_fresh > 0.05  # realistically imperfect: it does break the limits sometimes
    assert r_taught < 0.25 * r_fresh


def test_rejected_examples_push_proposals_away_feasible_pull_them_close():
    """The kernel-weighted update: fewer proposals near rejected ones, more near feasible ones."""
    near_rej, near_ok, near_none = [], [], []
    for seed in range(4):
        req = _request("T3", seed=seed, k=16)
        p0 = OfflineProposer(seed=seed).propose(req).trajectories
        examples = p0[:6]

        def memory(kind, examples=examples):
            m = FeedbackMemory()
            for t in examples:
                m.add(FeedbackExample(kind, t, ("map.collision",) if kind == "rejected" else ()))
            return m

        for kind, acc in (("rejected", near_rej), ("feasible", near_ok), (None, near_none)):
            r = replace(req, memory=memory(kind)) if kind else replace(req, round_index=1)
            p = OfflineProposer(seed=seed).propose(r).trajectories
            acc.append(np.mean(_max_gap(p, examples).min(axis=1) < 3.0))  # within 3 m
    assert np.mean(near_rej) < 0.5 * np.mean(near_none)
    assert np.mean(near_ok) > np.mean(near_none) + 0.1


def test_imitates_an_edge_case_from_another_node():
    """An edge case in the memory is replayed (controls) from the new node: its shape transfers."""
    sc = make_scenario("T1")
    req = _request("T1", k=16)
    start = req.node[-1]
    # A hard starboard S-bend no prior manoeuvre produces, started somewhere else on the lake.
    n = sc.n_steps
    ctrl = np.zeros((1, n, 2))
    ctrl[0, 3:9, 1] = -0.2
    ctrl[0, 12:18, 1] = 0.2
    far = np.array([[100.0, 60.0, 0.3, start[3]]])
    edge = rollout(far, ctrl, sc.dt_s, sc.limits)[0]
    mem = FeedbackMemory()
    mem.add(FeedbackExample("edge_case", edge))
    with_edge = OfflineProposer(seed=0).propose(replace(req, memory=mem)).trajectories
    without = OfflineProposer(seed=0).propose(replace(req, round_index=1)).trajectories
    target = rollout(start[None], ctrl, sc.dt_s, sc.limits)  # the same bend from here
    assert _max_gap(with_edge, target).min() < 4.0
    assert _max_gap(without, target).min() > _max_gap(with_edge, target).min()


def test_kernel_is_one_on_itself_and_decays():
    req = _request("T2", k=4)
    tr = OfflineProposer(seed=0).propose(req).trajectories
    k_self = kernel(tr, tr[0], scale_m=30.0, relative=False)
    assert k_self[0] == pytest.approx(1.0)
    shifted = tr[0].copy()
    shifted[:, 1] += 20.0
    assert kernel(tr[:1], shifted, 30.0, relative=False)[0] < 0.01
    assert kernel(tr[:1], shifted, 30.0, relative=True)[0] == pytest.approx(1.0)  # same shape


def test_never_imports_the_world_model_or_ground_truth():
    root = Path(__file__).resolve().parents[1] / "src" / "trace_forecast" / "propose"
    for f in (*sorted((root / "backends" / "offline").glob("*.py")), root / "manoeuvres.py"):
        tree = ast.parse(f.read_text())
        names = []
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom):
                names.append(("." * node.level) + (node.module or ""))
            elif isinstance(node, ast.Import):
                names += [a.name for a in node.names]
        bad = [n for n in names if "world" in n or "evaluate" in n]
        assert not bad, f"{f.name} imports {bad}"


def test_unreadable_memory_examples_are_ignored_not_fatal():
    req = _request("T2", k=4)
    mem = FeedbackMemory()
    mem.add(FeedbackExample("rejected", np.zeros((5, 2)), ("map.offroad",)))
    mem.add(FeedbackExample("feasible", np.full((31, 4), np.nan)))
    a = OfflineProposer(seed=0).propose(replace(req, memory=mem))
    assert a.trajectories.shape == (4, 31, 4) and np.all(np.isfinite(a.trajectories))
