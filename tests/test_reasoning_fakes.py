"""Small, honest stand-ins for the stages the reasoning and bench tests compose.

They follow the contracts in core.py: a world model that really checks speed, curvature, the map
(bounds and the scenario's obstacles) and observation gates; an episode driven by the kinematic
model; a lattice Γ*; a sampling proposer; a control-perturbing critic. Tests import them to check
the strategies and the runner independently of the other stages. No tests live here.
"""

from __future__ import annotations

import io
import time
from types import SimpleNamespace

import numpy as np
import shapely

from trace_forecast.core import Observation, Proposal, StateEstimate, Usage, Verdict
from trace_forecast.reasoning.base import controls_of
from trace_forecast.scenario.registry import make_scenario
from trace_forecast.sim.kinematics import rollout, wrap_angle


class FakeWorld:
    """F: speed in limits, curvature within 1/r_min, footprint centre inside bounds and outside
    obstacles, and (with observations) within the gate of every observation on the grid."""

    def __init__(self, sc):
        self.sc = sc
        self.calls = 0

    def check(self, batch, t0_s, observations=None):
        self.calls += 1
        b = np.asarray(batch, float)
        B, T = b.shape[:2]
        sc, lim = self.sc, self.sc.limits
        bad = {}
        bad["kin.speed"] = (b[..., 3] > lim.max_speed_mps + 1e-6) | (
            b[..., 3] < lim.min_speed_mps - 1e-6
        )
        u = controls_of(b, sc.dt_s)
        curv = np.zeros((B, T), bool)
        curv[:, 1:] = np.abs(u[..., 1]) > lim.max_curvature_1pm * (1 + 1e-6) + 1e-9
        bad["kin.curvature"] = curv
        x0, y0, x1, y1 = sc.bounds
        bad["map.offroad"] = (
            (b[..., 0] < x0) | (b[..., 0] > x1) | (b[..., 1] < y0) | (b[..., 1] > y1)
        )
        col = np.zeros((B, T), bool)
        for poly in sc.obstacles:
            col |= shapely.contains_xy(poly, b[..., 0], b[..., 1])
        bad["map.collision"] = col
        obs_bad = np.zeros((B, T), bool)
        for o in observations or ():
            k = round((o.t_s - t0_s) / sc.dt_s)
            if 0 <= k < T and abs(t0_s + k * sc.dt_s - o.t_s) < 1e-6:
                d = np.hypot(b[:, k, 0] - o.xy[0], b[:, k, 1] - o.xy[1])
                gate = sc.spec.observation.gate_sigmas * max(o.sigma_m, 1e-3)
                obs_bad[:, k] |= d > gate
        bad["obs.inconsistent"] = obs_bad
        any_bad = np.zeros((B, T), bool)
        for v in bad.values():
            any_bad |= v
        feasible = ~any_bad.any(axis=1)
        first = np.where(feasible, -1, np.argmax(any_bad, axis=1))
        per = {c: v.any(axis=1) for c, v in bad.items()}
        reasons = [[c for c in per if per[c][i]] for i in range(B)]
        return Verdict(feasible, first, reasons)

    def feasible_mask(self, batch, t0_s, observations=None):
        """The world model's fast path contract: ``(feasible (B,), first violating step (B,))``."""
        v = self.check(batch, t0_s, observations)
        return v.feasible, v.first_violation_step


class FakeEpisode:
    """The target follows a gentle constant turn; observations every 4 steps with noise."""

    def __init__(self, sc, seed):
        self.sc = sc
        rng = np.random.default_rng(seed)
        lim = sc.limits
        s0 = sc.spec.target.initial
        init = np.array(
            [[s0.x, s0.y, np.radians(s0.heading_deg), min(s0.speed_mps, lim.max_speed_mps)]]
        )
        self.n_obs = 6
        self.every = 4
        n = self.every * (self.n_obs - 1) + sc.n_steps + 1
        u = np.zeros((1, n, 2))
        u[..., 1] = rng.uniform(-0.2, 0.2) * lim.max_curvature_1pm
        self.truth = rollout(init, u, sc.dt_s, lim)[0]
        self.times_s = np.arange(len(self.truth)) * sc.dt_s
        sig = sc.spec.observation.position_sigma_m
        self.observations = tuple(
            Observation(
                float(self.times_s[k]), tuple(self.truth[k, :2] + rng.normal(0, sig, 2)), sig
            )
            for k in range(0, self.every * self.n_obs, self.every)
        )
        self.update_times_s = [o.t_s for o in self.observations[1:]]
        self.observer = sc.observer
        self.target = "target"
        self.behaviour = "gentle-turn"
        self.rare = False

    def estimate(self, j):  # 0-based like sim.episode.Episode (0 is M1)
        i = j + 1
        a, b = self.observations[i - 1], self.observations[i]
        d = np.subtract(b.xy, a.xy)
        dt = b.t_s - a.t_s
        lim = self.sc.limits
        v = float(np.clip(np.hypot(*d) / dt, lim.min_speed_mps, lim.max_speed_mps))
        state = np.array([b.xy[0], b.xy[1], float(np.arctan2(d[1], d[0])), v])
        sig = b.sigma_m
        return StateEstimate(
            b.t_s, state, sig, float(2 * sig / max(np.hypot(*d), 1e-3)), 1.414 * sig / dt
        )

    def true_future(self, j):
        k = (j + 1) * self.every
        return self.truth[k : k + self.sc.n_steps + 1].copy()


