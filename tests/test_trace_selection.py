"""TRACE's output selection: the generator's best-supported proposals first, then farthest-point."""

from __future__ import annotations

import numpy as np
import pytest

from test_reasoning_fakes import FakeCritic, FakeEpisode, FakeProposer, FakeWorld
from trace_forecast.propose.budget import max_k_under_cap
from trace_forecast.propose.vlm import output_cap
from trace_forecast.reasoning import UpdateContext, make_strategy
from trace_forecast.reasoning.selection import (
    farthest_point,
    max_waypoint_distance,
    select_n,
    supported_cover,
)
from trace_forecast.scenario.registry import make_scenario


def _lines(offsets):
    t = np.linspace(0, 10, 6)
    return np.stack([np.stack([t, np.full_like(t, o), 0 * t, 0 * t + 1], -1) for o in offsets])


def test_supported_cover_takes_the_densest_first_and_covers():
    # Five proposals agree near 0 (support 5 at radius 1), two near 10, one alone at 30.
    tr = _lines([30.0, 10.0, 0.0, 0.3, -0.3, 0.6, -0.6, 10.4])
    lead = supported_cover(tr, 1.0, 8)
    assert lead[0] == 2  # offset 0: within 1 m of all five of its cluster
    assert set(lead.tolist()) == {2, 1, 0}  # one per cluster: each cluster is then covered
    assert lead.tolist().index(1) < lead.tolist().index(0)  # the pair before the loner
    d = max_waypoint_distance(tr, tr[lead]).min(axis=1)
    assert (d <= 1.0).all()
    assert supported_cover(tr, 1.0, 2).tolist() == lead[:2].tolist()  # the cap keeps the order


def test_select_n_opens_with_the_lead_then_continues_farthest_point():
    tr = _lines([0.0, 1.0, 2.0, 10.0, 5.0, 7.0])
    feas = np.ones(6, bool)
    feas[5] = False
    idx = select_n(tr, feas, 4, lead=np.array([2, 5, 1]))  # 5 is infeasible: skipped
    assert idx[:2].tolist() == [2, 1]
    # From {2, 1} the farthest feasible is 10 (index 3), then the one farthest from {1, 2, 10}: 5.
    assert idx[2:].tolist() == [3, 4]
    # Without a lead: the old rule (seeded with the first feasible candidate).
    assert select_n(tr, feas, 3).tolist() == [0, 3, 4]


def test_farthest_point_from_a_start_set():
    tr = _lines([0.0, 1.0, 2.0, 10.0, 5.0])
    assert farthest_point(tr, 4, start=np.array([3])).tolist() == [3, 0, 4, 2]
    assert farthest_point(tr, 3).tolist() == farthest_point(tr, 3, start=np.array([0])).tolist()


def _ctx(sc):
    ep = FakeEpisode(sc, 0)
    est = ep.estimate(0)
    obs = tuple(o for o in ep.observations if o.t_s <= est.t_s + 1e-9)
    return UpdateContext(sc, est, sc.observer.states(est.t_s), obs, 1, seed=0)


@pytest.fixture(scope="module")
def sc():
    return make_scenario("T1")


def _generator_proposals(prop, world, reqs):
    from trace_forecast.reasoning.base import extend

    # The generator's own whole-horizon proposals: the root's answers and the last level's
    # children (the fake proposer answers a request the same way twice).
    gen = [
        extend(r.node, prop.propose(r).trajectories, r.horizon_steps)
        for r in reqs
        if r.round_index in (0, 2)
    ]
    gen = np.concatenate(gen)
    return gen[world.check(gen, reqs[0].t0_s).feasible]


