"""The critic's inference path (`CriticNet.infer`: one map memory per distinct first state, a
cache across an update's calls) gives what `forward` gives, bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")  # the critic extra

from trace_forecast.critic.config import CriticConfig  # noqa: E402
from trace_forecast.critic.model import (  # noqa: E402
    N_MAP_CHANNELS,
    N_TRAJ_FEATURES,
    CriticNet,
    first_state_slots,
)

TINY = CriticConfig(
    k_heads=3, d_model=16, n_heads=2, n_layers=2, raster_px=8, patch_px=4, noise_dim=4
)


@pytest.fixture(scope="module")
def net():
    torch.set_num_threads(1)
    torch.manual_seed(0)
    return CriticNet(TINY).eval()


def _inputs(b, u, seed=1, t=11):
    g = torch.Generator().manual_seed(seed)
    traj = torch.randn(b, t, N_TRAJ_FEATURES, generator=g)
    maps = torch.rand(u, N_MAP_CHANNELS, TINY.raster_px, TINY.raster_px, generator=g)
    rules = torch.tensor([1, 2, 3])
    noise = torch.randn(b, TINY.k_heads, TINY.noise_dim, generator=g)
    return traj, maps, rules, noise


@pytest.mark.parametrize("b,u", [(6, 1), (7, 3), (5, 5)])
def test_infer_equals_forward_bit_for_bit(net, b, u):
    traj, maps, rules, noise = _inputs(b, u)
    slots = None if u == b else np.arange(b) % u  # U == B: parent b uses raster b
    per_parent = maps if slots is None else maps[torch.from_numpy(slots)]
    with torch.inference_mode():
        want = net(traj, per_parent, rules, noise=noise)
        got = net.infer(traj, maps, slots, rules, noise=noise)
    assert torch.equal(got, want)


def test_a_cached_memory_is_not_reused_after_the_weights_change(net):
    traj, maps, rules, noise = _inputs(4, 1, seed=2)
    slots = np.zeros(4, np.int64)
    cache: dict = {}
    with torch.inference_mode():
        first = net.infer(traj, maps, slots, rules, noise=noise, cache=cache)
        again = net.infer(traj, maps, slots, rules, noise=noise, cache=cache)
    assert torch.equal(first, again) and "memory" in cache
    w = net.blocks[0].cross_attn.in_proj_weight
    saved = w.detach().clone()
    try:
        with torch.no_grad():
            w.add_(0.05)  # in place, as an optimiser step or load_state_dict does
        with torch.inference_mode():
            cached = net.infer(traj, maps, slots, rules, noise=noise, cache=cache)
            fresh = net(traj, maps[torch.zeros(4, dtype=torch.long)], rules, noise=noise)
        assert torch.equal(cached, fresh) and not torch.equal(cached, first)
    finally:
        with torch.no_grad():
            w.copy_(saved)


def test_first_state_slots_groups_parents_by_exact_first_state():
    p = np.zeros((5, 3, 4))
    p[:, 0, 0] = [0.0, 1.0, 0.0, 1.0, 2.0]
    first, slots = first_state_slots(p)
    assert slots is not None and len(first) == 3
    assert (p[first[slots], 0] == p[:, 0]).all()  # every parent points at its own first state
    p[1, 0, 0] = np.nextafter(0.0, 1.0)  # one ulp apart is another state
    assert len(first_state_slots(p)[0]) == 4
    same = np.zeros((3, 3, 4))
    assert first_state_slots(same)[0].tolist() == [0] and first_state_slots(same)[1].tolist() == [
        0,
        0,
        0,
    ]
    p = np.arange(12.0).reshape(3, 1, 4)
    first, slots = first_state_slots(p)
    assert slots is None and first.tolist() == [0, 1, 2]
