"""Training and evaluation data for the critic: randomised task variants, episodes and parents.

Variants perturb a built-in task's spec dict (obstacle and zone positions, lane / channel widths,
the target's initial state) and are re-validated with :func:`scenario.registry.load_spec`, so the
critic never trains on the evaluation geometry. Parents are the offline proposer's answers from
episode estimates when those modules are installed, plus noisy copies, plus random smooth control
sequences (the generator's typical shapes are covered either way). Every draw comes from one seed.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from importlib import resources
from typing import Any

import numpy as np
import yaml

from ..errors import ScenarioError
from ..scenario.registry import load_spec, resolve_id
from ..scenario.scenario import Scenario
from ..sim.kinematics import rollout
from .torch_kin import parent_controls

FAMILIES = ("T1", "T2", "T3", "T4", "T5")
TRAIN_SEED_BASE = 1_000_000  # episode seeds of the training data are in [1e6, 2e6)


@dataclass
class VariantData:
    """Parents of one scenario variant. ``parents (N, T, 4)``, ``t0_s (N,)``, ``observer_xy (N, T, 2)``."""

    scenario: Scenario
    family: str
    parents: np.ndarray
    t0_s: np.ndarray
    observer_xy: np.ndarray
    targets: np.ndarray | None = None  # (N, K, T, 2) verified alternatives, see targets.py
    target_mask: np.ndarray | None = None  # (N, K)
    # (t0 [s], the update's state estimate) of every episode update the parents start from
    estimates: tuple = ()


def builtin_spec_dict(family: str) -> dict[str, Any]:
    """The parsed YAML mapping of a built-in task (``T1`` … ``T5``)."""
    full = resolve_id(family)
    path = resources.files("trace_forecast.scenario") / "builtin" / f"{full}.yaml"
    return yaml.safe_load(path.read_text())


def _shift_shape(shape: dict[str, Any], d: np.ndarray) -> None:
    if "center" in shape:
        shape["center"] = [float(shape["center"][0] + d[0]), float(shape["center"][1] + d[1])]
    elif "exterior" in shape:
        shape["exterior"] = [[float(x + d[0]), float(y + d[1])] for x, y in shape["exterior"]]
        shape["holes"] = [
            [[float(x + d[0]), float(y + d[1])] for x, y in h] for h in shape.get("holes", [])
        ]


def perturb_spec(
    data: dict[str, Any], rng: np.random.Generator, scale: float = 1.0
) -> dict[str, Any]:
    """A randomised copy of a spec dict: shapes moved, lanes widened/narrowed, initial state jittered.

    ``scale`` multiplies every perturbation (0 returns an equal copy).
    """
    d = copy.deepcopy(data)
    xmin, ymin, xmax, ymax = d["map"]["bounds"]
    size = max(xmax - xmin, ymax - ymin)
    for layer in ("obstacles", "restricted"):
        for shape in d["map"].get(layer, []) or []:
            _shift_shape(shape, rng.normal(0.0, 0.03 * size * scale, 2))
            if "radius_m" in shape:
                shape["radius_m"] = float(shape["radius_m"] * (1 + scale * rng.uniform(-0.2, 0.2)))
    for lane in d["map"].get("lanes", []) or []:
        lane["width_m"] = float(lane["width_m"] * (1 + scale * rng.uniform(-0.15, 0.15)))
    ini = d["target"]["initial"]
    lim = d["target"]["limits"]
    reach = lim["max_speed_mps"] * d["horizon_s"]
    ini["x"] = float(ini["x"] + rng.normal(0, 0.03 * reach * scale))
    ini["y"] = float(ini["y"] + rng.normal(0, 0.03 * reach * scale))
    ini["heading_deg"] = float(ini["heading_deg"] + rng.normal(0, 6.0 * scale))
    v = ini["speed_mps"] * (1 + scale * rng.uniform(-0.25, 0.25))
    ini["speed_mps"] = float(np.clip(v, lim.get("min_speed_mps", 0.0), lim["max_speed_mps"]))
    return d


def make_variant(data: dict[str, Any], rng: np.random.Generator, name: str) -> Scenario:
    """A validated random variant of ``data``; falls back to smaller perturbations if one is invalid."""
    for scale in (1.0, 0.5, 0.25, 0.0):
        try:
            return Scenario(load_spec(perturb_spec(data, rng, scale), name), source=name)
        except ScenarioError:
            continue
    return Scenario(load_spec(data, name), source=name)


def smooth_controls(
    rng: np.random.Generator, n: int, n_steps: int, limits, max_segments: int = 4
) -> np.ndarray:
    """Random piecewise-constant controls ``(n, n_steps, 2)``: 1…max_segments levels per sequence."""
    seg = rng.integers(1, max_segments + 1, n)
    cuts = np.sort(rng.uniform(0, 1, (n, max_segments - 1)), axis=1)
    t = (np.arange(n_steps) + 0.5) / n_steps
    idx = (t[None, :, None] > cuts[:, None, :]).sum(-1)  # (n, T) segment index
    idx = np.minimum(idx, seg[:, None] - 1)
    # Magnitudes log-uniform over three decades: mostly gentle, sometimes at the limit.
    lv = rng.choice([-1.0, 1.0], (n, max_segments, 2)) * 10 ** rng.uniform(
        -3, 0, (n, max_segments, 2)
    )
    lv[..., 1] *= rng.uniform(0, 1, (n, max_segments)) < 0.7  # straight segments are common
    lv[..., 0] *= np.where(lv[..., 0] > 0, limits.max_accel_mps2, limits.max_decel_mps2)
    lv[..., 1] *= limits.max_curvature_1pm
    return np.take_along_axis(lv, idx[..., None].repeat(2, -1), axis=1)


def _episode_starts(sc: Scenario, rng: np.random.Generator, n_eps: int):
    """(initial states (S, 4), t0 (S,), estimates or None) from simulator episodes if available."""
    try:
        from ..sim.episode import make_episode
    except ImportError:
        make_episode = None
    starts, t0s, ests, eps = [], [], [], []
    if make_episode is not None:
        for _ in range(n_eps):
            # Training episodes use seeds >= TRAIN_SEED_BASE; evaluation uses smaller ones.
            ep = make_episode(sc, int(rng.integers(TRAIN_SEED_BASE, 2 * TRAIN_SEED_BASE)))
            for i in range(len(ep.update_times_s)):
                est = ep.estimate(i)
                starts.append(np.asarray(est.state, float))
                t0s.append(float(ep.update_times_s[i]))
                ests.append(est)
                eps.append((ep, i))
        return np.array(starts), np.array(t0s), ests, eps
    ini = sc.spec.target.initial
    s0 = np.array([ini.x, ini.y, np.radians(ini.heading_deg), ini.speed_mps])
    n = 5 * n_eps
    jit = np.array([0.5, 0.5, 0.05, 0.1]) * rng.normal(size=(n, 4))
    return s0 + jit, np.zeros(n), None, None


def _offline_parents(sc: Scenario, ests, eps, rng: np.random.Generator, k: int) -> list[np.ndarray]:
    try:
        from ..propose.backends.offline import OfflineProposer
    except ImportError:  # the proposer stage is not installed: random parents only
        return []
    prop = OfflineProposer(seed=int(rng.integers(2**31)))
    return [
        offline_parents(prop, sc, ep, i, k, int(rng.integers(2**31)))
        for _est, (ep, i) in zip(ests, eps, strict=True)
    ]


def offline_parents(prop, sc: Scenario, ep, i: int, k: int, seed: int) -> np.ndarray:
    """The offline proposer's ``k`` answers ``(<=k, T, 4)`` at update ``i`` of episode ``ep``."""
    from ..core import ProposalRequest

    est = ep.estimate(i)
    t0 = float(ep.update_times_s[i])
    req = ProposalRequest(
        scenario=sc,
        estimate=est,
        observer_state=sc.observer.states(t0),
        observations=tuple(ep.observations_until(i)),
        node=np.asarray(est.state, float)[None],
        t0_s=t0,
        k=k,
        horizon_steps=sc.n_steps,
        seed=seed,
    )
    tr = np.asarray(prop.propose(req).trajectories, float)
    return tr if len(tr) else np.zeros((0, sc.n_steps + 1, 4))


