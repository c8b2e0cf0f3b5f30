"""Random counterfactuals of a fixed size: the critic slot of the ``trace-randcf`` ablation.

:class:`RandomCounterfactuals` implements :class:`~trace_forecast.core.Critic` without a network:
each parent gets as many samples as the trained critic gives (K per draw), each a random latent
control offset ~ N(0, σ²) held over three segments with random cut points (the perturbation of
:func:`~trace_forecast.critic.evaluate.random_counterfactuals`), added to the parent's controls in
the same squashed space and rolled out with the same kinematic model. So the ablation differs from
``trace`` only in *where* the samples go, not in how many or how large they are.

The size rule (fixed before any TRACE result with it was looked at; docs/critic.md, *The
trace-randcf ablation*): σ of a task is the one at which the mean displacement
``|δ| = max_t ‖Ξ*(t) − Ξ(t)‖`` of these perturbations, over all samples before F, equals the
shipped critic's mean |δ| on the same parents of the validation split (built-in geometry, episode
seeds ``VAL_SEED + e``; :func:`calibrate_sigma`). A scenario outside the five built-in tasks gets
the median σ of its domain's tasks. No torch needed.
"""

from __future__ import annotations

import zlib
from typing import Any

import numpy as np
from numba import njit

from .torch_kin import _SQUASH_MAX, control_bounds, from_latent, parent_controls

# Latent σ per task family, from ``python benchmarks/calibrate_randcf.py`` (docs/critic.md): the
# shipped critic's mean |δ| on the val split matched by bisection.
SIGMA_BY_FAMILY: dict[str, float] = {
    "T1": 0.2327,
    "T2": 0.1510,
    "T3": 0.2166,
    "T4": 0.1363,
    "T5": 0.2802,
}
DOMAIN_FAMILIES: dict[str, tuple[str, ...]] = {"marine": ("T1", "T2", "T3"), "road": ("T4", "T5")}
RANDCF_SEED = 20261216  # root of the per-call draws (a call is deterministic given its inputs)


def sigma_for(scenario: Any) -> float:
    """The latent σ of the size rule for ``scenario`` (its family's, else its domain's median)."""
    fam = str(getattr(scenario, "id", "")).split("-")[0]
    if fam in SIGMA_BY_FAMILY:
        return SIGMA_BY_FAMILY[fam]
    fams = DOMAIN_FAMILIES.get(str(getattr(scenario, "domain", "")), tuple(SIGMA_BY_FAMILY))
    return float(np.median([SIGMA_BY_FAMILY[f] for f in fams]))


def perturb(
    sc: Any, parents: np.ndarray, n: int, sigma: float, normals: np.ndarray, cuts: np.ndarray
) -> np.ndarray:
    """``parents (B, T, 4)`` → ``(B, n, T, 4)``: latent offsets ``sigma · normals (B·n, 3, 2)`` held
    over three segments cut at ``cuts (B·n, 2)`` (fractions of the horizon, sorted), rolled out."""
    from ..sim.kinematics import rollout_compiled

    B, T, _ = parents.shape
    centre, half = control_bounds(sc.limits)
    z = _to_latent(parent_controls(parents, sc.dt_s), centre, half)  # (B, T-1, 2)
    t = (np.arange(T - 1) + 0.5) / (T - 1)
    scaled = sigma * normals
    if _fused_ok(z, n, scaled, cuts):
        # One pass instead of numpy's five (segment index, gather, repeat, add): the same
        # float64 sum z + σ·normal for every entry, so the same latents bit for bit.
        zo = _held_latents(z, int(n), scaled, np.ascontiguousarray(cuts), t)
        # from_latent's centre + half · tanh(z), in place: the same three IEEE operations.
        u = np.tanh(zo, out=zo)
        u *= half
        u += centre
    else:  # shapes the kernel does not take: numpy's own broadcasting (and its errors)
        seg = (t[None, :, None] > cuts[:, None, :]).sum(-1)  # (B·n, T-1) in 0..2
        off = np.take_along_axis(scaled, seg[..., None].repeat(2, -1), axis=1)
        u = from_latent(np.repeat(z, n, axis=0) + off, centre, half)
    out = rollout_compiled(np.repeat(parents[:, 0], n, axis=0), u, sc.dt_s, sc.limits)
    return out.reshape(B, n, T, 4)


def _to_latent(u: np.ndarray, centre: np.ndarray, half: np.ndarray) -> np.ndarray:
    """:func:`~.torch_kin.to_latent` with its temporaries reused (the same operations in the same
    order, so the same values; ``tests/test_trace_selection.py`` compares the two)."""
    d = u - centre
    d /= half
    np.clip(d, -_SQUASH_MAX, _SQUASH_MAX, out=d)
    return np.arctanh(d, out=d)


def _fused_ok(z: np.ndarray, n: int, scaled: Any, cuts: Any) -> bool:
    """Whether :func:`_held_latents` takes these: float64 ``z (B, T-1, 2)``, ``scaled (B·n, k+1,
    2)`` and ``cuts (B·n, k)`` (other shapes or dtypes keep numpy's path, its promotions and
    its errors)."""
    if not (isinstance(scaled, np.ndarray) and isinstance(cuts, np.ndarray)):
        return False
    if z.dtype != np.float64 or scaled.dtype != np.float64 or cuts.dtype != np.float64:
        return False
    if z.ndim != 3 or z.shape[2] != 2 or scaled.ndim != 3 or cuts.ndim != 2:
        return False
    rows = z.shape[0] * int(n)
    return int(n) >= 1 and scaled.shape == (rows, cuts.shape[1] + 1, 2) and cuts.shape[0] == rows


