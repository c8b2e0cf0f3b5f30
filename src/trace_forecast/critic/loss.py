"""The critic's training loss terms (paper §IV-B: L = α·L_feas + β·L_div), differentiable in torch.

L_feas is a smooth surrogate of the world model's F on the waypoints of Ξ*: Huber-squared hinges on
the footprint's signed distance to the navigable boundary, obstacles and restricted zones (sampled
from the scenario raster at the footprint's corners, edge midpoints and centre), on speed outside
the limits, on distance from the observations beyond their gate, and on the rules that apply
(parameters as :func:`trace_forecast.world.rules.rule_params` reads them):

* ``sep.observer``: centre distance to the observer below ``min_sep_m`` (``colreg.r13``, keep
  clear while overtaking, is approximated by raising it to ``clear_m``);
* ``road.wrong_way`` / ``road.oncoming_lane``: inside a directed lane and agreeing with none of
  the lanes there (the checker's ``max_contraflow_s`` allowance is not reproduced);
* ``colreg.r9``: in a two-way channel, the centre beyond ``port_tolerance_m`` on the port half;
* ``colreg.r14`` / ``colreg.r17``: net turn to port beyond ``max_port_deg`` up to the closest
  approach; r14 also passes port to port. Applied whenever the rule is (conservative: the
  checker's encounter classification is not reproduced).

``colreg.r15`` has no surrogate: the exact checker filters it. Acceleration and curvature need
none: Ξ* comes out of the kinematic model. L_div rewards each head's max-over-time distance from
the parent up to a margin (in units of the task's ε) and its distance to the nearest other head
or the parent, so the K heads do not collapse onto one manoeuvre (they did, onto "stop", with a
mean pairwise term). The fit term to verified alternatives is in :mod:`.targets`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch.nn import functional as F


@dataclass
class SceneTensors:
    """What the surrogate needs of one scenario, as tensors (built once per scenario)."""

    grid: torch.Tensor  # (8, H, W), see raster.CHANNELS
    extent: tuple[float, float, float, float]
    limits: object
    footprint: tuple[float, float]
    rule_ids: tuple[str, ...]
    params: dict[str, dict[str, float]]  # rule id → parameters, defaults filled in
    epsilon_m: float
    dt_s: float


def _rule_params(scenario) -> dict[str, dict[str, float]]:
    """Rule parameters as the world model reads them (its defaults filled in)."""
    try:
        from ..world.rules import rule_params
    except ImportError:  # world model not installed: the file's own values
        return {r.id: dict(r.params) for r in scenario.rules}
    return rule_params(scenario)


def scene_tensors(scenario) -> SceneTensors:
    """The (cached) tensors of ``scenario``'s raster and rules."""
    from .raster import SCENE_CACHE, scenario_raster

    def build() -> SceneTensors:
        r = scenario_raster(scenario)
        return SceneTensors(
            grid=torch.from_numpy(r.grid),
            extent=r.extent,
            limits=scenario.limits,
            footprint=scenario.footprint,
            rule_ids=tuple(x.id for x in scenario.rules),
            params=_rule_params(scenario),
            epsilon_m=float(scenario.spec.evaluation.epsilon_m),
            dt_s=scenario.dt_s,
        )

    return SCENE_CACHE.get(scenario, "critic_scene_tensors", build)


def sample_grid(st: SceneTensors, xy: torch.Tensor) -> torch.Tensor:
    """Bilinear raster samples at map points ``(..., 2)`` [m] → ``(..., 8)``."""
    xmin, ymin, xmax, ymax = st.extent
    shp = xy.shape[:-1]
    g = xy.reshape(1, -1, 1, 2)
    g = torch.stack(
        [2 * (g[..., 0] - xmin) / (xmax - xmin) - 1, 2 * (g[..., 1] - ymin) / (ymax - ymin) - 1], -1
    )
    out = F.grid_sample(
        st.grid.to(device=xy.device, dtype=xy.dtype)[None],
        g,
        mode="bilinear",
        padding_mode="border",
        align_corners=True,
    )
    return out[0, :, :, 0].T.reshape(*shp, st.grid.shape[0])


