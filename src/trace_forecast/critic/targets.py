"""Verified alternatives for training: what the critic's heads should learn to reach in one pass.

For every training parent, random control-space perturbations at several scales (the evaluation
baseline's generator) are judged by the exact world model of the *training variant*; of the
accepted ones, up to K are chosen in random order, each at least 2ε from the parent and from the
others (so each covers its own tube of Γ*). The
fit term of the loss pulls the nearest head onto each (a set loss: heads are not tied to targets).
This distils "perturb at random and filter with F" into one forward pass; L_feas and L_div still
shape everything the targets do not pin down. Without the world model installed there are no
targets and the fit term is off.
"""

from __future__ import annotations

import numpy as np

SIGMAS = (0.02, 0.05, 0.15, 0.5, 1.0)


def _spread_sample(
    alts_xy: np.ndarray,
    parent_xy: np.ndarray,
    ok: np.ndarray,
    k: int,
    min_sep_m: float,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray]:
    """Up to ``k`` accepted alternatives per parent, in random order, each at least ``min_sep_m``
    from the parent and from those already chosen (Poisson-disk style). Random order keeps the
    targets where feasible alternatives are common (farthest-point choice picked the extremes of
    the reachable set, where few Γ* members lie). ``alts_xy (n, A, T, 2)``, ``ok (n, A)`` →
    indices ``(n, k)`` and validity ``(n, k)``."""
    n, A = ok.shape
    d_par = np.linalg.norm(alts_xy - parent_xy[:, None], axis=-1).max(-1)  # (n, A)
    diff = alts_xy[:, :, None] - alts_xy[:, None]
    d_aa = np.sqrt((diff * diff).sum(-1)).max(-1)  # (n, A, A)
    nearest = np.where(ok, d_par, -np.inf)
    prio = rng.uniform(size=(n, A))
    idx = np.zeros((n, k), dtype=int)
    valid = np.zeros((n, k), dtype=bool)
    rows = np.arange(n)
    for j in range(k):  # k is small; vectorised over parents
        cand = nearest >= min_sep_m
        pick = np.where(cand, prio, -1.0).argmax(1)
        good = cand[rows, pick]
        idx[:, j], valid[:, j] = pick, good
        nearest = np.minimum(nearest, np.where(good[:, None], d_aa[rows, pick], np.inf))
        nearest[rows, pick] = -np.inf
    return idx, valid


def alternative_targets(vd, k: int, rng: np.random.Generator, per_sigma: int = 12, chunk: int = 32):
    """``(targets (N, k, T, 2) float32, mask (N, k) bool)`` for ``vd``'s parents, or None without
    the world model."""
    try:
        from ..world.model import WorldModel
    except ImportError:
        return None
    from .evaluate import random_counterfactuals

    sc = vd.scenario
    wm = WorldModel(sc)
    eps = float(sc.spec.evaluation.epsilon_m)
    N, T, _ = vd.parents.shape
    targets = np.zeros((N, k, T, 2), dtype=np.float32)
    mask = np.zeros((N, k), dtype=bool)
    for t0 in np.unique(vd.t0_s):
        ids = np.flatnonzero(vd.t0_s == t0)
        for s in range(0, len(ids), chunk):
            sub = ids[s : s + chunk]
            par = vd.parents[sub]
            alts = np.concatenate(
                [random_counterfactuals(sc, par, per_sigma, rng, sig) for sig in SIGMAS], axis=1
            )  # (n, A, T, 4)
            n, A = alts.shape[:2]
            ok = np.asarray(wm.check(alts.reshape(n * A, T, 4), t0_s=float(t0)).feasible).reshape(
                n, A
            )
            idx, valid = _spread_sample(alts[..., :2], par[..., :2], ok, k, 2 * eps, rng)
            targets[sub] = np.take_along_axis(alts[..., :2], idx[:, :, None, None], axis=1)
            mask[sub] = valid
    return targets, mask


