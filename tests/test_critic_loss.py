"""The critic's feasibility surrogate agrees with the exact checker on simple cases and grows with
the violation; the diversity term has its closed form."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from trace_forecast.critic.loss import (  # noqa: E402
    batch_spread,
    diversity_loss,
    feasibility_terms,
    scene_tensors,
)
from trace_forecast.critic.toy import toy_scenario  # noqa: E402
from trace_forecast.sim.kinematics import rollout  # noqa: E402


def _straight(sc, x, y, heading, speed):
    init = np.array([[x, y, heading, speed]])
    return rollout(init, np.zeros((1, sc.n_steps, 2)), sc.dt_s, sc.limits)


def _terms(sc, traj, t0=0.0):
    st = scene_tensors(sc)
    times = t0 + sc.dt_s * np.arange(traj.shape[1])
    obs = np.broadcast_to(sc.observer.states(times)[..., :2], (*traj.shape[:2], 2))
    return {
        k: v.numpy()
        for k, v in feasibility_terms(
            st,
            torch.tensor(traj),
            observer_xy=torch.tensor(np.ascontiguousarray(obs)),
            margin_m=0.0,
        ).items()
    }


def _world(sc):
    from trace_forecast.world import model as wm

    return wm.WorldModel(sc)


def test_zero_on_a_clear_straight_run_and_checker_agrees():
    sc = toy_scenario("marine")
    tr = _straight(sc, 20.0, 25.0, 0.0, 0.9)  # starboard half, 5 m south of the buoy's centre
    terms = _terms(sc, tr)
    assert all(v[0] == 0.0 for v in terms.values()), terms
    v = _world(sc).check(tr, t0_s=0.0)
    assert v.feasible[0], v.reasons


def test_grows_with_penetration_into_the_buoy_and_checker_flags_it():
    sc = toy_scenario("marine")
    # Lines ever closer to the buoy (centre y = 30, radius 4; footprint half width 0.45).
    ys = np.array([24.5, 25.8, 26.5, 27.5, 28.5])
    tr = np.concatenate([_straight(sc, 20.0, y, 0.0, 0.9) for y in ys])
    col = _terms(sc, tr)["map.collision"]
    assert col[0] == 0.0
    assert np.all(np.diff(col[1:]) > 0) and col[1] > 0
    v = _world(sc).check(tr, t0_s=0.0)
    assert v.feasible[0]
    for i in range(2, len(ys)):
        assert "map.collision" in v.reasons[i]


def test_port_half_of_the_channel_is_rule_9_for_both():
    sc = toy_scenario("marine")
    # Eastbound on the north (port) half: violates Rule 9; growing with the distance past centre.
    tr = np.concatenate([_straight(sc, 10.0, y, 0.0, 0.9) for y in (27.0, 31.0, 33.0)])
    r9 = _terms(sc, tr)["colreg.r9"]
    assert r9[0] == 0.0 and 0 < r9[1] < r9[2]
    v = _world(sc).check(tr, t0_s=0.0)
    assert "colreg.r9" not in v.reasons[0]
    assert "colreg.r9" in v.reasons[1] and "colreg.r9" in v.reasons[2]


def test_wrong_way_and_offroad_on_the_road():
    sc = toy_scenario("road")
    right = _straight(
        sc, 10.0, -2.0, 0.0, 5.0
    )  # eastbound lane, eastwards (stops short of the car)
    wrong = _straight(sc, 110.0, -2.0, np.pi, 5.0)  # eastbound lane, westwards
    off = _straight(sc, 10.0, 11.5, 0.0, 5.0)  # footprint over the edge (navigable |y| <= 12)
    t = _terms(sc, np.concatenate([right, wrong, off]))
    assert t["road.wrong_way"][0] == 0.0 and t["road.wrong_way"][1] > 0.0
    assert t["map.offroad"][0] == 0.0 and t["map.offroad"][2] > 0.0
    v = _world(sc).check(np.concatenate([right, wrong, off]), t0_s=0.0)
    assert v.feasible[0], v.reasons[0]
    assert "road.wrong_way" in v.reasons[1]
    assert "map.offroad" in v.reasons[2]


def test_separation_from_the_observer():
    sc = toy_scenario("marine")
    # The observer runs west along y = 35 from x = 95 at 0.8 m/s; a target waiting on its track
    # at x = 60 is passed at t ≈ 44 s.
    tr = _straight(sc, 60.0, 35.0, np.pi / 2, 0.0)
    assert _terms(sc, tr)["sep.observer"][0] > 0.0
    assert "sep.observer" in _world(sc).check(tr, t0_s=0.0).reasons[0]


def test_diversity_closed_form():
    B, K, T = 2, 3, 5
    parents = torch.zeros(B, T, 2)
    # Head k is shifted north by k metres: parent distances 0, 1, 2; nearest other head 1, 1, 1.
    kids = torch.zeros(B, K, T, 2)
    kids[..., 1] = torch.arange(K, dtype=torch.float32).view(1, K, 1)
    margin = 2.0
    got = diversity_loss(parents, kids, margin, head_weight=0.5).item()
    r_par = np.mean([0, 0.5, 1.0])
    r_nn = np.mean([0.0, 0.5, 0.5])  # nearest of {parent, other heads}: 0, 1, 1 m
    assert got == pytest.approx(-(r_par + 0.5 * r_nn), abs=1e-4)


def test_batch_spread_closed_form_and_coinciding_parents():
    T = 3
    parents = torch.zeros(2, T, 2)
    parents[1, :, 0] = 10.0  # the second parent 10 m east
    kids = torch.zeros(2, 2, T, 2)
    kids[:, :, :, 0] = parents[:, None, :, 0]
    kids[:, 0, :, 1], kids[:, 1, :, 1] = 1.0, 3.0  # heads 1 m and 3 m north of their parent
    # Nearest other trajectory: 1 m (own parent), 2 m (own other head), for both parents.
    assert batch_spread(parents, kids, 4.0).item() == pytest.approx(np.mean([0.25, 0.5]), abs=1e-4)
    # Same parent twice with the same heads: each head coincides with the copy's head. The
    # per-parent diversity term cannot see this; the batch term is zero.
    same_p, same_k = parents[:1].repeat(2, 1, 1), kids[:1].repeat(2, 1, 1, 1)
    assert batch_spread(same_p, same_k, 4.0).item() == pytest.approx(0.0, abs=1e-3)
    per_parent = diversity_loss(same_p, same_k, 4.0, head_weight=1.0).item()
    assert per_parent == pytest.approx(-(np.mean([0.25, 0.75]) + np.mean([0.25, 0.5])), abs=1e-4)
    with_batch = diversity_loss(same_p, same_k, 4.0, head_weight=1.0, batch_weight=2.0).item()
    assert with_batch == pytest.approx(per_parent, abs=1e-3)


@pytest.mark.parametrize("task", ["T2", "T4"])
def test_surrogate_mostly_agrees_with_checker_on_builtin_parents(task):
    from trace_forecast import make_scenario
    from trace_forecast.critic.data import variant_data

    sc = make_scenario(task)
    vd = variant_data(
        sc, task, np.random.default_rng(0), n_eps=1, per_start=8, infeasible_share=0.5
    )
    wm = _world(sc)
    feas = np.zeros(len(vd.parents), bool)
    for t0 in np.unique(vd.t0_s):
        i = np.flatnonzero(vd.t0_s == t0)
        feas[i] = wm.check(vd.parents[i], t0_s=float(t0)).feasible
    terms = feasibility_terms(
        scene_tensors(sc),
        torch.tensor(vd.parents),
        observer_xy=torch.tensor(vd.observer_xy),
        margin_m=0.0,
    )
    zero = sum(terms.values()).numpy() <= 1e-6
    assert feas.any() and (~feas).any()
    # Measured 0.92-0.99 agreement on the built-in tasks; fail clearly below 0.85.
    assert np.mean(zero == feas) >= 0.85


def test_linear_hinge_gives_small_violations_a_gradient_and_keeps_zero_where_feasible():
    sc = toy_scenario("marine")
    st = scene_tensors(sc)
    clear = torch.tensor(_straight(sc, 20.0, 25.0, 0.0, 0.9))
    for w in (0.0, 1.0):
        t = feasibility_terms(st, clear, margin_m=0.0, hinge_linear=w)
        assert float(sum(v.sum() for v in t.values())) == 0.0
    # Just past the speed limit: the squared hinge's gradient vanishes with the excess, the
    # linear part's does not.
    grads = {}
    for w in (0.0, 1.0):
        s = clear.clone()
        s[..., 3] = sc.limits.max_speed_mps + 1e-3
        s.requires_grad_(True)
        feasibility_terms(st, s, margin_m=0.0, hinge_linear=w)["kin.speed"].sum().backward()
        grads[w] = float(s.grad[..., 3].abs().sum())
    assert grads[1.0] > 100 * max(grads[0.0], 1e-12)


def test_fit_loss_nearest_and_one_to_one_closed_form():
    from trace_forecast.critic.targets import fit_loss

    T = 3
    heads = torch.zeros(1, 2, T, 2)
    heads[0, 1, :, 0] = 10.0  # head 0 at x = 0, head 1 at x = 10
    tg = torch.zeros(1, 2, T, 2)
    tg[0, 0, :, 0], tg[0, 1, :, 0] = 1.0, 2.0  # both targets nearest to head 0
    mask = torch.tensor([[True, True]])
    assert float(fit_loss(heads, tg, mask, 1.0)) == pytest.approx(1.5)  # (1 + 2) / 2
    # One to one: {1 -> head 0, 2 -> head 1} costs 1 + 8 < 9 + 2.
    assert float(fit_loss(heads, tg, mask, 1.0, match=True)) == pytest.approx(4.5)
    # An invalid target is not matched; no valid target gives zero.
    one = torch.tensor([[False, True]])
    assert float(fit_loss(heads, tg, one, 1.0, match=True)) == pytest.approx(2.0)
    none = torch.tensor([[False, False]])
    assert float(fit_loss(heads, tg, none, 1.0, match=True)) == 0.0
