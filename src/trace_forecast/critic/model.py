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


def _cross_kv(mha: nn.MultiheadAttention, mem: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The keys and values ``(L, U, E)`` of ``mha`` for memories ``mem (U, L, E)``, computed as
    :func:`torch.nn.functional.multi_head_attention_forward` computes them."""
    E = mha.embed_dim
    kv = F.linear(mem.transpose(1, 0), mha.in_proj_weight[E:], mha.in_proj_bias[E:])
    return kv[..., :E], kv[..., E:]


def _cross_attention_shared(
    mha: nn.MultiheadAttention,
    x: torch.Tensor,
    kv: tuple[torch.Tensor, torch.Tensor],
    slots: np.ndarray | None,
) -> torch.Tensor:
    """``mha(x, m, m, need_weights=False)[0]`` with ``m = mem[slots]``, from the keys and values
    ``kv`` of the distinct memories (:func:`_cross_kv`), without building ``m``.

    ``x (B, n, d)`` queries, ``slots (B,)`` the memory of each query row (None: ``U = B``). The
    operations of :func:`torch.nn.functional.multi_head_attention_forward`'s path for
    ``need_weights=False`` (packed projection, ``scaled_dot_product_attention``, output
    projection), with the key/value projection done once per distinct memory. With one memory
    (the usual call) the B parents' queries go through one attention call of ``B·n`` rows per
    head instead of ``B`` calls of ``n``: attention rows are independent, so only the per-call
    overhead goes. Bit for bit the same as the module on torch 2.13's CPU kernels (checked on
    TRACE's recorded calls by ``benchmarks/compare_critic_outputs.py``; rerun it after a torch
    upgrade: a kernel whose rounding depends on the row count would show there).
    """
    E, H = mha.embed_dim, mha.num_heads
    hd = E // H
    B, n, _ = x.shape
    k, v = kv
    L, U, _ = k.shape
    q = F.linear(x.transpose(1, 0), mha.in_proj_weight[:E], mha.in_proj_bias[:E])  # (n, B, E)
    if U == 1:
        qh = q.reshape(n * B, H, hd).transpose(0, 1)[None]  # (1, H, n·B, hd)
        kh = k.reshape(L, H, hd).transpose(0, 1)[None]
        vh = v.reshape(L, H, hd).transpose(0, 1)[None]
        o = F.scaled_dot_product_attention(qh, kh, vh)[0]  # (H, n·B, hd)
        o = o.transpose(0, 1).reshape(n * B, E)
    else:
        if slots is not None:
            idx = torch.from_numpy(np.asarray(slots, dtype=np.int64)).to(k.device)
            k, v = k[:, idx], v[:, idx]  # (L, B, E)
        qh = q.view(n, B * H, hd).transpose(0, 1).view(B, H, n, hd)
        kh = k.reshape(L, B * H, hd).transpose(0, 1).view(B, H, L, hd)
        vh = v.reshape(L, B * H, hd).transpose(0, 1).view(B, H, L, hd)
        o = F.scaled_dot_product_attention(qh, kh, vh).permute(2, 0, 1, 3).reshape(n * B, E)
    o = F.linear(o, mha.out_proj.weight, mha.out_proj.bias)
    return o.view(n, B, E).transpose(1, 0)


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

    def _traj_tokens(self, traj: torch.Tensor) -> torch.Tensor:
        """``traj (B, T, 8)`` → trajectory tokens ``(B, ceil(T / traj_patch), d)``."""
        B, T, _ = traj.shape
        tp = self.cfg.traj_patch
        # Trajectory patches of tp waypoints (the last one repeated to fill): 3x fewer tokens.
        n_tok = -(-T // tp)
        pad = n_tok * tp - T
        if pad:
            traj = torch.cat([traj, traj[:, -1:].expand(B, pad, -1)], dim=1)
        return self.traj_in(traj.reshape(B, n_tok, -1)) + self.traj_pos[:n_tok]

    def _memory(
        self, local_map: torch.Tensor, rule_ids: torch.Tensor, rule_text: torch.Tensor | None
    ) -> torch.Tensor:
        """Map patch and constraint tokens ``(U, n_patch + R, d)`` for ``local_map (U, 14, G, G)``."""
        U = local_map.shape[0]
        m = self.patch(local_map).flatten(2).transpose(1, 2) + self.map_pos
        c = self.rule_emb(rule_ids)
        if self.text_proj is not None and rule_text is not None:
            c = c + self.text_proj(rule_text)
        return torch.cat([m, c.unsqueeze(0).expand(U, -1, -1)], dim=1)

    def _memory_weights_version(self) -> tuple:
        """The weights the memory's keys and values depend on, with their in-place versions (an
        optimiser step or ``load_state_dict`` bumps them): a change must not reuse a cache."""
        ps = [self.patch.weight, self.patch.bias, self.map_pos, self.rule_emb.weight]
        if self.text_proj is not None:
            ps += [self.text_proj.weight, self.text_proj.bias]
        for blk in self.blocks:
            ps += [blk.cross_attn.in_proj_weight, blk.cross_attn.in_proj_bias]
        return tuple((id(p), p._version) for p in ps)

    def infer(
        self,
        traj: torch.Tensor,
        local_map: torch.Tensor,
        slots: np.ndarray | None,
        rule_ids: torch.Tensor,
        rule_text: torch.Tensor | None = None,
        noise: torch.Tensor | None = None,
        cache: dict | None = None,
    ) -> torch.Tensor:
        """:meth:`forward` for inference (no autograd), with the map memory computed once per
        distinct first state: ``local_map (U, 14, G, G)`` holds the U distinct local rasters and
        ``slots (B,)`` which one each parent uses (None: U = B, parent b uses raster b).
        ``cache``: a dict for one scenario (one ``rule_ids``, ``rule_text``) that keeps the last
        memory's keys and values, reused for the same ``local_map`` object while the weights
        stay as they are (TRACE's three calls of one update share the root's raster).

        The same operations as :meth:`forward` on the same values, so the same outputs bit for
        bit: the map tokens and the cross-attention's keys and values depend only on a parent's
        first state, and one call's parents (the children of one tree level) share it, so
        computing them for each parent repeated the same work B times (the local raster, the
        patch convolution, the key/value projections and the copies of the memory: about 40 %
        of a call's time; the cross-attention over one memory is also one call, not B).
        """
        T = traj.shape[1]
        q = self._traj_tokens(traj)
        key = (id(local_map), self._memory_weights_version())
        hit = cache.get("memory") if cache is not None else None
        if hit is not None and hit[0] == key:
            kvs = hit[1]
        else:
            mem = self._memory(local_map, rule_ids, rule_text)  # (U, L, d)
            kvs = [_cross_kv(blk.cross_attn, mem) for blk in self.blocks]
            if cache is not None:
                # The entry keeps its map alive, so no later map can reuse that id while it lives.
                cache["memory"] = (key, kvs, local_map)
        for blk, kv in zip(self.blocks, kvs, strict=True):
            h = blk.n1(q)
            q = q + blk.self_attn(h, h, h, need_weights=False)[0]
            q = q + _cross_attention_shared(blk.cross_attn, blk.n2(q), kv, slots)
            q = q + blk.ff(blk.n3(q))
        return self._decode(q, T, noise)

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
        T = traj.shape[1]
        q = self._traj_tokens(traj)
        mem = self._memory(local_map, rule_ids, rule_text)
        for blk in self.blocks:
            q = blk(q, mem)
        return self._decode(q, T, noise)

    def _decode(self, q: torch.Tensor, T: int, noise: torch.Tensor | None) -> torch.Tensor:
        """Trajectory tokens after the blocks ``(B, n_tok, d)`` → offsets ``(B, M, T-1, 2)``."""
        B = q.shape[0]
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
    origin, h0 = local_frames(parents)
    return _local_raster(grid, extent, origin, np.cos(h0), np.sin(h0), reach_m, cfg)


def first_state_slots(parents: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
    """Rows of ``parents (B, T, 4)`` with distinct first positions and headings (bit for bit),
    and the slot ``(B,)`` of each parent among them (None when all B are distinct)."""
    key = np.ascontiguousarray(parents[:, 0, :3], dtype=np.float64).view(np.uint64)  # exact
    if len(key) and (key == key[0]).all():
        return np.zeros(1, dtype=np.int64), np.zeros(len(key), dtype=np.int64)
    _, first, slots = np.unique(key, axis=0, return_index=True, return_inverse=True)
    if len(first) == len(key):
        return np.arange(len(key)), None
    return first, slots.reshape(-1)


def local_raster_distinct(
    grid: torch.Tensor,
    extent: tuple[float, float, float, float],
    parents: np.ndarray,
    reach_m: float,
    cfg: CriticConfig,
    cache: dict | None = None,
) -> tuple[torch.Tensor, np.ndarray | None]:
    """:func:`local_raster` once per distinct first state: ``(U, 14, G, G)`` and the slots of
    :func:`first_state_slots` (parent b's raster is row ``slots[b]``; None: row b).

    The same rasters bit for bit: a parent's raster depends only on its first state, the sines
    and cosines are taken as there, and the crop covers the same points. ``cache``: a dict for
    one scenario and config that keeps the last call's rasters (TRACE's calls of one update
    share their first state, the root's)."""
    first, slots = first_state_slots(parents)
    key = np.ascontiguousarray(parents[first, 0, :3]).tobytes()  # all the rasters depend on
    hit = cache.get("raster") if cache is not None else None
    if hit is not None and hit[0] == key:
        return hit[1], slots
    origin, h0 = local_frames(parents)
    c, s = np.cos(h0), np.sin(h0)
    lmap = _local_raster(grid, extent, origin[first], c[first], s[first], reach_m, cfg)
    if cache is not None:
        cache["raster"] = (key, lmap)  # one assignment: a concurrent reader sees old or new
    return lmap, slots


def _local_raster(
    grid: torch.Tensor,
    extent: tuple[float, float, float, float],
    origin: np.ndarray,
    cos_h: np.ndarray,
    sin_h: np.ndarray,
    reach_m: float,
    cfg: CriticConfig,
) -> torch.Tensor:
    """:func:`local_raster` for frames given by origins ``(B, 2)`` [m] and heading cosines and
    sines ``(B,)``."""
    B = origin.shape[0]
    G = cfg.raster_px
    side = cfg.raster_span * 2 * reach_m
    u = np.linspace(-0.2 * side, 0.8 * side, G)  # more room ahead than behind
    w = np.linspace(-0.5 * side, 0.5 * side, G)
    U, W = (a.astype(np.float32) for a in np.meshgrid(u, w))  # rows: lateral, columns: ahead
    c = cos_h.astype(np.float32)[:, None, None]
    s = sin_h.astype(np.float32)[:, None, None]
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