def test_trace_output_opens_with_the_generators_best_supported_proposals(sc):
    prop = FakeProposer(0)
    world = FakeWorld(sc)
    # Without the fan (lead_fan=(1, 1)) the lead is the generator's proposals only.
    strat = make_strategy("trace", world=world, proposer=prop, critic=FakeCritic(), lead_fan=(1, 1))
    strat.reset()
    res = strat.update(_ctx(sc))
    reqs = list(prop.requests)
    assert reqs[0].horizon_steps == sc.n_steps  # the root answers whole-horizon forecasts
    gen = _generator_proposals(prop, world, reqs)
    n_lead = res.extra["lead"]
    assert n_lead >= 2
    head = res.hypotheses[:n_lead]
    assert (max_waypoint_distance(head, gen).min(axis=1) < 1e-9).all()  # all the generator's
    eps = float(sc.spec.evaluation.epsilon_m)
    want = supported_cover(gen, 0.5 * eps, n_lead)
    assert max_waypoint_distance(head[:1], gen[want[:1]])[0, 0] < 1e-9  # the most supported
    # ... and what follows is not: a candidate the generator did not propose comes after them.
    assert res.feasible[:n_lead].all()


def test_trace_lead_fans_its_best_forecasts_over_the_estimates_uncertainty(sc):
    from trace_forecast.reasoning._model_based import start_fan
    from trace_forecast.reasoning.base import controls_of
    from trace_forecast.sim.kinematics import rollout

    prop = FakeProposer(0)
    world = FakeWorld(sc)
    strat = make_strategy("trace", world=world, proposer=prop, critic=FakeCritic())
    strat.reset()
    ctx = _ctx(sc)
    res = strat.update(ctx)
    reqs = list(prop.requests)
    gen = _generator_proposals(prop, world, reqs)
    root = gen[: len(prop.propose(reqs[0]).trajectories)]  # the root's whole-horizon answers
    n_lead = res.extra["lead"]
    head = res.hypotheses[:n_lead]
    eps = float(sc.spec.evaluation.epsilon_m)
    assert n_lead <= 0.5 * int(sc.spec.evaluation.n_hypotheses)
    # No two lead members within ε/2 of each other: the fan adds only where it differs.
    d = max_waypoint_distance(head, head)
    assert (d[~np.eye(n_lead, dtype=bool)] > 0.5 * eps).all()
    # Each member is a generator proposal or one re-rooted at a start of the ±2σ fan: the same
    # controls from a heading / speed on the grid.
    grid = start_fan(ctx, 7, 7)
    own = max_waypoint_distance(head, gen).min(axis=1) < 1e-9
    fanned = 0
    for m in head[~own]:
        assert np.isclose(grid, m[0]).all(axis=1).any()
        again = rollout(
            np.repeat(m[:1], len(root), 0), controls_of(root, sc.dt_s), sc.dt_s, sc.limits
        )
        assert max_waypoint_distance(m[None], again).min() < 1e-6
        fanned += 1
    assert fanned >= 1 and own.sum() >= 1
    assert res.extra["lead_fan_checked"] == 2 * (len(grid) - 1)  # two forecasts, centre left out


def test_trace_requests_fit_the_output_token_cap(sc):
    prop = FakeProposer(0)
    strat = make_strategy("trace", world=FakeWorld(sc), proposer=prop, critic=FakeCritic())
    strat.reset()
    strat.update(_ctx(sc))
    for r in prop.requests:
        need = 1.25 * (r.k * (10 * (r.horizon_steps + 1) + 30) + 400)
        assert need <= 16384, (r.round_index, r.k, r.horizon_steps)


def test_trace_root_fits_the_proposers_own_output_cap(sc):
    # A backend with a smaller cap than 16384 gets a root request it can answer whole.
    prop = FakeProposer(0)
    prop.max_output_tokens = 6000
    strat = make_strategy("trace", world=FakeWorld(sc), proposer=prop, critic=FakeCritic())
    strat.reset()
    strat.update(_ctx(sc))
    root = prop.requests[0]
    assert root.horizon_steps == sc.n_steps
    assert root.k == max_k_under_cap(sc.n_steps + 1, 6000) < max_k_under_cap(sc.n_steps + 1)


