"""The counterfactual critic used by the TRACE loop: load a checked checkpoint, run N_φ.

``CounterfactualCritic.counterfactuals(scenario, parents (B, T, 4), t0_s, observations)`` returns
``(B, K, T, 4)``: for each parent, K trajectories that start at the parent's first state and follow
its controls plus the network's offsets, integrated with :func:`~trace_forecast.sim.kinematics.rollout`
(so they are kinematically feasible by construction). The caller filters them with the exact world
model. Rasters, rule tokens and text embeddings are cached per scenario.
"""

from __future__ import annotations

import itertools
import zlib
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from ..core import as_batch
from ..errors import CheckpointError, MissingExtra, TrajectoryError
from ..sim.kinematics import rollout_compiled
from .config import CriticConfig, read_checkpoint_config
from .text import TextTable
from .torch_kin import control_bounds, from_latent, parent_controls, to_latent

_INSTANCES = itertools.count()  # a per-critic key for the scene caches (ids get reused)
NOISE_SEED = 20261213  # fixed root of the per-call latent draws (see CounterfactualCritic.noise)


def _torch():
    try:
        import torch
    except ImportError as e:
        raise MissingExtra("torch", "critic", "the counterfactual critic") from e
    return torch


def default_checkpoint_dir() -> Path:
    return Path(str(resources.files("trace_forecast.critic") / "weights"))


