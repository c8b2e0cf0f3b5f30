"""``trace-forecast critic eval``: the critic against a random perturbation baseline, per task.

Held-out episodes of the built-in tasks (seeds ``EVAL_SEED_BASE + i``, disjoint from the training
seeds, on the evaluation geometry the critic never trained on). At each evaluated update the offline
proposer answers ``parents_per_update`` parents; the critic makes K counterfactuals of each, the
baseline perturbs the same parents at random with the same number of samples (latent control
offsets ~ N(0, σ²) held over three random segments, at each σ in ``BASELINE_SIGMAS``, best kept, through the same kinematic rollout, so both
are kinematically feasible and differ only in where they go). The exact world model judges both.

Per task: ``accept_rate`` (accepted / generated), ``accept_rate_feasible_parents`` (the same over
the counterfactuals of feasible parents only), ``mean_distance_m`` (max-over-time distance of an
accepted counterfactual from its parent), ``novel_coverage_per_sample`` (Γ* members covered by
accepted counterfactuals but by no feasible parent, / samples), the same for the baseline, and
their ratio, and ``novel_upper_bound_per_sample`` (the Γ* members no parent covers / samples: what
a perfect sampler would reach; where it is below twice the baseline, a 2x target is out of reach).
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from typing import Any

import numpy as np

from .data import FAMILIES
from .torch_kin import control_bounds, from_latent, parent_controls, to_latent

EVAL_SEED_BASE = 500
# The validation split: randomised variants of each family (like the training data, but from their
# own seeds) and episode seeds disjoint from both training ([1e6, 2e6)) and test (500…). Choices
# about the critic (architecture, loss, inference settings) are made on it, never on the test split.
VAL_SEED = 3_000_000
# The baseline runs at each of these latent scales and reports the best per task (by novel coverage
# per sample): the strongest random perturbation, not one picked to flatter the critic.
BASELINE_SIGMAS = (0.03, 0.1, 0.3, 1.0)


def random_counterfactuals(
    sc, parents: np.ndarray, k: int, rng: np.random.Generator, sigma: float = 0.3
) -> np.ndarray:
    """The baseline: ``parents (B, T, 4)`` → ``(B, k, T, 4)`` random control-space perturbations.

    Latent offsets ~ N(0, sigma²), one per segment, three segments with random cut points,
    added like the critic's offsets and rolled out with the same kinematic model.
    """
    from ..sim.kinematics import rollout

    B, T, _ = parents.shape
    n = B * k
    centre, half = control_bounds(sc.limits)
    z = to_latent(parent_controls(parents, sc.dt_s), centre, half)  # (B, T-1, 2)
    levels = sigma * rng.normal(size=(n, 3, 2))
    cuts = np.sort(rng.uniform(0, 1, (n, 2)), axis=1)
    t = (np.arange(T - 1) + 0.5) / (T - 1)
    seg = (t[None, :, None] > cuts[:, None, :]).sum(-1)  # (n, T-1) in 0..2
    off = np.take_along_axis(levels, seg[..., None].repeat(2, -1), axis=1)
    u = from_latent(np.repeat(z, k, axis=0) + off, centre, half)
    out = rollout(np.repeat(parents[:, 0], k, axis=0), u, sc.dt_s, sc.limits)
    return out.reshape(B, k, T, 4)


def _score(gt, wm, sc, t0, obs, parents, pfeas, cand, eps) -> dict[str, float]:
    from ..evaluate.metrics import covered_mask

    B, K, T, _ = cand.shape
    flat = cand.reshape(B * K, T, 4)
    v = wm.check(flat, t0_s=t0, observations=obs)
    acc = np.asarray(v.feasible, bool)
    by_parent = covered_mask(gt, parents, eps, pfeas)
    by_cf = covered_mask(gt, flat, eps, acc)
    d = np.linalg.norm(cand[..., :2] - parents[:, None, :, :2], axis=-1).max(-1).reshape(-1)
    of_feasible = np.repeat(pfeas, K)
    reasons: dict[str, int] = {}
    for r, ok in zip(v.reasons, acc, strict=True):
        if not ok:
            for c in r:
                reasons[c] = reasons.get(c, 0) + 1
    return {
        "samples": float(B * K),
        "accepted": float(acc.sum()),
        "samples_of_feasible": float(of_feasible.sum()),
        "accepted_of_feasible": float((acc & of_feasible).sum()),
        "novel": float((by_cf & ~by_parent).sum()),
        "dist_sum": float(d[acc].sum()),
        "gt_size": float(len(gt)),
        "parents": float(B),
        "parents_feasible": float(pfeas.sum()),
        "parent_covered": float(by_parent.sum()),
        "reasons": reasons,
    }


def eval_scenarios(task: str, episodes: int, split: str = "test") -> list[tuple[Any, int]]:
    """``(scenario, episode seed)`` per evaluated episode of ``task``.

    ``test``: the built-in task's own geometry, seeds ``EVAL_SEED_BASE + i``. ``val``: the same
    geometry with other episodes, seeds ``VAL_SEED + i``. ``val-variants``: one randomised variant
    per episode (as in training, from the validation seed), seeds ``VAL_SEED + i``.
    """
    from ..scenario.registry import make_scenario, resolve_id
    from .data import builtin_spec_dict, make_variant

    if split == "test":
        sc = make_scenario(task)
        return [(sc, EVAL_SEED_BASE + e) for e in range(episodes)]
    if split == "val":
        sc = make_scenario(task)
        return [(sc, VAL_SEED + e) for e in range(episodes)]
    if split != "val-variants":
        raise ValueError(f"split must be 'test', 'val' or 'val-variants', got {split!r}")
    full = resolve_id(task)
    fam = full.split("-")[0]
    spec = builtin_spec_dict(fam)
    rng = np.random.default_rng([VAL_SEED, FAMILIES.index(fam)])
    return [
        (make_variant(spec, rng, f"{full}-critic-val-{e}"), VAL_SEED + e) for e in range(episodes)
    ]


def eval_parents(
    task: str,
    episodes: int,
    split: str,
    updates: tuple[int, ...],
    parents_per_update: int,
    seed: int,
) -> Iterator[tuple[int, Any, Any, int, float, tuple, np.ndarray]]:
    """The evaluated parents: ``(episode index, scenario, episode, update index, t0 [s],
    observations, parents (B, T, 4))`` for every episode of :func:`eval_scenarios` and every
    update in ``updates`` the episode has, the offline proposer's answers as parents (updates
    without any are skipped). The one loop the critic's evaluation and randcf's size rule share."""
    from ..propose.backends.offline import OfflineProposer
    from ..sim.episode import make_episode
    from .data import offline_parents

    for e, (sc, ep_seed) in enumerate(eval_scenarios(task, episodes, split)):
        ep = make_episode(sc, ep_seed)
        prop = OfflineProposer(seed=ep_seed)
        for i in updates:
            if i >= len(ep.update_times_s):
                continue
            t0 = float(ep.update_times_s[i])
            obs = tuple(ep.observations_until(i))
            parents = offline_parents(prop, sc, ep, i, parents_per_update, seed + 7 * e + i)
            if len(parents):
                yield e, sc, ep, i, t0, obs, parents


def evaluate_critic(
    critic=None,
    tasks: tuple[str, ...] = FAMILIES,
    episodes: int = 3,
    updates: tuple[int, ...] = (0, 2, 4),
    parents_per_update: int = 16,
    seed: int = 0,
    split: str = "test",
) -> dict[str, dict[str, Any]]:
    """Per task the critic's and the baseline's scores (see module docstring); ``split``: see
    :func:`eval_scenarios`."""
    from ..evaluate.groundtruth import ground_truth
    from ..world.model import WorldModel
    from .inference import load_critic

    critic = critic or load_critic()
    out: dict[str, dict[str, Any]] = {}
    for task in tasks:
        t_start = time.perf_counter()
        tot: dict[Any, list[dict]] = {"critic": []}
        n_updates = 0
        runs = eval_scenarios(task, episodes, split)
        wm, wm_episode = None, -1
        for e, sc, ep, i, t0, obs, parents in eval_parents(
            task, episodes, split, updates, parents_per_update, seed
        ):
            if e != wm_episode:  # one world model per episode
                wm, wm_episode = WorldModel(sc), e
            eps = float(sc.spec.evaluation.epsilon_m)
            pfeas = np.asarray(wm.check(parents, t0_s=t0, observations=obs).feasible, bool)
            gt = ground_truth(sc, ep.estimate(i), world=wm).trajectories
            cf = critic.counterfactuals(sc, parents, t0, obs)
            tot["critic"].append(_score(gt, wm, sc, t0, obs, parents, pfeas, cf, eps))
            for j, sigma in enumerate(BASELINE_SIGMAS):
                rng = np.random.default_rng([seed, e, i, j])
                base = random_counterfactuals(sc, parents, cf.shape[1], rng, sigma)
                tot.setdefault(sigma, []).append(
                    _score(gt, wm, sc, t0, obs, parents, pfeas, base, eps)
                )
            n_updates += 1
        key = runs[0][0].id if split == "test" else f"{runs[0][0].id.split('-')[0]}-{split}"
        out[key] = _summarise(tot, n_updates, time.perf_counter() - t_start)
    return out


def _agg(rows: list[dict], key: str) -> float:
    return float(sum(r[key] for r in rows))


def _side(rows: list[dict]) -> dict[str, Any]:
    n = max(_agg(rows, "samples"), 1.0)
    acc = _agg(rows, "accepted")
    reasons: dict[str, int] = {}
    for r in rows:
        for c, v in r["reasons"].items():
            reasons[c] = reasons.get(c, 0) + v
    return {
        "accept_rate": acc / n,
        # Counterfactuals of feasible parents only: a broken parent's are mostly broken too.
        "accept_rate_feasible_parents": _agg(rows, "accepted_of_feasible")
        / max(_agg(rows, "samples_of_feasible"), 1.0),
        "novel_coverage_per_sample": _agg(rows, "novel") / n,
        "mean_distance_m": _agg(rows, "dist_sum") / max(acc, 1.0),
        "samples": int(n),
        "rejections": dict(sorted(reasons.items(), key=lambda kv: -kv[1])),
    }


def _summarise(tot: dict[Any, list[dict]], n_updates: int, seconds: float) -> dict[str, Any]:
    res: dict[str, Any] = {"updates": n_updates, **_side(tot["critic"])}
    sweep = {s: _side(rows) for s, rows in tot.items() if s != "critic"}
    best = max(sweep, key=lambda s: sweep[s]["novel_coverage_per_sample"]) if sweep else None
    if best is not None:
        res.update({f"baseline_{k}": v for k, v in sweep[best].items()})
        res["baseline_sigma"] = best
        res["baseline_sweep"] = {
            str(s): {k: sweep[s][k] for k in ("accept_rate", "novel_coverage_per_sample")}
            for s in sweep
        }
    b = res.get("baseline_novel_coverage_per_sample", 0.0)
    res["novel_ratio_vs_baseline"] = res["novel_coverage_per_sample"] / b if b > 0 else None
    res["parent_accept_rate"] = _agg(tot["critic"], "parents_feasible") / max(
        _agg(tot["critic"], "parents"), 1.0
    )
    res["mean_gt_size"] = _agg(tot["critic"], "gt_size") / max(n_updates, 1)
    res["parent_coverage"] = _agg(tot["critic"], "parent_covered") / max(
        _agg(tot["critic"], "gt_size"), 1.0
    )
    # No sampler can beat this: every Γ* member no parent covers, once, over the samples.
    res["novel_upper_bound_per_sample"] = (
        _agg(tot["critic"], "gt_size") - _agg(tot["critic"], "parent_covered")
    ) / max(_agg(tot["critic"], "samples"), 1.0)
    res["seconds"] = round(seconds, 1)
    return res