@njit(cache=True, nogil=True)
def _held_latents(
    z: np.ndarray, n: int, scaled: np.ndarray, cuts: np.ndarray, t: np.ndarray
) -> np.ndarray:
    """``z (B, T-1, 2)`` repeated ``n`` times plus ``scaled (B·n, k+1, 2)`` held over the segments
    cut at ``cuts (B·n, k)``: row ``r``, step ``s`` adds ``scaled[r, #{cuts[r] < t[s]}]``."""
    B, S, C = z.shape
    K = cuts.shape[1]
    out = np.empty((B * n, S, C))
    for r in range(B * n):
        b = r // n
        for s in range(S):
            g = 0
            for q in range(K):
                if t[s] > cuts[r, q]:
                    g += 1
            for c in range(C):
                out[r, s, c] = z[b, s, c] + scaled[r, g, c]
    return out


def draw(rng: np.random.Generator, m: int) -> tuple[np.ndarray, np.ndarray]:
    """Unit normals ``(m, 3, 2)`` and sorted segment cuts ``(m, 2)`` for :func:`perturb`."""
    return rng.normal(size=(m, 3, 2)), np.sort(rng.uniform(0, 1, (m, 2)), axis=1)


def displacement_m(parents: np.ndarray, cf: np.ndarray) -> np.ndarray:
    """``|δ|`` per sample: ``parents (B, T, 4)``, ``cf (B, K, T, 4)`` → ``(B, K)`` max over t [m]."""
    return np.linalg.norm(cf[..., :2] - parents[:, None, :, :2], axis=-1).max(-1)


class RandomCounterfactuals:
    """The ``trace-randcf`` critic slot: random control perturbations of the rule's size.

    Args:
        k: samples per parent and draw (the trained critic's K, 8 for the shipped one).
        sigma: a fixed latent σ; None: :func:`sigma_for` the scenario of each call.
    """

    def __init__(self, k: int = 8, sigma: float | None = None) -> None:
        if k < 1:
            raise ValueError(f"k must be >= 1, got {k}")
        self.k = int(k)
        self.sigma = sigma

    def counterfactuals(
        self,
        scenario: Any,
        parents: np.ndarray,
        t0_s: float,
        observations: tuple = (),
        draws: int = 1,
        temperature: float = 1.0,
    ) -> np.ndarray:
        """``parents (B, T, 4)`` → ``(B, draws·K, T, 4)`` (unfiltered). ``temperature`` is accepted
        for the critic's signature and ignored: the size is the rule's."""
        from ..core import as_batch

        p = as_batch(parents)
        B, T, _ = p.shape
        n = self.k * int(draws)
        if B == 0:
            return np.zeros((0, n, T, 4))
        key = zlib.crc32(np.ascontiguousarray(p).tobytes(), zlib.crc32(np.float64(t0_s).tobytes()))
        normals, cuts = draw(np.random.default_rng([RANDCF_SEED, key]), B * n)
        sigma = self.sigma if self.sigma is not None else sigma_for(scenario)
        return perturb(scenario, p, n, sigma, normals, cuts)


def calibrate_sigma(
    critic: Any,
    tasks: tuple[str, ...] = ("T1", "T2", "T3", "T4", "T5"),
    episodes: int = 3,
    updates: tuple[int, ...] = (0, 2, 4),
    parents_per_update: int = 16,
    seed: int = 0,
) -> dict[str, dict[str, float]]:
    """The size rule, measured: per task the critic's mean |δ| [m] on the val split's parents and
    the σ at which the random perturbation's mean |δ| on the same parents equals it (bisection on
    log σ with common random numbers, so the mean is monotone in σ)."""
    from .evaluate import eval_parents

    out: dict[str, dict[str, float]] = {}
    for task in tasks:
        crit_d, batches = [], []
        for e, sc, _ep, i, t0, obs, par in eval_parents(
            task, episodes, "val", updates, parents_per_update, seed
        ):
            cf = np.asarray(critic.counterfactuals(sc, par, t0, obs), float)
            crit_d.append(displacement_m(par, cf).ravel())
            rng = np.random.default_rng([RANDCF_SEED, seed, e, i])
            batches.append((sc, par, cf.shape[1], *draw(rng, len(par) * cf.shape[1])))
        target = float(np.concatenate(crit_d).mean())

        def mean_d(sigma: float, batches: list = batches) -> float:
            ds = [
                displacement_m(p, perturb(sc, p, k, sigma, nz, ct)) for sc, p, k, nz, ct in batches
            ]
            return float(np.concatenate([d.ravel() for d in ds]).mean())

        lo, hi = np.log(1e-3), np.log(10.0)
        for _ in range(30):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if mean_d(float(np.exp(mid))) < target else (lo, mid)
        sigma = float(np.exp(0.5 * (lo + hi)))
        out[task] = {
            "critic_mean_delta_m": target,
            "sigma": sigma,
            "random_mean_delta_m": mean_d(sigma),
        }
    return out