def variant_data(
    sc: Scenario,
    family: str,
    rng: np.random.Generator,
    n_eps: int = 2,
    per_start: int = 12,
    infeasible_share: float = 0.2,
) -> VariantData:
    """Parents for one variant: offline-proposer answers (+ control noise) and random smooth ones."""
    starts, t0s, ests, eps = _episode_starts(sc, rng, n_eps)
    T = sc.n_steps
    lim = sc.limits
    chunks, chunk_t0 = [], []
    if ests is not None:
        for tr, t0 in zip(_offline_parents(sc, ests, eps, rng, per_start), t0s, strict=False):
            if len(tr) == 0 or tr.shape[1] != T + 1:
                continue
            u = parent_controls(tr, sc.dt_s)
            u = u + rng.normal(0, 0.1, u.shape) * [lim.max_accel_mps2, lim.max_curvature_1pm]
            chunks += [tr, rollout(tr[:, 0], u, sc.dt_s, lim)]
            chunk_t0 += [np.full(len(tr), t0)] * 2
    # Oversample random parents 8x; the surrogate filter below keeps mostly plausible ones.
    rep = np.repeat(np.arange(len(starts)), 8 * per_start)
    u = smooth_controls(rng, len(rep), T, lim)
    chunks.append(rollout(starts[rep], u, sc.dt_s, lim))
    chunk_t0.append(t0s[rep])
    parents = np.concatenate(chunks)
    t0 = np.concatenate(chunk_t0)
    times = t0[:, None] + sc.dt_s * np.arange(T + 1)
    obs_xy = sc.observer.states(times)[..., :2]
    keep = _mostly_feasible(sc, parents, obs_xy, rng, infeasible_share)
    return VariantData(
        sc,
        family,
        parents[keep],
        t0[keep],
        obs_xy[keep],
        estimates=tuple(zip(t0s.tolist(), ests, strict=True)) if ests is not None else (),
    )


def _mostly_feasible(
    sc: Scenario, parents: np.ndarray, obs_xy: np.ndarray, rng: np.random.Generator, share: float
) -> np.ndarray:
    """Indices of the parents the surrogate calls feasible, plus ``share`` of the others.

    A generator's answers are mostly plausible; random control sequences mostly leave the map. The
    critic should learn on the former and still see some broken parents it can repair.
    """
    import torch

    from .loss import feasibility_loss, scene_tensors

    st = scene_tensors(sc)
    with torch.no_grad():
        f = feasibility_loss(
            st,
            torch.from_numpy(parents.astype(np.float32)),
            observer_xy=torch.from_numpy(obs_xy.astype(np.float32)),
        ).numpy()
    ok = np.flatnonzero(f <= 1e-6)
    bad = np.flatnonzero(f > 1e-6)
    n_bad = min(len(bad), max(int(share / (1 - share) * len(ok)), 64 - len(ok), 0))
    return np.sort(np.r_[ok, rng.choice(bad, n_bad, replace=False)]).astype(int)
