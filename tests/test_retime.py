"""Re-timing (TRACE's along-track exploration): the same path, another speed profile."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from trace_forecast.kinematics import invert, rollout
from trace_forecast.reasoning._retime import retime, speed_profiles
from trace_forecast.scenario.scenario import Limits

DT = 0.25
LIM = Limits(
    max_speed_mps=15.0,
    min_speed_mps=0.0,
    max_accel_mps2=3.0,
    max_decel_mps2=3.0,
    min_turn_radius_m=5.0,
    max_yaw_rate_radps=0.6,
)


def _bases(n: int = 40, t: int = 30, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    x0 = np.column_stack(
        [rng.uniform(-5, 5, n), rng.uniform(-5, 5, n), rng.uniform(-3, 3, n), rng.uniform(2, 10, n)]
    )
    u = np.stack([rng.uniform(-2, 2, (n, t)), rng.uniform(-0.04, 0.04, (n, t))], axis=-1)
    return rollout(x0, u, DT, LIM)


def _numpy_retime(base, accel, dt, lim, pick):
    """The definition in numpy: speeds clipped as the rollout clips them, the base's heading
    interpolated at the new arc lengths (clamped to the path), then the rollout of the controls."""
    kb = invert(base, dt)[..., 1]
    vb = base[..., 3]
    sb = 0.5 * (vb[:, :-1] + vb[:, 1:]) * dt
    S = np.concatenate([np.zeros((len(base), 1)), np.cumsum(sb, 1)], 1)
    H = np.concatenate([np.zeros((len(base), 1)), np.cumsum(kb * sb, 1)], 1)
    a = np.clip(accel, -lim.max_decel_mps2, lim.max_accel_mps2)
    v = [base[pick, 0, 3]]
    for k in range(accel.shape[1]):
        v.append(np.clip(v[-1] + a[:, k] * dt, lim.min_speed_mps, lim.max_speed_mps))
    v = np.stack(v, 1)
    s = 0.5 * (v[:, :-1] + v[:, 1:]) * dt
    Sn = np.concatenate([np.zeros((len(v), 1)), np.cumsum(s, 1)], 1)
    Hn = np.stack([np.interp(np.minimum(Sn[i], S[p, -1]), S[p], H[p]) for i, p in enumerate(pick)])
    kap = np.where(s > 1e-9, np.diff(Hn, axis=1) / np.maximum(s, 1e-9), 0.0)
    u = np.stack([np.diff(v, axis=1) / dt, kap], -1)
    return rollout(base[pick, 0], u, dt, lim)


def test_the_kernel_equals_the_numpy_definition():
    base = _bases(n=20, seed=7)
    base[3, 12:18, 3] = 0.0  # a stop inside a path (zero-length steps)
    rng = np.random.default_rng(8)
    pick = rng.integers(0, 20, 300)
    acc = speed_profiles(rng, 300, 30, 1.5 * LIM.max_accel_mps2)
    acc[:50] = -4.0  # below the speed bound
    acc[50:100] = 4.0  # above it
    pick[:20] = 3
    np.testing.assert_allclose(
        retime(base, acc, DT, LIM, pick), _numpy_retime(base, acc, DT, LIM, pick), atol=1e-9
    )


def test_its_own_speeds_give_the_base_back():
    base = _bases()
    same = retime(base, invert(base, DT)[..., 0], DT, LIM)
    np.testing.assert_allclose(same, base, atol=1e-8)


def test_a_faster_drive_of_an_arc_stays_on_its_circle_then_goes_straight():
    # A circle of radius 40 m at 5 m/s for 30 steps (37.5 m of arc); driven at 8 m/s it reaches
    # the arc's end after about 5 s and must go on straight along the end's tangent.
    r, v0, t = 40.0, 5.0, 30
    # A second base after it: a query past the first path's end must not read the next row.
    x0 = np.array([[0.0, 0.0, 0.0, v0], [0.0, 0.0, 1.0, v0]])
    base = rollout(x0, np.tile([[0.0, 1 / r]], (2, t, 1)) * [[[1, 1]], [[1, -3]]], DT, LIM)
    acc = np.zeros((2, t))
    acc[0, :4] = 5.0  # clipped to 3 m/s²: 5 -> 8 m/s in the first second
    fast = retime(base, acc, DT, LIM)[0]
    assert fast[-1, 3] == pytest.approx(8.0)
    arc_len = v0 * DT * t
    s = np.concatenate([[0.0], np.cumsum(0.5 * (fast[:-1, 3] + fast[1:, 3]) * DT)])
    on_arc = s <= arc_len - 1e-9
    centre = np.array([0.0, r])
    np.testing.assert_allclose(np.linalg.norm(fast[on_arc, :2] - centre, axis=1), r, atol=1e-6)
    after = s >= arc_len + 1e-9
    assert after.sum() >= 5
    end_heading = base[0, -1, 2]
    np.testing.assert_allclose(fast[after, 2], end_heading, atol=1e-9)
    # Straight: every later step moves along the end heading.
    d = np.diff(fast[np.flatnonzero(after)[0] :, :2], axis=0)
    np.testing.assert_allclose(np.arctan2(d[:, 1], d[:, 0]), end_heading, atol=1e-9)


def test_speeds_follow_the_profile_within_the_speed_bounds():
    base = _bases(n=30)
    acc = speed_profiles(np.random.default_rng(1), 30, 30, 1.5 * LIM.max_accel_mps2)
    out = retime(base, acc, DT, LIM)
    v = base[:, 0, 3].copy()
    for k in range(30):
        a = np.clip(acc[:, k], -LIM.max_decel_mps2, LIM.max_accel_mps2)
        v = np.clip(v + a * DT, LIM.min_speed_mps, LIM.max_speed_mps)
        np.testing.assert_allclose(out[:, k + 1, 3], v, atol=1e-9)


def test_pick_drives_the_chosen_base_from_its_own_start():
    base = _bases(n=5)
    acc = np.zeros((3, 30))
    pick = np.array([4, 0, 4])
    out = retime(base, acc, DT, LIM, pick)
    assert out.shape == (3, 31, 4)
    np.testing.assert_array_equal(out[:, 0], base[pick, 0])
    # The same base and profile twice: the same trajectory.
    np.testing.assert_allclose(out[0], out[2])


def test_speed_profiles_are_three_pieces_within_the_range_both_ways():
    a = speed_profiles(np.random.default_rng(2), 4000, 30, 3.0)
    assert a.shape == (4000, 30)
    assert np.all(np.abs(a) <= 3.0)
    pieces = 1 + (np.diff(a, axis=1) != 0).sum(axis=1)
    assert pieces.max() == 3 and pieces.min() >= 1
    assert abs(a.mean()) < 0.05 and (a > 2.0).mean() > 0.1 and (a < -2.0).mean() > 0.1


def test_trace_re_times_its_candidates_and_drives_the_faster_futures():
    # T5 (a junction): the tree's candidates crowd where it braked, and control perturbations of
    # a fast path leave the road; re-timing the most distinct candidates adds the futures that
    # keep or gain speed along a feasible path. The same update with and without it.
    from trace_forecast import make_episode, make_proposer
    from trace_forecast.bench.episode import episode_contexts
    from trace_forecast.reasoning import make_strategy
    from trace_forecast.scenario import make_scenario
    from trace_forecast.world import WorldModel

    sc = make_scenario("T5")
    world = WorldModel(sc)
    ctx = episode_contexts(sc, make_episode(sc, 0), seed=3, n_updates=1, world=world)[0]
    out = {}
    for n in (0, 2048):
        strat = make_strategy(
            "trace-nocritic", world=world, proposer=make_proposer("offline"), retime=n
        )
        r = strat.update(ctx)
        out[n] = (r, r.hypotheses[r.feasible])
    r0, h0 = out[0]
    r1, h1 = out[2048]
    assert "retime_checked" not in r0.extra
    assert r1.extra["retime_checked"] == 2048 and 0 < r1.extra["retimed"] <= 2048
    assert r1.generated == r0.generated + 2048
    # Every output is feasible for the world model, and the along-track spread grows: the
    # output's 90th-percentile final speed rises.
    assert world.check(h1, ctx.t0_s).feasible.all()
    assert np.percentile(h1[:, -1, 3], 90) > np.percentile(h0[:, -1, 3], 90) + 1.0


def test_trace_re_times_distinct_bases_not_the_crowd(monkeypatch):
    # 500 copies of one candidate and 10 distinct ones: the bases are the distinct ones (and the
    # crowd once), not a uniform draw that would be almost all copies.
    import trace_forecast.reasoning._retime as rt

    seen = {}
    real = rt.retime

    def spy(bases, accel, dt_s, limits, pick=None):
        seen["bases"] = bases
        return real(bases, accel, dt_s, limits, pick)

    monkeypatch.setattr(rt, "retime", spy)
    distinct = _bases(n=10, seed=5)
    crowd = np.repeat(_bases(n=1, seed=6), 500, axis=0)
    out, _ = _retimed_of(np.concatenate([crowd, distinct]), retime=64, retime_bases=11)
    assert len(out) == 64
    b = seen["bases"]
    for d in distinct:
        assert np.any(np.all(b == d, axis=(1, 2)))
    assert np.all(b == crowd[0], axis=(1, 2)).sum() == 1


def _dist_to_polyline(p: np.ndarray, line: np.ndarray) -> np.ndarray:
    """``p (M, 2)`` to the polyline ``line (L, 2)``: the distance [m] of each point."""
    a, b = line[:-1], line[1:]
    ab = b - a
    t = np.clip(
        ((p[:, None] - a[None]) * ab[None]).sum(-1) / np.maximum((ab**2).sum(-1), 1e-18), 0, 1
    )
    q = a[None] + t[..., None] * ab[None]
    return np.linalg.norm(p[:, None] - q, axis=-1).min(1)


def test_a_re_timed_path_stays_on_its_base_through_a_stop_and_the_speed_bounds():
    # The base turns left, brakes to a stop, waits, then drives off turning right: zero-length
    # steps inside the path. Re-timed at constant speed, and with a profile that brakes below
    # zero and then speeds up past the maximum, every point stays on the base's path (within the
    # chords' sagitta, 2 cm here), and a second base after it is never read.
    t = 40
    u = np.zeros((2, t, 2))
    u[0, :10] = [0.0, 1 / 30]
    u[0, 10:14] = [-5.0 / (4 * DT), 1 / 30]
    u[0, 20:] = [1.5, -1 / 20]
    u[1] = [0.5, 0.1]
    x0 = np.array([[0.0, 0.0, 0.0, 5.0], [50.0, 50.0, 2.0, 3.0]])
    lim = dataclasses.replace(LIM, max_accel_mps2=10.0, max_decel_mps2=10.0, max_speed_mps=7.0)
    base = rollout(x0, u, DT, lim)
    assert np.sum(base[0, 1:, 3] + base[0, :-1, 3] == 0) >= 5  # the stop
    total = 0.5 * (base[0, :-1, 3] + base[0, 1:, 3]).sum() * DT
    for acc in (np.full((1, t), 0.0), np.r_[np.full(8, -8.0), np.full(t - 8, 8.0)][None]):
        start = base[:1, 0].copy()
        out = retime(np.concatenate([base[:1], base[1:]]), acc, DT, lim, np.array([0]))[0]
        s = np.concatenate([[0.0], np.cumsum(0.5 * (out[:-1, 3] + out[1:, 3]) * DT)])
        on = s <= total
        assert on.sum() >= 10
        np.testing.assert_array_equal(out[0], start[0])
        d = _dist_to_polyline(out[on, :2], base[0, :, :2])
        assert d.max() < 0.05, d.max()
        assert out[:, 3].min() >= 0.0 and out[:, 3].max() <= 7.0


def test_empty_and_single_profiles():
    base = _bases(n=3)
    assert retime(base, np.zeros((0, 30)), DT, LIM, np.zeros(0, int)).shape == (0, 31, 4)
    one = retime(base[:1], invert(base[:1], DT)[..., 0], DT, LIM)
    np.testing.assert_allclose(one, base[:1], atol=1e-8)


def test_speed_profiles_have_three_distinct_pieces_almost_always():
    a = speed_profiles(np.random.default_rng(3), 4000, 30, 3.0)
    pieces = 1 + (np.diff(a, axis=1) != 0).sum(axis=1)
    assert (pieces == 3).mean() > 0.85
    assert (a[:, 0] != a[:, -1]).mean() > 0.85  # the last piece is not the first one again


def _retimed_of(base, **kw):
    from types import SimpleNamespace

    from trace_forecast import make_scenario
    from trace_forecast.reasoning.trace import TRACE

    class World:
        def check(self, batch, t0_s, observations=None):
            return SimpleNamespace(feasible=np.ones(len(batch), bool))

    strat = TRACE(World(), None, None, **kw)
    strat._acc = {"extra": {}, "generated": 0, "rejected": 0}
    ctx = SimpleNamespace(scenario=make_scenario("T5"), seed=0, update_index=1, t0_s=0.0)
    return strat._retimed(ctx, base), strat._acc


def test_every_base_is_driven_and_one_sample_or_one_candidate_is_enough():
    base = _bases(n=4, seed=9)
    out, acc = _retimed_of(base, retime=400, retime_bases=4)
    assert len(out) == 400 and acc["generated"] == 400 and acc["extra"]["retimed"] == 400
    starts = {tuple(s) for s in out[:, 0]}
    assert starts == {tuple(s) for s in base[:, 0]}  # the first base too
    one, _ = _retimed_of(base, retime=1, retime_bases=4)
    assert len(one) == 1
    single, _ = _retimed_of(base[:1], retime=8, retime_bases=4)
    assert len(single) == 8
    np.testing.assert_array_equal(single[:, 0], np.repeat(base[:1, 0], 8, axis=0))
    none, acc0 = _retimed_of(base, retime=0)
    assert len(none) == 0 and acc0["generated"] == 0 and "retimed" not in acc0["extra"]