class CounterfactualCritic:
    """N_φ with its pre- and post-processing; implements :class:`trace_forecast.core.Critic`.

    Args:
        cfg: architecture; a fresh (untrained) network is built from it.
        net: an existing network (e.g. loaded weights); built from ``cfg`` when None.
        text_table: the rule-text embeddings a ``minilm`` checkpoint ships (:mod:`.text`); None:
            an empty table (texts are encoded, which needs the ``text`` extra).
        backtrack: candidate magnitudes per head (R). With R > 1 each head's offset is tried at
            scales 1, 1 − 1/R, …, 1/R of itself and the head returns the first that the cheap
            surrogate screen (:func:`.loss.screen_mask`) passes; the last scale is kept unscreened.
            A backtracking line search towards the parent, which keeps the head's direction.
            1: the network's offsets as they are.

    Raises:
        MissingExtra: torch is not installed (``pip install 'trace-forecast[critic]'``).
    """

    def __init__(
        self,
        cfg: CriticConfig | None = None,
        net: Any = None,
        text_table: TextTable | None = None,
        backtrack: int = 2,
    ) -> None:
        torch = _torch()
        from .model import CriticNet

        self.cfg = cfg or CriticConfig()
        self.net = net if net is not None else CriticNet(self.cfg)
        self.net.eval()
        self._torch = torch
        self.text_table = text_table or TextTable.empty()
        self._uid = next(_INSTANCES)
        if backtrack < 1:
            raise ValueError(f"backtrack must be >= 1, got {backtrack}")
        self.backtrack = backtrack

    @property
    def k(self) -> int:
        return self.cfg.k_heads

    @property
    def device(self):
        return next(self.net.parameters()).device

    # --- per-scenario context (in the critic's scene cache) --------------------------------
    def scene(self, sc) -> dict[str, Any]:
        from .raster import SCENE_CACHE

        # Keyed by this critic too: another critic's text table gives other constraint tokens.
        key = ("critic_scene", self._uid, self.cfg.constraint_encoder, self.cfg.raster_px)
        return SCENE_CACHE.get(sc, key, lambda: self._build_scene(sc))

    def _build_scene(self, sc) -> dict[str, Any]:
        from .loss import scene_tensors
        from .model import rule_text_pairs, rule_tokens

        torch = self._torch
        st = scene_tensors(sc)
        text = None
        if self.cfg.constraint_encoder == "minilm":
            text = torch.from_numpy(self.text_table.embed(rule_text_pairs(sc)))
        centre, half = control_bounds(sc.limits)
        return {
            "st": st,
            "rule_ids": torch.from_numpy(rule_tokens(sc)),
            "rule_text": text,
            "reach_m": sc.limits.max_speed_mps * sc.horizon_s,
            "centre": centre,
            "half": half,
            # The last inference call's local rasters and network memory (local_raster_distinct,
            # CriticNet.infer): TRACE's calls of one update share their first state.
            "last_call": {},
        }

    def _check(self, parents: np.ndarray) -> np.ndarray:
        p = as_batch(parents)
        if p.shape[1] > self.cfg.n_steps + 1:
            raise TrajectoryError(
                f"the critic handles up to {self.cfg.n_steps + 1} waypoints per trajectory, got "
                f"{p.shape[1]}; split the trajectory or retrain with a larger n_steps"
            )
        if not np.isfinite(p).all():
            raise TrajectoryError("parents contain non-finite values; drop them before the critic")
        return p

    def noise(
        self,
        parents: np.ndarray,
        t0_s: float | np.ndarray,
        draws: int = 1,
        temperature: float = 1.0,
    ) -> np.ndarray | None:
        """The per-head latent draws ``(B, draws·K, noise_dim)`` for a call, or None without a noise
        input. ``temperature`` scales them (z ~ N(0, temperature²·I); 1: the training distribution).

        Seeded by a checksum of the inputs, so a call is deterministic (same parents and t0, same
        counterfactuals) while different or differently ordered parents get different draws.
        ``draws = 1`` gives exactly the draws of earlier versions.
        """
        dz = self.cfg.noise_dim
        if dz <= 0:
            return None
        t0 = np.ascontiguousarray(np.asarray(t0_s, dtype=np.float64))
        key = zlib.crc32(t0.tobytes(), zlib.crc32(np.ascontiguousarray(parents).tobytes()))
        rng = np.random.default_rng([NOISE_SEED, key])
        z = rng.standard_normal((parents.shape[0], self.k * int(draws), dz))
        return (z * float(temperature)).astype(np.float32)

    def latent_offsets(
        self,
        sc,
        parents: np.ndarray,
        t0_s: float | np.ndarray,
        noise: np.ndarray | None = None,
        draws: int = 1,
        temperature: float = 1.0,
    ):
        """Network output ``(B, draws·K, T-1, 2)`` (a torch tensor, with grad if enabled).

        ``noise (B, M, noise_dim)``: the latent draws (training passes its own); None: the
        deterministic per-call draws of :meth:`noise` (``draws``, ``temperature``).
        """
        from .model import local_raster

        torch = self._torch
        ctx, feats, text = self._features(sc, parents, t0_s)
        lmap = local_raster(ctx["st"].grid, ctx["st"].extent, parents, ctx["reach_m"], self.cfg)
        dev = self.device
        if noise is None:
            noise = self.noise(parents, t0_s, draws, temperature)
        z = torch.from_numpy(noise).to(dev) if noise is not None else None
        return self.net(feats.to(dev), lmap.to(dev), ctx["rule_ids"].to(dev), text, z)

    def _features(self, sc, parents: np.ndarray, t0_s: float | np.ndarray):
        """The scene context, the trajectory features ``(B, T, 8)`` (a tensor) and the rules' text
        embedding (on the device, or None). The observer's track is computed once when all
        parents start at one time (one update's call), per parent otherwise: the same values."""
        from .model import traj_features

        ctx = self.scene(sc)
        B, T, _ = parents.shape
        steps = sc.dt_s * np.arange(T)
        if np.ndim(t0_s) == 0:
            obs_xy = np.broadcast_to(sc.observer.states(float(t0_s) + steps)[:, :2], (B, T, 2))
        else:
            t0 = np.broadcast_to(np.asarray(t0_s, dtype=float), (B,))
            obs_xy = sc.observer.states(t0[:, None] + steps)[..., :2]
        feats = self._torch.from_numpy(
            traj_features(parents, obs_xy, ctx["reach_m"], sc.limits.max_speed_mps)
        )
        text = ctx["rule_text"].to(self.device) if ctx["rule_text"] is not None else None
        return ctx, feats, text

    def _infer_offsets(
        self, sc, parents: np.ndarray, t0_s: float | np.ndarray, draws: int, temperature: float
    ):
        """:meth:`latent_offsets` for inference (inside ``torch.inference_mode``), the same values
        bit for bit: the local raster and the network's map memory once per distinct first state
        (:meth:`CriticNet.infer <trace_forecast.critic.model.CriticNet.infer>`), and the
        observer's track once when all parents start at one time."""
        from .model import local_raster_distinct

        torch = self._torch
        ctx, feats, text = self._features(sc, parents, t0_s)
        st = ctx["st"]
        lmap, slots = local_raster_distinct(
            st.grid, st.extent, parents, ctx["reach_m"], self.cfg, ctx["last_call"]
        )
        dev = self.device
        noise = self.noise(parents, t0_s, draws, temperature)
        z = torch.from_numpy(noise).to(dev) if noise is not None else None
        cache = ctx["last_call"] if dev.type == "cpu" else None  # elsewhere lmap.to copies
        return self.net.infer(
            feats.to(dev), lmap.to(dev), slots, ctx["rule_ids"].to(dev), text, z, cache
        )

    def controls(self, sc, parents: np.ndarray, offsets) -> Any:
        """Parent controls plus latent offsets → controls ``(B, K, T-1, 2)`` inside the limits."""
        return self._from_latent(
            sc, self._parent_latent(sc, parents, offsets.device)[:, None] + offsets
        )

    def _parent_latent(self, sc, parents: np.ndarray, device=None) -> Any:
        """The parents' controls in the squashed latent space ``(B, T-1, 2)`` (torch)."""
        ctx = self.scene(sc)
        z = to_latent(parent_controls(parents, sc.dt_s), ctx["centre"], ctx["half"])
        return self._torch.from_numpy(z.astype(np.float32)).to(device)

    def _from_latent(self, sc, zt) -> Any:
        ctx, torch = self.scene(sc), self._torch
        c = torch.from_numpy(ctx["centre"].astype(np.float32)).to(zt.device)
        h = torch.from_numpy(ctx["half"].astype(np.float32)).to(zt.device)
        return from_latent(zt, c, h)

    def counterfactuals(
        self,
        scenario,
        parents: np.ndarray,
        t0_s: float,
        observations: tuple = (),
        draws: int = 1,
        temperature: float = 1.0,
    ) -> np.ndarray:
        """``parents (B, T, 4)`` → ``(B, draws·K, T, 4)`` counterfactuals (unfiltered; check them
        with F).

        ``draws``: latent draws per head (one pass of the network's trunk serves them all; only a
        critic with a noise branch can give more than one). ``temperature``: scale of the latent
        draws (1 = as trained). ``observations`` are not needed here: Ξ* starts at the parent's
        first state, and later observations cannot exist at forecast time; the world model checks
        consistency exactly.
        """
        p = self._check(parents)
        B, T, _ = p.shape
        draws = int(draws)
        if draws < 1 or (draws > 1 and self.cfg.noise_dim <= 0):
            raise ValueError(
                f"draws must be 1, or >= 1 for a critic with a noise branch; got {draws} "
                f"(noise_dim {self.cfg.noise_dim})"
            )
        K, R = self.k * draws, self.backtrack
        if B == 0:
            return np.zeros((0, K, T, 4))
        with self._torch.inference_mode():
            off = self._infer_offsets(scenario, p, t0_s, draws, temperature)
            off = off.reshape(B * K, T - 1, 2)  # (B·K, T-1, 2)
            zp = self._parent_latent(scenario, p, off.device)
            rows = np.repeat(np.arange(B), K)
            out = self._roll(scenario, p, zp, off, rows)
            if R > 1:
                # Backtracking: a head the screen rejects is retried at a smaller offset, only
                # where needed (most heads pass first time, so this costs little).
                t0 = np.repeat(np.broadcast_to(np.asarray(t0_s, dtype=float), (B,)), K)
                todo = np.flatnonzero(~self.screen(scenario, out, t0))
                for r in range(1, R):
                    if len(todo) == 0:
                        break
                    trial = self._roll(scenario, p, zp, off[todo] * (1.0 - r / R), todo // K)
                    ok = self.screen(scenario, trial, t0[todo]) if r < R - 1 else None
                    keep = np.ones(len(todo), bool) if ok is None else ok
                    out[todo[keep]] = trial[keep]
                    todo = todo[~keep]
        return out.reshape(B, K, T, 4)

    def _roll(self, sc, parents: np.ndarray, zp, off, rows: np.ndarray) -> np.ndarray:
        """Latent offsets ``off (N, T-1, 2)`` added to parents ``rows``' latent controls ``zp``
        → counterfactuals ``(N, T, 4)``, rolled out from those parents' first states."""
        u = self._from_latent(sc, zp[rows] + off).double().cpu().numpy()
        return rollout_compiled(parents[rows, 0], u, sc.dt_s, sc.limits)

    def screen(self, sc, states: np.ndarray, t0_s: np.ndarray) -> np.ndarray:
        """``(N,)`` bool: :func:`.loss.screen_mask` on ``states (N, T, 4)`` starting at ``t0_s (N,)``."""
        from .loss import screen_mask

        torch = self._torch
        N, T, _ = states.shape
        t0 = np.broadcast_to(np.asarray(t0_s, dtype=float), (N,))
        steps = sc.dt_s * np.arange(T)
        if N and np.all(t0 == t0[0]):  # one update (the usual call): the observer's track once
            obs = np.broadcast_to(sc.observer.states(t0[0] + steps), (N, T, 4))
        else:
            obs = sc.observer.states(t0[:, None] + steps)
        with torch.inference_mode():
            ok = screen_mask(
                self.scene(sc)["st"],
                torch.from_numpy(states.astype(np.float32)),
                torch.from_numpy(np.ascontiguousarray(obs[..., :2], dtype=np.float32)),
            )
        return ok.numpy()


def load_critic(path: str | Path | None = None, backtrack: int = 2) -> CounterfactualCritic:
    """Load a critic checkpoint directory (``critic.json`` + ``critic.pt``); None: the shipped one.
    ``backtrack``: see :class:`CounterfactualCritic`.

    Raises:
        MissingExtra: torch is not installed.
        CheckpointError: the checkpoint is missing, tampered with, or does not match its config.
    """
    torch = _torch()
    from .model import CriticNet

    ckpt = Path(path) if path is not None else default_checkpoint_dir()
    cfg, wpath, doc = read_checkpoint_config(ckpt)
    try:
        state = torch.load(wpath, map_location="cpu", weights_only=True)
    except Exception as e:  # torch raises several types for a corrupt or unsafe file
        raise CheckpointError(f"cannot load critic weights {wpath}: {e}") from e
    if isinstance(state, dict) and "model" in state and isinstance(state["model"], dict):
        state = state["model"]
    net = CriticNet(cfg)
    try:
        net.load_state_dict(state, strict=True)
    except (RuntimeError, TypeError) as e:
        raise CheckpointError(
            f"critic weights {wpath} do not fit the architecture in its config "
            f"({ckpt / 'critic.json'}): {str(e).splitlines()[0]}; retrain or use the matching config"
        ) from e
    # A minilm critic's stored rule-text embeddings (checked against critic.json above); without
    # them every text is encoded, which needs the `text` extra.
    table = None
    if cfg.constraint_encoder == "minilm" and "text_table_file" in doc:
        table = TextTable.load(ckpt / doc["text_table_file"])
    return CounterfactualCritic(cfg, net, table, backtrack=backtrack)