def test_max_k_under_cap_is_the_largest_that_fits():
    for n_wp in (11, 31, 61):
        k = max_k_under_cap(n_wp)
        assert output_cap(k, n_wp) <= 16384
        assert 1.25 * ((k + 1) * (10 * n_wp + 30) + 400) > 16384  # one more would not fit
    assert max_k_under_cap(31) == 37


def test_the_fused_farthest_point_loop_picks_as_numpy_does():
    from trace_forecast.reasoning._fps_kernel import fps_picks

    rng = np.random.default_rng(3)
    tr = rng.normal(size=(50, 11, 4))[rng.integers(0, 50, 400)]  # copies: exact ties
    x, y = np.ascontiguousarray(tr[..., 0].T), np.ascontiguousarray(tr[..., 1].T)
    xm, ym = np.ascontiguousarray(tr[..., 0]), np.ascontiguousarray(tr[..., 1])  # the kernel's
    for start in ([0], [5, 9, 3]):
        got = fps_picks(xm, ym, np.asarray(start, np.int64), 60)
        # The numpy loop of farthest_point, written out (first maximum on ties).
        picked = list(start)
        d = lambda j: ((x - x[:, j : j + 1]) ** 2 + (y - y[:, j : j + 1]) ** 2).max(axis=0)  # noqa: E731
        mind = np.min([d(j) for j in picked], axis=0)
        mind[picked] = -1.0
        while len(picked) < 60:
            j = int(np.argmax(mind))
            picked.append(j)
            mind = np.minimum(mind, d(j))
            mind[picked] = -1.0
        assert got.tolist() == picked


# --- the within-radius kernels of supported_cover / thin (bit for bit numpy's) -------------------


def _walk_reference(near, order, n_max):
    """HEAD's _take_apart, written out: the numpy walk over the full within-radius matrix."""
    covered = np.zeros(len(near), bool)
    picked = []
    for i in order:
        if covered[i]:
            continue
        picked.append(int(i))
        covered |= near[i]
        if len(picked) >= n_max or covered.all():
            break
    return picked


def _cover_reference(traj, r, n_max):
    near = max_waypoint_distance(traj, traj) <= r
    order = np.lexsort((np.arange(len(traj)), -near.sum(axis=1)))
    return _walk_reference(near, order, n_max)


def _boundary_radii(traj, rng, k=12):
    """Radii exactly at pairwise distances and one ulp either side: where ``s <= r·r`` and
    ``sqrt(s) <= r`` can disagree (``fl(r·r)`` need not be the square ``r`` came from)."""
    d = max_waypoint_distance(traj, traj)
    d = d[d > 0]
    out = []
    for v in rng.choice(d, min(k, len(d)), replace=False):
        out += [v, np.nextafter(v, -np.inf), np.nextafter(v, np.inf)]
    return out


def test_sq_cap_is_the_exact_sqrt_boundary():
    from trace_forecast.reasoning._cover_kernel import sq_cap

    rng = np.random.default_rng(7)
    naive_differs = 0
    for r in np.concatenate([rng.uniform(0, 50, 3000), np.sqrt(rng.uniform(0, 2500, 3000))]):
        s = sq_cap(r)
        assert np.sqrt(s) <= r < np.sqrt(np.nextafter(s, np.inf))
        naive_differs += s != r * r
    assert naive_differs > 100  # r·r is not the boundary often: the reason for sq_cap
    assert sq_cap(0.0) == 0.0 and sq_cap(-0.0) == 0.0
    assert sq_cap(-1.0) == -np.inf and sq_cap(np.nan) == -np.inf and sq_cap(np.inf) == np.inf


