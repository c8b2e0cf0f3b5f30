"""Rule-text embeddings of a ``minilm`` critic: the stored table, its fallback without the encoder,
its checks at load time, and (where the package is installed) the real sentence encoder."""

from __future__ import annotations

import json
import logging

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from trace_forecast.critic import text as text_mod  # noqa: E402
from trace_forecast.critic.config import WEIGHTS_NAME, CriticConfig, write_checkpoint_config  # noqa: E402
from trace_forecast.critic.inference import CounterfactualCritic, load_critic  # noqa: E402
from trace_forecast.critic.model import rule_text_pairs  # noqa: E402
from trace_forecast.critic.text import TEXT_DIM, TEXT_TABLE_NAME, TextTable  # noqa: E402
from trace_forecast.critic.toy import toy_scenario  # noqa: E402
from trace_forecast.errors import CheckpointError, MissingExtra  # noqa: E402

TINY_TEXT = CriticConfig(
    k_heads=3, d_model=16, n_heads=2, n_layers=1, raster_px=8, patch_px=4,
    constraint_encoder="minilm",
)  # fmt: skip


def _table(sc, seed=0):
    pairs = [p for p in rule_text_pairs(sc) if p[1]]
    emb = np.random.default_rng(seed).normal(size=(len(pairs), TEXT_DIM)).astype(np.float32)
    return TextTable([r for r, _ in pairs], [t for _, t in pairs], emb), pairs, emb


def _no_encoder(monkeypatch):
    monkeypatch.setattr(text_mod, "sentence_encoder_available", lambda: False)


def test_table_gives_stored_rows_and_zeros_for_the_domain_token(monkeypatch):
    _no_encoder(monkeypatch)
    sc = toy_scenario("marine")
    table, pairs, emb = _table(sc)
    got = table.embed(rule_text_pairs(sc))
    assert got.shape == (len(pairs) + 1, TEXT_DIM)
    assert not got[0].any()  # the domain token carries no text
    np.testing.assert_array_equal(got[1:], emb)


def test_unknown_text_without_encoder_falls_back_to_the_rule_and_warns(monkeypatch, caplog):
    _no_encoder(monkeypatch)
    sc = toy_scenario("marine")
    table, pairs, emb = _table(sc)
    rid = pairs[0][0]
    with caplog.at_level(logging.WARNING):
        got = table.embed([(rid, "A wording the critic never saw.")])
    np.testing.assert_array_equal(got[0], emb[0])
    assert "trace-forecast[text]" in caplog.text and rid in caplog.text
    with pytest.raises(MissingExtra, match=r"trace-forecast\[text\]"):
        table.embed([("rule.nobody.knows", "Some text.")])


def test_minilm_checkpoint_round_trip_and_tampered_table(tmp_path, monkeypatch):
    _no_encoder(monkeypatch)
    sc = toy_scenario("marine")
    table, _, _ = _table(sc)
    torch.manual_seed(0)
    c = CounterfactualCritic(TINY_TEXT, text_table=table)
    torch.save(c.net.state_dict(), tmp_path / WEIGHTS_NAME)
    table.save(tmp_path / TEXT_TABLE_NAME)
    write_checkpoint_config(
        tmp_path, TINY_TEXT, tmp_path / WEIGHTS_NAME, text_table=tmp_path / TEXT_TABLE_NAME
    )
    p = np.zeros((2, sc.n_steps + 1, 4))
    p[:, :, 0] = 20 + 0.9 * sc.dt_s * np.arange(sc.n_steps + 1)
    p[:, :, 1], p[:, :, 3] = 25.0, 0.9
    back = load_critic(tmp_path)
    np.testing.assert_array_equal(back.counterfactuals(sc, p, 0.0), c.counterfactuals(sc, p, 0.0))
    # The text changes the output: a zero table gives other counterfactuals.
    zero = TextTable(
        list(table._ids.values()), list(table.rows), np.zeros((len(table.rows), TEXT_DIM))
    )
    other = CounterfactualCritic(TINY_TEXT, net=back.net, text_table=zero)
    assert not np.allclose(other.counterfactuals(sc, p, 0.0), c.counterfactuals(sc, p, 0.0))
    with np.load(tmp_path / TEXT_TABLE_NAME) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["emb"] = arrays["emb"] + 1.0
    np.savez(tmp_path / TEXT_TABLE_NAME, **arrays)
    with pytest.raises(CheckpointError, match="rule-text table"):
        load_critic(tmp_path)
    (tmp_path / TEXT_TABLE_NAME).unlink()
    with pytest.raises(CheckpointError, match="missing"):
        load_critic(tmp_path)
    doc = json.loads((tmp_path / "critic.json").read_text())
    assert doc["text_table_file"] == TEXT_TABLE_NAME


def test_training_a_minilm_critic_needs_the_encoder(tmp_path, monkeypatch):
    from trace_forecast.critic import train as train_mod

    monkeypatch.setattr(train_mod, "sentence_encoder_available", lambda: False)
    with pytest.raises(MissingExtra, match=r"trace-forecast\[text\]"):
        train_mod.train_critic(steps=1, out_dir=tmp_path, cfg=TINY_TEXT, progress=False)


def test_real_sentence_encoder_embeds_rule_texts():
    pytest.importorskip(text_mod.SENTENCE_ENCODER_MODULE)
    e = text_mod.encode_texts(
        [
            "The target keeps at least the minimum separation from the observer at all times.",
            "The target always stays at least the minimum distance away from the observer.",
            "Drive on the right: the target must not drive in a lane against its direction.",
            "",
        ]
    )
    assert e.shape == (4, TEXT_DIM) and e.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(e[:3], axis=1), 1.0, atol=1e-4)
    assert not e[3].any()
    # A paraphrase lies closer than a different rule.
    assert e[0] @ e[1] > e[0] @ e[2] + 0.2
