"""The critic network N_φ (torch; imported only when a critic is built).

Inputs, all in the target-centred frame of each parent (origin at its first state, +x along its
first heading, lengths divided by the reach L = max_speed · horizon):

* trajectory tokens, one per waypoint: position, heading (cos, sin), speed / max speed, time
  fraction, and the observer's position at that time (its plan is known);
* map patch tokens: a local raster (signed distances squashed by tanh, masks, the travel direction
  rotated into the local frame) sampled from the scenario's global raster, cut into patches;
* constraint tokens: one per rule that applies (plus a domain token), a learned embedding of the
  rule id, or the rule's text through a sentence encoder when one is installed (``minilm``).

Trajectory tokens (patches of ``traj_patch`` waypoints) self-attend, then cross-attend to map +
constraint tokens; pooled, they feed K heads, each the coefficients of a smooth (piecewise-linear,
``n_basis`` knots) profile of latent control offsets (Δaccel, Δcurvature) → ``(B, K, T-1, 2)``.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from .config import RULE_VOCAB, CriticConfig
from .text import TEXT_DIM

N_TRAJ_FEATURES = 8
N_MAP_CHANNELS = (
    14  # 3 sdf, 2 x (lane mask, local dir), channel mask + local tangent + lateral, in-bounds
)


class _Block(nn.Module):
    def __init__(self, d: int, n_heads: int) -> None:
        super().__init__()
        self.n1, self.n2, self.n3 = nn.LayerNorm(d), nn.LayerNorm(d), nn.LayerNorm(d)
        self.self_attn = nn.MultiheadAttention(d, n_heads, batch_first=True)
        self.cross_attn = nn.MultiheadAttention(d, n_heads, batch_first=True)
        self.ff = nn.Sequential(nn.Linear(d, 2 * d), nn.GELU(), nn.Linear(2 * d, d))

    def forward(self, q: torch.Tensor, mem: torch.Tensor) -> torch.Tensor:
        h = self.n1(q)
        q = q + self.self_attn(h, h, h, need_weights=False)[0]
        q = q + self.cross_attn(self.n2(q), mem, mem, need_weights=False)[0]
        return q + self.ff(self.n3(q))


class CriticNet(nn.Module):
    """N_φ: (trajectory, local map, constraints) → K sequences of latent control offsets."""

    def __init__(self, cfg: CriticConfig) -> None:
        super().__init__()
        d, p = cfg.d_model, cfg.patch_px
        self.cfg = cfg
        tp = cfg.traj_patch
        self.traj_in = nn.Sequential(nn.Linear(tp * N_TRAJ_FEATURES, d), nn.GELU(), nn.Linear(d, d))
        self.traj_pos = nn.Parameter(torch.zeros(-(-(cfg.n_steps + 1) // tp), d))
        self.patch = nn.Conv2d(N_MAP_CHANNELS, d, kernel_size=p, stride=p)
        n_patch = (cfg.raster_px // p) ** 2
        self.map_pos = nn.Parameter(torch.zeros(n_patch, d))
        self.rule_emb = nn.Embedding(len(RULE_VOCAB), d)
        self.text_proj = nn.Linear(TEXT_DIM, d) if cfg.constraint_encoder == "minilm" else None
        self.blocks = nn.ModuleList([_Block(d, cfg.n_heads) for _ in range(cfg.n_layers)])
        self.out_norm = nn.LayerNorm(d)
        nb = cfg.n_basis
        self.head = (
            None
            if cfg.noise_only_heads
            else nn.Sequential(
                nn.Linear(2 * d, 2 * d), nn.GELU(), nn.Linear(2 * d, cfg.k_heads * nb * 2)
            )
        )
        dz = cfg.noise_dim
        # Noise branch: per head, (pooled, z_k) → extra profile coefficients. Trained with the
        # nearest-head fit loss this is implicit maximum likelihood over the verified alternatives.
        self.noise_head = (
            nn.Sequential(nn.Linear(2 * d + dz, 2 * d), nn.GELU(), nn.Linear(2 * d, nb * 2))
            if dz > 0
            else None
        )
        nn.init.normal_(self.traj_pos, std=0.02)
        nn.init.normal_(self.map_pos, std=0.02)
        # Start near "no offset" but with heads already apart, so L_div has a direction per head.
        if self.head is not None:
            nn.init.normal_(self.head[-1].weight, std=0.02)
            nn.init.normal_(self.head[-1].bias, std=0.1)

    def forward(
        self,
        traj: torch.Tensor,
        local_map: torch.Tensor,
        rule_ids: torch.Tensor,
        rule_text: torch.Tensor | None = None,
        noise: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """``traj (B, T, 8)``, ``local_map (B, 14, G, G)``, ``rule_ids (R,)`` [, ``rule_text (R, 384)``]
        [, ``noise (B, M, noise_dim)``] → latent control offsets ``(B, M, T-1, 2)``.

        ``M`` is K (one draw per head) or a multiple of K: ``M = D·K`` gives D latent draws per head
        (sample ``m`` uses head ``m mod K``) from one pass of the trunk, so extra draws cost only
        the small noise MLP. Without a noise branch ``M = K``."""
        B, T, _ = traj.shape
        tp = self.cfg.traj_patch
        # Trajectory patches of tp waypoints (the last one repeated to fill): 3x fewer tokens.
        n_tok = -(-T // tp)
        pad = n_tok * tp - T
        if pad:
            traj = torch.cat([traj, traj[:, -1:].expand(B, pad, -1)], dim=1)
        q = self.traj_in(traj.reshape(B, n_tok, -1)) + self.traj_pos[:n_tok]
        m = self.patch(local_map).flatten(2).transpose(1, 2) + self.map_pos
        c = self.rule_emb(rule_ids)
        if self.text_proj is not None and rule_text is not None:
            c = c + self.text_proj(rule_text)
        mem = torch.cat([m, c.unsqueeze(0).expand(B, -1, -1)], dim=1)
        for blk in self.blocks:
            q = blk(q, mem)
        # Each head emits coefficients of a smooth (piecewise-linear) offset profile over the steps:
        # manoeuvres are a few control phases, not per-step jitter.
        q = self.out_norm(q)
        pooled = torch.cat([q[:, 0], q.mean(dim=1)], dim=-1)
        K, nb = self.cfg.k_heads, self.cfg.n_basis
        coef = self.head(pooled).view(B, K, nb, 2) if self.head is not None else 0.0
        if self.noise_head is not None:
            if noise is None:
                raise ValueError("this critic has a noise input: pass noise (B, K, noise_dim)")
            M = noise.shape[1]
            if M % K:
                raise ValueError(f"noise must have a multiple of K = {K} draws per parent, got {M}")
            if self.head is not None and M != K:
                coef = coef.repeat(1, M // K, 1, 1)  # draw m uses head m mod K
            zin = torch.cat([pooled[:, None].expand(B, M, -1), noise.to(pooled.dtype)], dim=-1)
            coef = coef + self.noise_head(zin).view(B, M, nb, 2)
        return torch.einsum("bknc,tn->bktc", coef, hat_basis(T - 1, self.cfg.n_basis, q.device))


def hat_basis(n_steps: int, n_basis: int, device=None) -> torch.Tensor:
    """``(n_steps, n_basis)`` piecewise-linear interpolation weights (knots evenly over the steps)."""
    t = (
        torch.linspace(0, n_basis - 1, n_steps, device=device)
        if n_steps > 1
        else torch.zeros(1, device=device)
    )
    knots = torch.arange(n_basis, device=device, dtype=t.dtype)
    return torch.clamp(1 - (t[:, None] - knots[None]).abs(), min=0.0)


def local_frames(parents: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Origin ``(B, 2)`` [m] and heading ``(B,)`` [rad] of each parent's first state."""
    return parents[:, 0, :2], parents[:, 0, 2]