def test_near_kernel_is_numpys_matrix_on_random_batches_and_at_the_boundary():
    from trace_forecast.reasoning.selection import _near, _near_reference

    rng = np.random.default_rng(11)
    for m, t in ((1, 1), (7, 2), (40, 11), (90, 31)):
        base = rng.normal(0, 3, (max(m // 3, 1), t, 4))
        tr = base[rng.integers(0, len(base), m)] + rng.normal(0, 1, (m, t, 4))
        tr[: m // 4] = tr[m // 4 : 2 * (m // 4)]  # exact copies: distance 0
        for r in [0.0, 0.5, 2.0, 5.0, np.inf, -1.0, *_boundary_radii(tr, rng)]:
            got, want = _near(tr, r), _near_reference(tr, r)
            assert got.dtype == bool and got.shape == (m, m)
            np.testing.assert_array_equal(got, want, err_msg=f"m={m} t={t} r={r!r}")


def test_near_kernel_at_the_squared_radius_boundary():
    # One waypoint apart by (r, dy): its squared distance is fl(r²) + k ulps for k = 0..4 (dy²
    # supplies the k ulps), so it lands on each float between r·r and sq_cap(r) and just past it:
    # where a plain ``s <= r·r`` says "outside" and numpy's sqrt(s) <= r says "inside".
    from trace_forecast.reasoning._cover_kernel import sq_cap
    from trace_forecast.reasoning.selection import _near, _near_reference

    rng = np.random.default_rng(5)
    tr = np.zeros((2, 3, 4))
    inside_past_rr = 0
    for r in rng.uniform(0.5, 40, 300):
        rr = r * r
        for k in range(5):
            tr[1, 1, :2] = r, np.sqrt(k * np.spacing(rr))
            s = tr[1, 1, 0] ** 2 + tr[1, 1, 1] ** 2
            inside_past_rr += rr < s <= sq_cap(r)
            np.testing.assert_array_equal(_near(tr, r), _near_reference(tr, r), err_msg=repr(r))
    assert inside_past_rr > 20  # the boundary cases were there


def test_near_kernel_with_nan_waypoints_is_numpys():
    from trace_forecast.reasoning.selection import _near, _near_reference

    tr = _lines([0.0, 0.1, 0.2, 5.0])
    tr[1, 3, 1] = np.nan  # numpy's maximum is NaN: member 1 near nothing, itself included
    for r in (0.15, 1.0, np.inf):
        np.testing.assert_array_equal(_near(tr, r), _near_reference(tr, r))
    assert not _near(tr, 1.0)[1].any()


def test_supported_cover_and_thin_equal_the_numpy_walk():
    from trace_forecast.reasoning.selection import thin

    rng = np.random.default_rng(2)
    for m, t in ((3, 4), (30, 11), (160, 31)):
        centres = rng.normal(0, 8, (6, t, 4))
        tr = centres[rng.integers(0, 6, m)] + rng.normal(0, 1.5, (m, t, 4))
        tr[1::7] = tr[0::7][: len(tr[1::7])]  # exact copies: support ties
        for r in [0.5, 3.0, 6.25, 1e9, *_boundary_radii(tr, rng, 4)]:
            for n_max in (1, 2, 5, 64, 10_000):
                sc_ = supported_cover(tr, r, n_max)
                assert sc_.dtype == np.int64
                assert sc_.tolist() == _cover_reference(tr, r, n_max), (m, r, n_max)
                near = max_waypoint_distance(tr, tr) <= r
                th = thin(tr, r, n_max)
                assert th.dtype == np.int64
                assert th.tolist() == _walk_reference(near, np.arange(m), n_max), (m, r, n_max)
    for f in (supported_cover, thin):
        assert f(np.zeros((0, 5, 4)), 1.0, 3).tolist() == []
        assert f(_lines([0.0, 1.0]), 1.0, 0).tolist() == []


# --- TRACE's exploration perturbation (randcf.perturb), bit for bit HEAD's numpy ----------------


def _perturb_reference(sc, parents, n, sigma, normals, cuts):
    """HEAD's randcf.perturb, written out with torch_kin's own to_latent / from_latent."""
    from trace_forecast.critic.torch_kin import control_bounds, from_latent, to_latent
    from trace_forecast.kinematics import invert, rollout_compiled

    B, T, _ = parents.shape
    centre, half = control_bounds(sc.limits)
    z = to_latent(invert(parents, sc.dt_s), centre, half)
    t = (np.arange(T - 1) + 0.5) / (T - 1)
    seg = (t[None, :, None] > cuts[:, None, :]).sum(-1)
    off = np.take_along_axis(sigma * normals, seg[..., None].repeat(2, -1), axis=1)
    u = from_latent(np.repeat(z, n, axis=0) + off, centre, half)
    out = rollout_compiled(np.repeat(parents[:, 0], n, axis=0), u, sc.dt_s, sc.limits)
    return out.reshape(B, n, T, 4)


@pytest.mark.parametrize("task", ["T1", "T5"])
def test_perturb_is_the_numpy_composition_bit_for_bit(task):
    from trace_forecast.critic.randcf import draw, perturb
    from trace_forecast.kinematics import rollout

    sc = make_scenario(task)
    rng = np.random.default_rng(9)
    B, T = 40, sc.n_steps
    x0 = np.tile([sc.spec.target.initial.x, sc.spec.target.initial.y, 0.3, 5.0], (B, 1))
    lim = sc.limits
    u = np.stack(
        [
            rng.uniform(-lim.max_decel_mps2, lim.max_accel_mps2, (B, T)),
            rng.uniform(-lim.max_curvature_1pm, lim.max_curvature_1pm, (B, T)),
        ],
        -1,
    )
    u[:5] = [lim.max_accel_mps2, lim.max_curvature_1pm]  # at the limits: the latent clip
    parents = rollout(x0, u, sc.dt_s, lim)
    for n, sigma in ((1, 1.0), (8, 0.2327), (3, 0.0)):
        normals, cuts = draw(rng, B * n)
        cuts[:3] = [[0.0, 0.0], [1.0, 1.0], [0.5, 0.5]]  # empty segments
        cuts[3, 0] = (np.arange(T) + 0.5)[4] / T  # exactly at a step's midpoint
        want = _perturb_reference(sc, parents, n, sigma, normals, cuts)
        got = perturb(sc, parents, n, sigma, normals, cuts)
        assert got.shape == want.shape and np.array_equal(got, want)
        # Other dtypes keep numpy's own path (and its promotions): the same values as numpy's.
        n32 = normals.astype(np.float32)
        want32 = _perturb_reference(sc, parents, n, sigma, n32, cuts)
        assert np.array_equal(perturb(sc, parents, n, sigma, n32, cuts), want32)


def _fps_reference(tr, n, start=None):
    """farthest_point's numpy loop, written out (first maximum on ties)."""
    tr = np.asarray(tr, float)
    m = len(tr)
    if start is None or len(start) == 0:
        if n >= m:
            return list(range(m))
        start = [0]
    x, y = tr[..., 0].T, tr[..., 1].T
    d = lambda j: ((x - x[:, j : j + 1]) ** 2 + (y - y[:, j : j + 1]) ** 2).max(axis=0)  # noqa: E731
    picked = [int(j) for j in start]
    mind = np.min([d(j) for j in picked], axis=0)
    mind[picked] = -1.0
    while len(picked) < min(n, m):
        j = int(np.argmax(mind))
        picked.append(j)
        mind = np.minimum(mind, d(j))
        mind[picked] = -1.0
    return picked


def test_select_n_gathers_rows_as_the_copied_subsets_do():
    # select_n hands the candidates and the feasible rows to farthest-point sampling without
    # copying the subset first: the picks are numpy's on the copied subsets, on the kernel's
    # path (M·n >= 20,000) and numpy's, float32 input included.
    rng = np.random.default_rng(4)
    base = rng.normal(0, 5, (400, 31, 4))
    cands = base[rng.integers(0, 400, 3000)]  # exact copies: ties
    cands[1::2] += rng.normal(0, 1e-9, cands[1::2].shape)  # near-ties: float64 decides them
    feas = rng.random(3000) < 0.9
    fi, ii = np.flatnonzero(feas), np.flatnonzero(~feas)
    for c in (cands, cands.astype(np.float32), cands[:300]):
        f, i = fi[fi < len(c)], ii[ii < len(c)]
        for n, lead in ((128, None), (128, rng.choice(f, 40, replace=False)), (len(c), None)):
            got = select_n(c, feas[: len(c)], n, lead=lead)
            start = None
            if lead is not None:
                pos = np.full(len(c), -1)
                pos[f] = np.arange(len(f))
                start = pos[lead][pos[lead] >= 0]
            want_f = f[_fps_reference(c[f], min(n, len(f)), start)]
            rest = n - len(want_f)
            want_i = i[_fps_reference(c[i], min(rest, len(i)))] if rest > 0 else i[:0]
            assert got.tolist() == np.concatenate([want_f, want_i]).tolist()


def test_small_selections_pick_as_numpys_loop_nan_included():
    # Below the size where the fused loop always ran, it runs where the coordinates are finite
    # (its picks are numpy's there) and numpy's loop runs where they are not (its NaN rule).
    rng = np.random.default_rng(8)
    for m, t, n in ((5, 1, 3), (60, 11, 8), (300, 31, 40)):
        tr = rng.normal(0, 4, (m // 2, t, 4))[rng.integers(0, m // 2, m)]  # copies: ties
        for start in (None, rng.choice(m, 3, replace=False)):
            assert farthest_point(tr, n, start=start).tolist() == _fps_reference(tr, n, start)
        bad = tr.copy()
        bad[m // 3, t // 2, 1] = np.nan
        assert farthest_point(bad, n).tolist() == _fps_reference(bad, n)
        bad[m // 3, t // 2, 1] = np.inf  # inf - inf: a NaN distance too
        bad[m // 4, t // 2, 1] = np.inf
        with np.errstate(invalid="ignore"):
            assert farthest_point(bad, n).tolist() == _fps_reference(bad, n)


# --- Mutation-testing follow-ups (mutmut 3 survivors in selection.py / _cover_kernel.py) ---
# Each test pins a behaviour a surviving mutant changed; see docs/testing.md for the list.


def test_sq_cap_is_the_exact_boundary_for_huge_and_subnormal_radii():
    # r·r overflows (huge r) or is a rounded subnormal (tiny r): the first loop must step down.
    import math
    import sys

    from trace_forecast.reasoning._cover_kernel import sq_cap

    assert sq_cap(1e200) == sys.float_info.max  # every finite squared distance is within it
    for r in (8.21712484869733e-162, 5.004505702567901e-161, 9.194805152769459e-160):
        assert math.sqrt(r * r) > r  # the case the downward step exists for
        s = sq_cap(r)
        assert math.sqrt(s) <= r < math.sqrt(math.nextafter(s, math.inf))


def test_no_waypoint_raises_numpys_error_in_every_within_radius_path():
    # T = 0: the kernels would call every pair "within" (no waypoint to exceed the radius); the
    # numpy reference raises instead, and all entry points keep that.
    from trace_forecast.reasoning.selection import thin

    empty = np.zeros((3, 0, 2))
    with pytest.raises(ValueError):
        supported_cover(empty, 1.0, 2)
    with pytest.raises(ValueError):
        thin(empty, 1.0, 2)
    with pytest.raises(ValueError):
        farthest_point(np.zeros((4, 0, 2)), 2)
    assert thin(empty, 1.0, 0).tolist() == []  # nothing asked: nothing computed, no error


def test_thin_with_a_negative_budget_returns_nothing():
    from trace_forecast.reasoning.selection import thin

    tr = _lines([0.0, 5.0, 10.0])
    assert thin(tr, 1.0, -1).tolist() == []
    assert supported_cover(tr, 1.0, -1).tolist() == []


def test_low_precision_input_is_measured_in_float64():
    # float16 squares overflow past 256 m; every path must convert to float64 first.
    from trace_forecast.reasoning.selection import thin

    tr = np.zeros((2, 1, 2), np.float16)
    tr[1, 0, 0] = 300.0
    assert thin(tr, 1000.0, 5).tolist() == [0]  # 300 m apart: within 1000 m
    assert supported_cover(tr, 1000.0, 5).tolist() == [0]
    # numpy's loop (an infinite coordinate sends it there): 400 m beats 100 m, inf beats both.
    fp = np.zeros((4, 1, 2), np.float16)
    fp[1:, 0, 0] = (100.0, 400.0, np.inf)
    with np.errstate(invalid="ignore"):
        assert farthest_point(fp, 3).tolist() == [0, 3, 2]
        assert farthest_point(fp, 3).tolist() == farthest_point(fp.astype(float), 3).tolist()


def test_numpys_loop_never_repicks_a_chosen_member_at_sub_metre_spacing():
    # Squared distances below 1 m² (an infinite member forces numpy's loop): the chosen ones'
    # marker must stay below every distance, or argmax picks a chosen member again.
    tr = np.zeros((5, 2, 2))
    tr[:4, :, 0] = np.array([0.0, 0.1, 0.2, 0.3])[:, None]
    tr[4, 1, 0] = np.inf
    with np.errstate(invalid="ignore"):
        got = farthest_point(tr, 4, start=np.array([0, 4]))
        assert got.tolist() == [0, 4, 3, 1] == _fps_reference(tr, 4, [0, 4])
        assert farthest_point(tr, 3).tolist() == [0, 4, 3]


def test_start_indices_come_back_as_ints_and_out_of_range_ones_raise():
    tr = _lines([0.0, 1.0, 3.0, 7.0, 12.0])
    got = farthest_point(tr, 2, start=np.array([3.0, 1.0]))
    assert got.tolist() == [3, 1] and got.dtype.kind == "i"
    assert farthest_point(tr, 3, start=[3.0, 1.0]).dtype.kind == "i"
    # An index past the end (or negative) must not reach the unchecked fused loop.
    for bad in ([0, 7], [0, 5], [-1]):
        with pytest.raises((IndexError, ValueError)):
            farthest_point(tr, 3, start=np.array(bad))


def test_select_n_accepts_float_lead_indices():
    tr = _lines([0.0, 1.0, 3.0, 7.0, 12.0])
    feas = np.array([True, True, False, True, True])
    want = select_n(tr, feas, 3, lead=np.array([3]))
    assert select_n(tr, feas, 3, lead=np.array([3.0])).tolist() == want.tolist()
    assert want[0] == 3


def test_large_selections_skip_nan_waypoints_at_the_size_threshold():
    # m·n = 20,000 exactly: the fused loop's NaN rule (a NaN waypoint never counts), not numpy's
    # (a NaN distance wins argmax). A copy of member 0 with one NaN waypoint is then at distance
    # 0 from it and never picked, so the picks are those without it.
    rng = np.random.default_rng(11)
    tr = rng.normal(0, 10, (200, 4, 2))
    tr[199] = tr[0]
    tr[199, 2, 1] = np.nan
    got = farthest_point(tr, 100)
    assert 199 not in got.tolist()
    assert got.tolist() == farthest_point(tr[:199], 100).tolist()


def test_a_large_selection_refuses_start_indices_out_of_range():
    # The fused loop (m · n >= 20,000) reads without bounds checks: a bad start is an error, as
    # numpy's loop raises for small selections, never an unchecked read.
    from trace_forecast.reasoning.selection import farthest_point

    traj = np.random.default_rng(0).normal(size=(400, 5, 2))
    for bad in ([400], [-1], [0, 10_000]):
        with pytest.raises(IndexError, match="start indices"):
            farthest_point(traj, 60, start=np.asarray(bad))
    assert len(farthest_point(traj, 60, start=np.asarray([399]))) == 60