def lattice_targets(
    vd, k: int, rng: np.random.Generator, pool: int = 64, chunk: int = 64
) -> tuple[np.ndarray, np.ndarray] | None:
    """Like :func:`alternative_targets`, with the targets drawn from the training variant's own
    ground truth Γ* (the evaluation's lattice, :func:`~trace_forecast.evaluate.groundtruth.ground_truth`,
    for the update's estimate) instead of random perturbations filtered by F: up to ``k`` Γ*
    members per parent within the L_div margin (5 ε), in random order, each at least 2 ε from the
    parent and from the others. Γ* is used in training only (issue 12: "coverage of training-time
    Γ* lattices"); the critic never sees it at inference. None without the ground-truth stage or
    without estimates (no simulator)."""
    try:
        from ..evaluate.groundtruth import ground_truth
        from ..evaluate.metrics import neighbours
    except ImportError:
        return None
    if not vd.estimates:
        return None
    sc = vd.scenario
    eps = float(sc.spec.evaluation.epsilon_m)
    N, T, _ = vd.parents.shape
    targets = np.zeros((N, k, T, 2), dtype=np.float32)
    mask = np.zeros((N, k), dtype=bool)
    start_xy = vd.parents[:, 0, :2]
    for t0, est in vd.estimates:
        ids = np.flatnonzero(
            (vd.t0_s == t0) & np.all(np.isclose(start_xy, np.asarray(est.state)[:2]), axis=1)
        )
        if len(ids) == 0:
            continue
        g = np.asarray(ground_truth(sc, est).trajectories, float)
        if len(g) == 0:
            continue
        # The Γ* members within the L_div margin (5 ε: what a head is rewarded to reach) of each
        # parent, by the metrics' exact grid-hashed ε-tube test; a random ``pool`` of them each.
        indptr, members = neighbours(vd.parents[ids], g, 5 * eps)
        for s in range(0, len(ids), chunk):
            sub = ids[s : s + chunk]
            sel = np.zeros((len(sub), pool), dtype=int)
            ok = np.zeros((len(sub), pool), dtype=bool)
            for r in range(len(sub)):  # per parent: a short list, drawn without replacement
                near = members[indptr[s + r] : indptr[s + r + 1]]
                take = rng.permutation(near)[:pool]
                sel[r, : len(take)], ok[r, : len(take)] = take, True
            alts = g[sel][..., :2]  # (n, pool, T, 2)
            idx, valid = _spread_sample(alts, vd.parents[sub, :, :2], ok, k, 2 * eps, rng)
            targets[sub] = np.take_along_axis(alts, idx[:, :, None, None], axis=1)
            mask[sub] = valid
    return targets, mask


def fit_loss(children_xy, targets_xy, mask, scale_m: float, match: bool = False):
    """Mean over valid targets of a head's mean distance / ``scale_m`` (torch).

    ``match=False``: each target pulls its nearest head (several targets may pull the same one,
    leaving the rest to L_div, which drives them to the cheapest distance: braking). ``match=True``:
    targets and heads are paired one to one (a minimum-cost assignment per parent, on the detached
    distances), so the K heads spread like the verified alternatives do.
    """
    import torch

    d = torch.linalg.norm(targets_xy[:, :, None] - children_xy[:, None], dim=-1).mean(
        -1
    )  # (B, Kt, K)
    m = mask.to(d.dtype)
    if not match:
        return (d.amin(-1) / scale_m * m).sum() / torch.clamp(m.sum(), min=1.0)
    from scipy.optimize import linear_sum_assignment

    cost = d.detach().cpu().numpy()
    valid = mask.cpu().numpy()
    bi, ti, hi = [], [], []
    for b in range(cost.shape[0]):
        rows = np.flatnonzero(valid[b])
        if len(rows):
            r, c = linear_sum_assignment(cost[b, rows])
            bi += [b] * len(r)
            ti += rows[r].tolist()
            hi += c.tolist()
    if not bi:
        return d.sum() * 0.0
    return d[bi, ti, hi].mean() / scale_m
