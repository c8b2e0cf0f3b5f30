"""Critic checkpoints: a round trip works; a tampered, mismatched or missing one fails clearly."""

from __future__ import annotations

import json

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from trace_forecast.critic.config import (  # noqa: E402
    CONFIG_NAME,
    WEIGHTS_NAME,
    CriticConfig,
    write_checkpoint_config,
)
from trace_forecast.critic.inference import CounterfactualCritic, load_critic  # noqa: E402
from trace_forecast.critic.toy import toy_scenario  # noqa: E402
from trace_forecast.errors import CheckpointError  # noqa: E402

TINY = CriticConfig(k_heads=3, d_model=16, n_heads=2, n_layers=1, raster_px=8, patch_px=4)


def _save(tmp_path, cfg=TINY, seed=0):
    torch.manual_seed(seed)
    c = CounterfactualCritic(cfg)
    torch.save(c.net.state_dict(), tmp_path / WEIGHTS_NAME)
    write_checkpoint_config(tmp_path, cfg, tmp_path / WEIGHTS_NAME, training={"note": "test"})
    return c


def _parents(sc, n=4):
    from trace_forecast.sim.kinematics import rollout

    init = np.tile([20.0, 25.0, 0.0, 0.9], (n, 1))
    u = np.zeros((n, sc.n_steps, 2))
    u[:, :, 1] = np.linspace(-0.05, 0.05, n)[:, None]
    return rollout(init, u, sc.dt_s, sc.limits)


def test_round_trip_gives_identical_counterfactuals(tmp_path):
    c = _save(tmp_path)
    sc = toy_scenario("marine")
    p = _parents(sc)
    back = load_critic(tmp_path)
    assert back.cfg == TINY
    np.testing.assert_array_equal(back.counterfactuals(sc, p, 0.0), c.counterfactuals(sc, p, 0.0))


def test_tampered_weights_are_rejected(tmp_path):
    _save(tmp_path)
    w = tmp_path / WEIGHTS_NAME
    data = bytearray(w.read_bytes())
    data[len(data) // 2] ^= 0xFF
    w.write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match="sha256"):
        load_critic(tmp_path)


def test_weights_of_another_architecture_are_rejected(tmp_path):
    _save(tmp_path)
    # Re-point the config at a different architecture; the hash still matches the file.
    doc = json.loads((tmp_path / CONFIG_NAME).read_text())
    doc["config"]["d_model"] = 32
    (tmp_path / CONFIG_NAME).write_text(json.dumps(doc))
    with pytest.raises(CheckpointError, match="do not fit the architecture"):
        load_critic(tmp_path)


def test_missing_or_malformed_config(tmp_path):
    with pytest.raises(CheckpointError, match="no critic config"):
        load_critic(tmp_path)
    _save(tmp_path)
    doc = json.loads((tmp_path / CONFIG_NAME).read_text())
    doc["config"]["surprise"] = 1
    (tmp_path / CONFIG_NAME).write_text(json.dumps(doc))
    with pytest.raises(CheckpointError, match="unknown fields"):
        load_critic(tmp_path)
    (tmp_path / CONFIG_NAME).write_text("{not json")
    with pytest.raises(CheckpointError, match="not valid JSON"):
        load_critic(tmp_path)


def test_pickled_objects_are_refused(tmp_path):
    _save(tmp_path)
    # A checkpoint that needs arbitrary unpickling (weights_only=True refuses it), with a valid hash.
    torch.save({"model": CriticConfig()}, tmp_path / WEIGHTS_NAME)
    write_checkpoint_config(tmp_path, TINY, tmp_path / WEIGHTS_NAME)
    with pytest.raises(CheckpointError, match="cannot load critic weights"):
        load_critic(tmp_path)


def test_shipped_checkpoint_loads_and_is_small():
    from trace_forecast.critic.inference import default_checkpoint_dir

    d = default_checkpoint_dir()
    if not (d / CONFIG_NAME).exists():
        pytest.skip("no shipped critic weights in this checkout")
    assert (d / WEIGHTS_NAME).stat().st_size < 4 * 2**20
    c = load_critic()
    sc = toy_scenario("marine")
    cf = c.counterfactuals(sc, _parents(sc), 0.0)
    assert cf.shape == (4, c.k, sc.n_steps + 1, 4) and np.isfinite(cf).all()