def footprint_points(states: torch.Tensor, length_m: float, width_m: float) -> torch.Tensor:
    """Corners, edge midpoints and centre of the footprint: ``(..., 4)`` → ``(..., 9, 2)`` [m]."""
    kw = {"dtype": states.dtype, "device": states.device}
    lx = torch.tensor([1, -1, -1, 1, 1, 0, -1, 0, 0], **kw) * length_m / 2
    ly = torch.tensor([1, 1, -1, -1, 0, 1, 0, -1, 0], **kw) * width_m / 2
    c, s = torch.cos(states[..., 2:3]), torch.sin(states[..., 2:3])
    px = states[..., 0:1] + lx * c - ly * s
    py = states[..., 1:2] + lx * s + ly * c
    return torch.stack([px, py], dim=-1)


def feasibility_terms(
    st: SceneTensors,
    states: torch.Tensor,
    observer_xy: torch.Tensor | None = None,
    obs_targets: tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None = None,
    margin_m: float | None = None,
    hinge_linear: float = 0.0,
    axis_only: bool = False,
) -> dict[str, torch.Tensor]:
    """Per-trajectory surrogate violations ``{name: (N,)}``, 0 where the surrogate sees none.

    Args:
        states: ``(N, T, 4)`` Ξ* in the map frame.
        observer_xy: ``(N, T, 2)`` observer positions at the same times [m].
        obs_targets: (step index ``(M,)`` long, position ``(M, 2)`` [m], gate radius ``(M,)`` [m])
            of observations inside the time grid, shared by all N.
        margin_m: clearance demanded beyond the exact limits (default 10 % of the footprint width).
        hinge_linear: weight of a linear part of each hinge (``r² + w·r`` near the limit): with it
            a small violation has a gradient of its own instead of vanishing at the limit.
        axis_only: sample the map at 3 points on the long axis (front, centre, rear) with the
            half-width added to the margin, instead of 9 footprint points: 3x cheaper, for
            :func:`screen_mask`.
    """
    L, W = st.footprint
    m = 0.1 * W if margin_m is None else margin_m
    lim = st.limits
    if axis_only:
        # Front, rear, centre (centre last, as in footprint_points); the half-width moves into the
        # map margin, so the lateral edges are still kept clear.
        c, s = torch.cos(states[..., 2:3]), torch.sin(states[..., 2:3])
        lx = torch.tensor([L / 2, -L / 2, 0.0], dtype=states.dtype, device=states.device)
        pts = torch.stack([states[..., 0:1] + lx * c, states[..., 1:2] + lx * s], dim=-1)
        map_m = m + W / 2
    else:
        pts = footprint_points(states, L, W)  # (N, T, 9, 2)
        map_m = m
    smp = sample_grid(st, pts)  # (N, T, P, 8)
    centre = smp[:, :, -1]
    unit = W  # normalise lengths so the terms are comparable across domains

    def hinge(x: torch.Tensor) -> torch.Tensor:  # (N, T, ...) → (N,)
        # Squared hinge near the limit, linear beyond one footprint width (Huber): a parent far
        # off the map must not swamp the batch.
        r = F.relu(x) / unit
        return (torch.where(r < 1, r * r, 2 * r - 1) + hinge_linear * r).flatten(1).sum(1)

    terms = {
        "map.offroad": hinge(map_m - smp[..., 0]),
        "map.collision": hinge(map_m - smp[..., 1]),
        "map.restricted": hinge(map_m - smp[..., 2]),
        "kin.speed": hinge((states[..., 3] - lim.max_speed_mps) * st.dt_s)
        + hinge((lim.min_speed_mps - states[..., 3]) * st.dt_s),
    }
    h = states[..., 2]
    hc, hs = torch.cos(h), torch.sin(h)
    P = st.params
    if observer_xy is not None and ("sep.observer" in P or "colreg.r13" in P):
        # r13 (keep clear while overtaking) is approximated by a larger separation.
        sep = max(
            P.get("sep.observer", {}).get("min_sep_m", 0.0),
            P.get("colreg.r13", {}).get("clear_m", 0.0),
        )
        d = torch.linalg.norm(states[..., :2] - observer_xy, dim=-1)
        terms["sep.observer"] = hinge(sep + m - d)
    if "road.wrong_way" in P or "road.oncoming_lane" in P:
        # Contraflow: inside a directed lane and agreeing with none of the lanes there.
        a1 = hc * centre[..., 4] + hs * centre[..., 5]
        a2 = torch.where(
            centre[..., 6] > 0.5, hc * centre[..., 7] + hs * centre[..., 8], -torch.ones_like(a1)
        )
        terms["road.wrong_way"] = hinge(centre[..., 3] * (0.05 - torch.maximum(a1, a2)) * L)
    if "colreg.r9" in P:
        along = hc * centre[..., 10] + hs * centre[..., 11]
        port = centre[..., 12] * torch.where(along >= 0, 1.0, -1.0)  # [m] + on the port half
        tol = P["colreg.r9"].get("port_tolerance_m", 0.0)
        terms["colreg.r9"] = hinge(centre[..., 9] * (port - tol + m))
    if observer_xy is not None and ("colreg.r14" in P or "colreg.r17" in P):
        terms.update(_port_turn_terms(states, observer_xy, P, hinge, L, m))
    if obs_targets is not None and len(obs_targets[0]):
        idx, z, gate = obs_targets
        d = torch.linalg.norm(states[:, idx, :2] - z, dim=-1)
        terms["obs.inconsistent"] = hinge(d - gate)
    return terms