def to_local(xy: np.ndarray, origin: np.ndarray, heading: np.ndarray) -> np.ndarray:
    """Map-frame points ``(B, ..., 2)`` → each parent's local frame (unscaled) [m]."""
    c, s = np.cos(heading), np.sin(heading)
    shape = (-1,) + (1,) * (xy.ndim - 2)
    d = xy - origin.reshape((*shape, 2))
    c, s = c.reshape(shape), s.reshape(shape)
    return np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], axis=-1)


def traj_features(
    parents: np.ndarray, observer_xy: np.ndarray, reach_m: float, max_speed_mps: float
) -> np.ndarray:
    """``parents (B, T, 4)``, observer positions ``(B, T, 2)`` [m] → token features ``(B, T, 8)``."""
    B, T, _ = parents.shape
    origin, h0 = local_frames(parents)
    p = to_local(parents[..., :2], origin, h0) / reach_m
    o = to_local(observer_xy, origin, h0) / reach_m
    dh = parents[..., 2] - h0[:, None]
    tfrac = np.broadcast_to(np.linspace(0.0, 1.0, T), (B, T))
    feats = [p[..., 0], p[..., 1], np.cos(dh), np.sin(dh), parents[..., 3] / max_speed_mps, tfrac]
    feats += [np.clip(o[..., 0], -3, 3), np.clip(o[..., 1], -3, 3)]
    return np.stack(feats, axis=-1).astype(np.float32)