def fake_ground_truth(sc, estimate, cache_dir=None):
    """A small lattice (3 accel × 5 curvature levels × 2 segments) from the estimate, filtered by F."""
    t = time.perf_counter()
    lim = sc.limits
    a = np.array([-1.0, 0.0, 1.0]) * lim.max_accel_mps2
    k = np.array([-1.0, -0.5, 0.0, 0.5, 1.0]) * lim.max_curvature_1pm
    ctrl = np.array(np.meshgrid(a, k, indexing="ij")).reshape(2, -1).T  # (15, 2)
    idx = np.array(np.meshgrid(*[np.arange(15)] * 2, indexing="ij")).reshape(2, -1).T
    per = np.array_split(np.arange(sc.n_steps), 2)
    piece = np.concatenate([np.full(len(p), i) for i, p in enumerate(per)])
    u = ctrl[idx][:, piece]
    init = np.repeat(np.asarray(estimate.state, float)[None], len(u), axis=0)
    traj = rollout(init, u, sc.dt_s, lim)
    traj = traj[FakeWorld(sc).check(traj, estimate.t_s).feasible]
    return SimpleNamespace(
        trajectories=traj, epsilon_m=sc.spec.evaluation.epsilon_m, seconds=time.perf_counter() - t
    )


class FakeProposer:
    """Samples k constant-control continuations; one of each answer breaks the speed limit (so the
    counts of rejected trajectories are exercised). Records every request it got."""

    name = "fake"

    def __init__(self, seed=0):
        self.seed = seed
        self.requests = []

    def propose(self, req):
        self.requests.append(req)
        sc = req.scenario
        lim = sc.limits
        rng = np.random.default_rng([self.seed, req.seed, req.round_index])
        n = req.k
        u = np.zeros((n, req.horizon_steps, 2))
        u[..., 0] = rng.uniform(-0.5, 0.5, (n, 1)) * lim.max_accel_mps2
        u[..., 1] = rng.uniform(-0.6, 0.6, (n, 1)) * lim.max_curvature_1pm
        start = np.repeat(np.asarray(req.node, float)[-1:], n, axis=0)
        out = rollout(start, u, sc.dt_s, lim)
        if n > 1:
            out[-1, 1:, 3] = lim.max_speed_mps * 1.5  # an implausible answer to be rejected
        return Proposal(out, "fake rationale", Usage(1, 100, 10 * n, 0.001), self.name)


class FakeCritic:
    """K = 4 counterfactuals per parent: the parent's controls with curvature and acceleration
    offsets, re-integrated from the parent's first state."""

    K = 4

    def counterfactuals(self, scenario, parents, t0_s, observations):
        p = np.asarray(parents, float)
        B, T = p.shape[:2]
        lim = scenario.limits
        u = controls_of(p, scenario.dt_s)
        offs = np.array([[0, 0.35], [0, -0.35], [0.5, 0.2], [-0.5, -0.2]])
        offs = offs * np.array([lim.max_accel_mps2, lim.max_curvature_1pm])
        uu = u[:, None] + offs[None, :, None, :]
        start = np.repeat(p[:, :1], self.K, axis=1).reshape(B * self.K, 4)
        out = rollout(start, uu.reshape(B * self.K, T - 1, 2), scenario.dt_s, lim)
        out[..., 2] = wrap_angle(out[..., 2])
        return out.reshape(B, self.K, T, 4)


def fake_render_scene(
    scenario,
    *,
    episode=None,
    update_index=None,
    hypotheses=None,
    verdicts=None,
    ground_truth=None,
    out=None,
    title=None,
    show_truth=False,
):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(1, 1))
    for h in [] if hypotheses is None else hypotheses:
        ax.plot(h[:, 0], h[:, 1], lw=0.5)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=40)
    plt.close(fig)
    if out is not None:
        with open(out, "wb") as f:
            f.write(buf.getvalue())
    return buf.getvalue()


def fake_render_grid(groups, *, title=None, out=None, **kw):
    """Fig. 4's grid from the fakes: every panel drawn by the fake renderer, the first one saved."""
    pngs = [
        fake_render_scene(p["scenario"], hypotheses=p.get("hypotheses")) for g in groups for p in g
    ]
    if out is not None:
        with open(out, "wb") as f:
            f.write(pngs[0])
    return pngs[0]


def fake_toolkit():
    """All fakes except the scenario registry and the metrics, which are the real ones."""
    from trace_forecast.bench.toolkit import Toolkit
    from trace_forecast.evaluate import metrics

    return Toolkit(
        make_scenario=make_scenario,
        world_model=FakeWorld,
        make_episode=FakeEpisode,
        ground_truth=fake_ground_truth,
        make_proposer=lambda spec, base_url=None, seed=0: FakeProposer(seed),
        load_critic=FakeCritic,
        metrics=metrics,
        render_scene=fake_render_scene,
        render_grid=fake_render_grid,
    )


FAKE_TOOLKIT = "test_reasoning_fakes:fake_toolkit"