def _port_turn_terms(states, observer_xy, P, hinge, length_m: float, margin_m: float) -> dict:
    """r14 / r17: no net turn to port beyond ``max_port_deg`` up to the closest approach; r14 also
    passes port to port (observer on the target's port side at the CPA). The encounter test of
    the checker (range, sectors, CPA) is not reproduced: the surrogate applies whenever the rule
    does, which is conservative."""
    T = states.shape[1]
    d = torch.linalg.norm(states[..., :2] - observer_xy, dim=-1)
    kcpa = d.detach().argmin(dim=1)  # (N,)
    ks = torch.arange(T, device=states.device)
    dh = torch.remainder(states[:, 1:, 2] - states[:, :-1, 2] + np.pi, 2 * np.pi) - np.pi
    cum = torch.cat([torch.zeros_like(dh[:, :1]), torch.cumsum(dh, dim=1)], dim=1)
    before = (ks[None] <= kcpa[:, None]).to(states.dtype)
    out = {}
    for rid in ("colreg.r14", "colreg.r17"):
        if rid in P:
            lim = np.radians(P[rid].get("max_port_deg", 5.0)) - 0.02
            out[rid] = hinge(before * (cum - lim) * length_m)
    if "colreg.r14" in P:
        i = torch.arange(len(states), device=states.device)
        rel = observer_xy[i, kcpa] - states[i, kcpa, :2]
        h = states[i, kcpa, 2]
        left = -torch.sin(h) * rel[:, 0] + torch.cos(h) * rel[:, 1]  # [m], + observer to port
        inner = ((kcpa > 0) & (kcpa < T - 1)).to(states.dtype)
        out["colreg.r14.cpa"] = hinge((inner * (margin_m - left))[:, None])
    return out


def screen_mask(
    st: SceneTensors, states: torch.Tensor, observer_xy: torch.Tensor, stride: int = 5
) -> torch.Tensor:
    """``(N,)`` bool: the surrogate sees no violation on every ``stride``-th waypoint (and the
    last), with no extra margin and the map sampled on the long axis. A cheap pre-filter for the
    critic's own draws (:meth:`~trace_forecast.critic.inference.CounterfactualCritic.counterfactuals`);
    the exact world model still decides."""
    T = states.shape[1]
    ts = torch.arange(T - 1, -1, -stride, device=states.device).flip(0)
    terms = feasibility_terms(
        st, states[:, ts], observer_xy=observer_xy[:, ts], margin_m=0.0, axis_only=True
    )
    # r14's CPA side needs every waypoint's distance; the strided copy is close enough here.
    return torch.stack(list(terms.values())).sum(0) <= 0.0


def feasibility_loss(st: SceneTensors, states: torch.Tensor, **kw) -> torch.Tensor:
    """Sum of :func:`feasibility_terms` per trajectory ``(N,)``."""
    return torch.stack(list(feasibility_terms(st, states, **kw).values())).sum(0)