def local_raster(
    grid: torch.Tensor,
    extent: tuple[float, float, float, float],
    parents: np.ndarray,
    reach_m: float,
    cfg: CriticConfig,
) -> torch.Tensor:
    """Sample the global raster ``grid (13, H, W)`` on each parent's local grid → ``(B, 14, G, G)``.

    Written for speed (this is about a fifth of the critic's latency): float32 coordinates,
    sampling from a crop of the raster (:func:`_crop`), and one preallocated output.
    """
    B = parents.shape[0]
    G = cfg.raster_px
    side = cfg.raster_span * 2 * reach_m
    u = np.linspace(-0.2 * side, 0.8 * side, G)  # more room ahead than behind
    w = np.linspace(-0.5 * side, 0.5 * side, G)
    U, W = (a.astype(np.float32) for a in np.meshgrid(u, w))  # rows: lateral, columns: ahead
    origin, h0 = local_frames(parents)
    c = np.cos(h0).astype(np.float32)[:, None, None]
    s = np.sin(h0).astype(np.float32)[:, None, None]
    xmin, ymin, xmax, ymax = extent
    C, H, Wd = grid.shape
    # Pixel coordinates (cell centres at integers, as grid_sample's align_corners=True).
    fx, fy = np.float32((Wd - 1) / (xmax - xmin)), np.float32((H - 1) / (ymax - ymin))
    px = (origin[:, 0, None, None] - xmin).astype(np.float32) * fx + (c * U - s * W) * fx
    py = (origin[:, 1, None, None] - ymin).astype(np.float32) * fy + (s * U + c * W) * fy
    inb = (px >= 0) & (px <= Wd - 1) & (py >= 0) & (py <= H - 1)
    sub, x0, y0 = _crop(grid, px, py)
    pts = np.empty((B * G, G, 2), dtype=np.float32)
    pts[..., 0] = ((px - x0) * np.float32(2 / max(sub.shape[2] - 1, 1)) - 1).reshape(B * G, G)
    pts[..., 1] = ((py - y0) * np.float32(2 / max(sub.shape[1] - 1, 1)) - 1).reshape(B * G, G)
    smp = F.grid_sample(
        sub[None], torch.from_numpy(pts)[None], mode="bilinear", padding_mode="border",
        align_corners=True,
    )  # fmt: skip
    smp = smp.view(C, B, G, G)
    scale = 0.05 * reach_m
    out = torch.empty((B, N_MAP_CHANNELS, G, G), dtype=smp.dtype)
    out[:, 0:3] = torch.tanh(smp[0:3] / scale).transpose(0, 1)
    ct, st = torch.from_numpy(c), torch.from_numpy(s)  # (B, 1, 1)
    # Masks as they are; directions rotated into the local frame: (cos(θ − h0), sin(θ − h0)).
    for i in (3, 6, 9):
        out[:, i] = smp[i]
        dc, ds = smp[i + 1], smp[i + 2]
        out[:, i + 1] = dc * ct + ds * st
        out[:, i + 2] = ds * ct - dc * st
    out[:, 12] = torch.tanh(smp[12] / scale)
    out[:, 13] = torch.from_numpy(inb)
    return out


def _crop(grid: torch.Tensor, px: np.ndarray, py: np.ndarray) -> tuple[torch.Tensor, int, int]:
    """The part of ``grid (C, H, W)`` that pixel coordinates ``px, py`` touch, and its offset.

    One call's parents mostly share their first state, so their windows overlap: sampling a
    small contiguous crop stays in cache, where the whole marine raster (512² × 13 floats) missed
    it at every point (about 5 of the critic's 50 ms). Exact: every point lies inside the crop,
    and the crop's edges are the raster's wherever points fall outside it, so the border clamp is
    the same."""
    _C, H, W = grid.shape
    x0 = int(np.clip(np.floor(px.min()) - 1, 0, W - 1))
    x1 = int(np.clip(np.ceil(px.max()) + 1, 0, W - 1))
    y0 = int(np.clip(np.floor(py.min()) - 1, 0, H - 1))
    y1 = int(np.clip(np.ceil(py.max()) + 1, 0, H - 1))
    if x1 - x0 < 1 or y1 - y0 < 1 or (x1 - x0 + 1) * (y1 - y0 + 1) > 0.5 * H * W:
        return grid, 0, 0
    return grid[:, y0 : y1 + 1, x0 : x1 + 1].contiguous(), x0, y0


def rule_tokens(scenario) -> np.ndarray:
    """Vocabulary indices of the domain token and of each rule that applies ``(R,)``."""
    ids = [RULE_VOCAB.index(f"<{scenario.domain}>")]
    ids += [RULE_VOCAB.index(r.id) for r in scenario.rules if r.id in RULE_VOCAB]
    return np.asarray(ids, dtype=np.int64)


def rule_text_pairs(scenario) -> list[tuple[str, str]]:
    """``(rule id, text)`` of each constraint token, in :func:`rule_tokens` order. The domain
    token has no text: a scenario's free-form summary is not a constraint."""
    pairs = [(f"<{scenario.domain}>", "")]
    pairs += [(r.id, r.text or r.id) for r in scenario.rules if r.id in RULE_VOCAB]
    return pairs


def count_parameters(net: nn.Module) -> int:
    return sum(math.prod(p.shape) for p in net.parameters())