def diversity_loss(
    parents_xy: torch.Tensor,
    children_xy: torch.Tensor,
    margin_m: float,
    head_weight: float,
    batch_weight: float = 0.0,
) -> torch.Tensor:
    """−(mean capped distance from the parent + head_weight · mean capped nearest-neighbour distance
    + batch_weight · :func:`batch_spread`).

    The second term is each head's distance to the nearest of {its parent, the other heads}: it is
    zero when heads coincide (all "stop"), so it rewards K *different* alternatives, each a new tube
    of Γ*, which is what novel coverage counts.

    Args:
        parents_xy: ``(B, T, 2)``; children_xy: ``(B, K, T, 2)`` [m]. Distances are max over time,
            the same measure coverage uses, capped at ``margin_m``.
    """
    d_par = torch.linalg.norm(children_xy - parents_xy[:, None], dim=-1).amax(-1)  # (B, K)
    r_par = torch.clamp(d_par / margin_m, max=1.0).mean()
    K = children_xy.shape[1]
    if K < 2:
        return -(1 + head_weight) * r_par
    diff = children_xy[:, :, None] - children_xy[:, None]  # (B, K, K, T, 2)
    d_kk = torch.sqrt((diff * diff).sum(-1) + 1e-9).amax(-1)
    eye = torch.eye(K, dtype=torch.bool, device=d_kk.device)
    d_kk = d_kk.masked_fill(eye, float("inf"))
    nn = torch.minimum(d_kk.amin(-1), d_par)
    r_nn = torch.clamp(nn / margin_m, max=1.0).mean()
    out = -(r_par + head_weight * r_nn)
    if batch_weight > 0 and children_xy.shape[0] > 1:
        out = out - batch_weight * batch_spread(parents_xy, children_xy, margin_m)
    return out


def batch_spread(
    parents_xy: torch.Tensor, children_xy: torch.Tensor, margin_m: float, stride: int = 3
) -> torch.Tensor:
    """Mean capped distance of each counterfactual to the nearest *other* trajectory of the batch
    (every parent, every other parent's heads, its own other heads), in [0, 1].

    Novel coverage counts a Γ* member once, so a counterfactual inside another parent's tube, or
    inside another parent's counterfactual's tube, adds nothing. Trained on batches of similar
    parents (one update's answers), this is the term that makes the heads of similar parents differ.
    The max over time is taken every ``stride`` waypoints (the last one included): the all-pairs
    tensor is ``(B·K, B·K + B, T / stride, 2)``, and at full resolution it tripled the step time.
    """
    B, K, T, _ = children_xy.shape
    ts = torch.arange(T - 1, -1, -stride, device=children_xy.device).flip(0)
    flat = children_xy[:, :, ts].reshape(B * K, len(ts), 2)
    allx = torch.cat([flat, parents_xy[:, ts]], dim=0)  # (B*K + B, T', 2)
    diff = flat[:, None] - allx[None]
    d = torch.sqrt((diff * diff).sum(-1).amax(-1) + 1e-9)  # (B*K, B*K + B)
    n = B * K
    self_mask = torch.zeros_like(d, dtype=torch.bool)
    self_mask[torch.arange(n), torch.arange(n)] = True
    d = d.masked_fill(self_mask, float("inf"))
    return torch.clamp(d.amin(-1) / margin_m, max=1.0).mean()


def observation_targets(
    observations, t0_s: float, dt_s: float, n_points: int, gate_sigmas: float
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Observations that fall on the time grid ``t0 + k dt`` (k < n_points), nearest waypoint."""
    idx, z, gate = [], [], []
    for o in observations or ():
        k = (o.t_s - t0_s) / dt_s
        if -1e-6 <= k <= n_points - 1 + 1e-6:
            idx.append(round(k))
            z.append(o.xy)
            gate.append(gate_sigmas * o.sigma_m)
    return (
        torch.tensor(idx, dtype=torch.long),
        torch.tensor(np.asarray(z, dtype=np.float32).reshape(-1, 2)),
        torch.tensor(gate, dtype=torch.float32),
    )
