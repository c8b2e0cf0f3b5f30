"""The critic network, its training loop (loss goes down, resume is exact) and its CLI."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from trace_forecast.critic.config import CriticConfig  # noqa: E402
from trace_forecast.critic.data import variant_data  # noqa: E402
from trace_forecast.critic.inference import CounterfactualCritic, load_critic  # noqa: E402
from trace_forecast.critic.toy import toy_marine_spec, toy_road_spec, toy_scenario  # noqa: E402
from trace_forecast.critic.train import batch_loss, train_critic  # noqa: E402

TINY = CriticConfig(k_heads=4, d_model=16, n_heads=2, n_layers=1, raster_px=8, patch_px=4)
TINY_Z = dataclasses.replace(TINY, noise_dim=3)
TOYS = {"m": toy_marine_spec(), "r": toy_road_spec()}


def test_counterfactual_shapes_start_and_kinematics():
    torch.manual_seed(0)
    sc = toy_scenario("marine")
    vd = variant_data(sc, "m", np.random.default_rng(0), n_eps=1, per_start=4)
    c = CounterfactualCritic(TINY)
    p = vd.parents[:6]
    for T in (sc.n_steps + 1, 11):  # full hypotheses and partial tree nodes
        cf = c.counterfactuals(sc, p[:, :T], 0.0, ())
        assert cf.shape == (6, TINY.k_heads, T, 4)
        np.testing.assert_array_equal(cf[:, :, 0], np.repeat(p[:, None, 0], TINY.k_heads, 1))
        np.testing.assert_array_equal(cf, c.counterfactuals(sc, p[:, :T], 0.0, ()))  # deterministic
    lim = sc.limits
    assert (cf[..., 3] <= lim.max_speed_mps + 1e-9).all() and (
        cf[..., 3] >= lim.min_speed_mps - 1e-9
    ).all()
    assert c.counterfactuals(sc, p[:0], 0.0).shape == (0, TINY.k_heads, sc.n_steps + 1, 4)


def test_counterfactuals_pass_the_exact_kinematic_check():
    from trace_forecast.world import model as wm

    sc = toy_scenario("road")
    vd = variant_data(sc, "r", np.random.default_rng(1), n_eps=1, per_start=4)
    cf = CounterfactualCritic(TINY).counterfactuals(sc, vd.parents[:8], 0.0)
    v = wm.WorldModel(sc).check(cf.reshape(-1, *cf.shape[2:]), t0_s=0.0)
    assert not any(r.startswith("kin.") for rs in v.reasons for r in rs)


def test_too_long_or_non_finite_parents_are_refused():
    from trace_forecast.errors import TrajectoryError

    sc = toy_scenario("marine")
    c = CounterfactualCritic(TINY)
    with pytest.raises(TrajectoryError, match="up to 31 waypoints"):
        c.counterfactuals(sc, np.zeros((1, 40, 4)), 0.0)
    bad = np.zeros((1, 5, 4))
    bad[0, 2, 0] = np.nan
    with pytest.raises(TrajectoryError, match="non-finite"):
        c.counterfactuals(sc, bad, 0.0)


def test_loss_decreases_on_a_fixed_batch():
    torch.manual_seed(0)
    sc = toy_scenario("marine")
    vd = variant_data(sc, "m", np.random.default_rng(2), n_eps=1, per_start=4)
    c = CounterfactualCritic(TINY)
    c.net.train()
    opt = torch.optim.Adam(c.net.parameters(), lr=3e-3)
    idx = np.arange(min(16, len(vd.parents)))
    losses = []
    for _ in range(40):
        opt.zero_grad()
        loss, _parts = batch_loss(c, vd, idx, sc.n_steps + 1)
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert np.mean(losses[-5:]) < np.mean(losses[:5]) - 0.05, losses


def test_noise_input_is_deterministic_per_call_but_differs_across_parents():
    torch.manual_seed(0)
    sc = toy_scenario("marine")
    vd = variant_data(sc, "m", np.random.default_rng(4), n_eps=1, per_start=4)
    assert CounterfactualCritic(TINY).noise(vd.parents[:2], 0.0) is None
    c = CounterfactualCritic(TINY_Z)
    with torch.no_grad():  # a visible noise branch (its last layer starts near zero)
        c.net.noise_head[-1].weight.normal_(std=0.5)
    p = np.repeat(vd.parents[:1], 2, axis=0)  # the same parent twice in one batch
    cf = c.counterfactuals(sc, p, 0.0)
    np.testing.assert_array_equal(cf, c.counterfactuals(sc, p, 0.0))  # same call, same output
    gap = np.abs(cf[0] - cf[1])[..., :2].max()
    assert gap > 1e-3, gap  # identical parents get different draws, so different counterfactuals
    z = c.noise(p, 0.0)
    assert z.shape == (2, TINY_Z.k_heads, 3) and z.dtype == np.float32
    assert not np.array_equal(z, c.noise(p, 1.0))  # t0 is part of the seed
    with torch.inference_mode(), pytest.raises(ValueError, match="noise input"):
        c.net(*_net_inputs(c, sc, p), None)


def _net_inputs(c, sc, p):
    from trace_forecast.critic.model import local_raster, traj_features

    ctx = c.scene(sc)
    obs = sc.observer.states(sc.dt_s * np.arange(p.shape[1]))[None, :, :2].repeat(len(p), 0)
    feats = torch.from_numpy(traj_features(p, obs, ctx["reach_m"], sc.limits.max_speed_mps))
    lmap = local_raster(ctx["st"].grid, ctx["st"].extent, p, ctx["reach_m"], c.cfg)
    return feats, lmap, ctx["rule_ids"], None


def test_resume_continues_exactly(tmp_path):
    kw = {
        "cfg": TINY_Z,  # the noise path too: the draws come from the step's generator
        "specs": TOYS,
        "batch_per_family": 4,
        "n_variants": 1,
        "ckpt_every": 2,
        "progress": False,
        "seed": 3,
    }
    full = train_critic(steps=4, out_dir=tmp_path / "a", **kw)
    part = train_critic(steps=4, out_dir=tmp_path / "b", stop_after=2, **kw)
    assert part["interrupted"] and not (tmp_path / "b" / "critic.pt").exists()
    done = train_critic(steps=4, out_dir=tmp_path / "b", resume=True, **kw)
    np.testing.assert_allclose(np.array(done["history"]), np.array(full["history"]), rtol=1e-5)
    a, b = load_critic(tmp_path / "a"), load_critic(tmp_path / "b")
    for (ka, va), (kb, vb) in zip(
        a.net.state_dict().items(), b.net.state_dict().items(), strict=True
    ):
        assert ka == kb and torch.allclose(va, vb, atol=1e-6)
    meta = json.loads((tmp_path / "a" / "critic.json").read_text())
    assert meta["training"]["steps"] == 4 and len(meta["weights_sha256"]) == 64


def test_cli_train_and_eval(tmp_path):
    from typer.testing import CliRunner

    from trace_forecast.cli.main import app
    from trace_forecast.critic.text import TEXT_TABLE_NAME, sentence_encoder_available

    out = tmp_path / "ck"
    # The default recipe embeds the rule texts (the `text` extra); without it, rule ids only.
    enc = "minilm" if sentence_encoder_available() else "rule_ids"
    r = CliRunner().invoke(
        app,
        [
            *f"critic train --steps 2 --variants 1 --json --constraint-encoder {enc}".split(),
            "--out",
            str(out),
        ],
    )
    assert r.exit_code == 0, r.output
    assert (out / TEXT_TABLE_NAME).exists() == (enc == "minilm")
    assert json.loads(r.output.strip().splitlines()[-1])["steps"] == 2
    r = CliRunner().invoke(
        app,
        ["critic", "eval", "--episodes", "1", "--tasks", "T4", "--checkpoint", str(out), "--json"],
    )
    assert r.exit_code == 0, r.output
    res = json.loads(r.output)
    (task,) = res
    for key in ("accept_rate", "novel_coverage_per_sample", "baseline_novel_coverage_per_sample"):
        assert 0.0 <= res[task][key] < 1e6
    assert 0.0 <= res[task]["accept_rate"] <= 1.0


def test_noise_only_heads_are_exchangeable_draws():
    with pytest.raises(ValueError, match="noise_dim"):
        CriticConfig(noise_only_heads=True)
    torch.manual_seed(0)
    sc = toy_scenario("marine")
    vd = variant_data(sc, "m", np.random.default_rng(4), n_eps=1, per_start=4)
    cfg = dataclasses.replace(TINY_Z, noise_only_heads=True)
    c = CounterfactualCritic(cfg)
    assert c.net.head is None
    with torch.no_grad():
        c.net.noise_head[-1].weight.normal_(std=0.5)
    p = vd.parents[:2]
    z = c.noise(p, 0.0)
    with torch.inference_mode():
        a = c.latent_offsets(sc, p, 0.0, z)
        # Permuting the draws permutes the heads: no head has a meaning of its own.
        b = c.latent_offsets(sc, p, 0.0, np.ascontiguousarray(z[:, ::-1]))
    torch.testing.assert_close(a.flip(1), b)
    assert a.shape == (2, cfg.k_heads, sc.n_steps, 2)


def test_validation_split_is_variants_not_the_test_geometry():
    from trace_forecast.critic.evaluate import EVAL_SEED_BASE, VAL_SEED, eval_scenarios

    test = eval_scenarios("T2", 2, "test")
    same_map = eval_scenarios("T2", 2, "val")
    assert same_map[0][0].spec == test[0][0].spec  # other episodes on the test geometry
    val = eval_scenarios("T2", 2, "val-variants")
    assert [s for _, s in test] == [EVAL_SEED_BASE, EVAL_SEED_BASE + 1]
    assert [s for _, s in val] == [s for _, s in same_map] == [VAL_SEED, VAL_SEED + 1]
    again = eval_scenarios("T2", 2, "val-variants")
    for (a, _), (b, _) in zip(val, again, strict=True):  # deterministic
        assert a.spec.model_dump() == b.spec.model_dump()
    ini = lambda sc: sc.spec.target.initial  # noqa: E731
    assert all(ini(v) != ini(test[0][0]) for v, _ in val)  # not the evaluation geometry
    with pytest.raises(ValueError, match="split"):
        eval_scenarios("T2", 1, "train")


def test_screened_backtracking_halves_only_the_offsets_the_screen_rejects():
    torch.manual_seed(1)
    sc = toy_scenario("road")
    vd = variant_data(sc, "r", np.random.default_rng(5), n_eps=1, per_start=4)
    plain = CounterfactualCritic(TINY, backtrack=1)
    # Parents the screen passes: shrinking a head's offset moves it towards a clean trajectory.
    idx = np.flatnonzero(plain.screen(sc, vd.parents, vd.t0_s))[:12]
    assert len(idx) >= 4
    p, t0 = vd.parents[idx], vd.t0_s[idx]
    with torch.no_grad():  # large offsets, so that some counterfactuals leave the road
        plain.net.head[-1].bias.normal_(std=1.0)
    screened = CounterfactualCritic(TINY, net=plain.net, backtrack=2)
    a = plain.counterfactuals(sc, p, t0)
    b = screened.counterfactuals(sc, p, t0)
    B, K, T, _ = a.shape
    ok = plain.screen(sc, a.reshape(B * K, T, 4), np.repeat(t0, K)).reshape(B, K)
    assert ok.any() and not ok.all(), ok.mean()
    np.testing.assert_array_equal(b[ok], a[ok])  # passing heads are untouched
    assert not np.allclose(b[~ok], a[~ok])
    # The retried heads are the network's offsets at half size, rolled out the same way.
    with torch.inference_mode():
        half = plain.controls(sc, p, 0.5 * plain.latent_offsets(sc, p, t0)).double().numpy()
    from trace_forecast.sim.kinematics import rollout

    want = rollout(np.repeat(p[:, 0], K, 0), half.reshape(B * K, T - 1, 2), sc.dt_s, sc.limits)
    np.testing.assert_allclose(b[~ok], want.reshape(B, K, T, 4)[~ok], atol=1e-6)
    with pytest.raises(ValueError, match="backtrack"):
        CounterfactualCritic(TINY, backtrack=0)


def test_backtracking_raises_the_shipped_critics_acceptance_on_t5():
    from trace_forecast import make_scenario
    from trace_forecast.critic.data import offline_parents
    from trace_forecast.propose.backends.offline import OfflineProposer
    from trace_forecast.sim.episode import make_episode
    from trace_forecast.world import model as wm_mod

    sc = make_scenario("T5")
    wm = wm_mod.WorldModel(sc)
    acc = {}
    for r in (1, 2):
        critic = load_critic(backtrack=r)
        n_ok = n = 0
        for seed in (500, 501, 502):  # the test split's episodes (`critic eval`)
            ep = make_episode(sc, seed)
            for i in (0, 4):
                t0, obs = float(ep.update_times_s[i]), tuple(ep.observations_until(i))
                par = offline_parents(OfflineProposer(seed=seed), sc, ep, i, 16, i)
                cf = critic.counterfactuals(sc, par, t0, obs).reshape(-1, par.shape[1], 4)
                n_ok += int(np.sum(wm.check(cf, t0_s=t0, observations=obs).feasible))
                n += len(cf)
        acc[r] = n_ok / n
    assert acc[2] > acc[1], acc


def test_cli_defaults_and_python_default_are_the_shipped_recipe():
    from trace_forecast.critic.config import RECIPE, read_checkpoint_config, recipe
    from trace_forecast.critic.inference import default_checkpoint_dir

    shipped, _, _ = read_checkpoint_config(default_checkpoint_dir())
    assert recipe() == dataclasses.replace(shipped)  # the shipped checkpoint is the recipe
    for key, value in RECIPE.items():
        assert getattr(shipped, key) == value
    # An old config that predates a field loads with the field's original default.
    assert CriticConfig.from_dict({"k_heads": 8}).hinge_linear == 0.0


def test_lattice_targets_are_spread_members_of_the_variants_own_ground_truth():
    from trace_forecast.critic.targets import lattice_targets
    from trace_forecast.evaluate.groundtruth import ground_truth

    sc = toy_scenario("road")
    vd = variant_data(sc, "r", np.random.default_rng(3), n_eps=2, per_start=4)
    t0, est = vd.estimates[0]
    # One Γ* keeps the test short; the other episode's parents at the same t0 start elsewhere
    # and must get none of its members.
    assert (vd.t0_s == t0).sum() > (np.isclose(vd.parents[:, 0, :2], est.state[:2]).all(1)).sum()
    vd = dataclasses.replace(vd, estimates=vd.estimates[:1])
    k = 8
    got = lattice_targets(vd, k, np.random.default_rng(0))
    assert got is not None
    tg, mask = got
    assert tg.shape == (len(vd.parents), k, sc.n_steps + 1, 2) and mask.shape == tg.shape[:2]
    eps = float(sc.spec.evaluation.epsilon_m)
    g = np.asarray(ground_truth(sc, est).trajectories, float)[..., :2]
    mine = (vd.t0_s == t0) & np.all(np.isclose(vd.parents[:, 0, :2], est.state[:2]), axis=1)
    assert mask[mine].sum() >= 2 * mine.sum() and not mask[~mine].any()
    dist = lambda a, b: np.linalg.norm(a - b, axis=-1).max(-1)  # noqa: E731
    for i in np.flatnonzero(mine):
        kept = tg[i, mask[i]]
        # each target is a Γ* member, within the L_div margin of its parent and 2 ε apart
        assert all(dist(g, t).min() < 1e-4 for t in kept)
        d_par = dist(kept, vd.parents[i, :, :2])
        assert (d_par >= 2 * eps - 1e-4).all() and (d_par <= 5 * eps + 1e-4).all()
        pair = dist(kept[:, None], kept[None])
        assert (pair[~np.eye(len(kept), dtype=bool)] >= 2 * eps - 1e-4).all()
    assert (
        lattice_targets(dataclasses.replace(vd, estimates=()), k, np.random.default_rng(0)) is None
    )


@pytest.mark.parametrize(
    "opts, match",
    [
        (["--fit-targets", "bogus"], "fit_targets must be 'perturbations' or 'lattice'"),
        (["--constraint-encoder", "bogus"], "constraint_encoder must be"),
        (["--noise-only-heads", "--noise-dim", "0"], "noise_only_heads needs noise_dim > 0"),
    ],
)
def test_cli_train_refuses_a_config_it_cannot_build_with_one_clear_error(
    opts, match, tmp_path, monkeypatch, capsys
):
    import sys

    from trace_forecast.cli.main import main

    out = tmp_path / "ck"
    argv = ["trace-forecast", "critic", "train", "--steps", "1", "--out", str(out), *opts]
    monkeypatch.setattr(sys, "argv", argv)
    with pytest.raises(SystemExit) as e:
        main()
    err = capsys.readouterr().err
    assert e.value.code == 3 and match in err and "--help" in err and "Traceback" not in err
    assert not out.exists()  # refused before any data was built


def test_resume_refuses_a_state_written_by_other_settings_before_building_data(
    tmp_path, monkeypatch
):
    from trace_forecast.critic import train as tr
    from trace_forecast.errors import CheckpointError

    kw = {"specs": TOYS, "batch_per_family": 4, "n_variants": 1, "ckpt_every": 2}
    kw |= {"progress": False, "seed": 3, "out_dir": tmp_path}
    part = train_critic(steps=4, cfg=TINY, stop_after=2, **kw)
    assert part["interrupted"]

    def no_data(*a, **k):
        raise AssertionError("the data were built before the refusal")

    monkeypatch.setattr(tr, "build_dataset", no_data)
    for change, named in (
        ({"cfg": dataclasses.replace(TINY, beta=0.5)}, "config.beta"),
        ({"cfg": dataclasses.replace(TINY, fit_targets="lattice")}, "config.fit_targets"),
        ({"cfg": TINY, "steps": 6}, "steps"),
        ({"cfg": TINY, "seed": 4}, "seed"),
    ):
        args = {**kw, "steps": 4, **change}
        with pytest.raises(CheckpointError, match=rf"other settings \({named}\).*delete it"):
            train_critic(resume=True, **args)
    other = tmp_path / "other"
    other.mkdir()
    torch.save([1, 2], other / tr.STATE_NAME)  # loads under weights_only, but is no state
    with pytest.raises(CheckpointError, match="not a training state"):
        train_critic(resume=True, cfg=TINY, steps=4, **{**kw, "out_dir": other})
    monkeypatch.undo()
    done = train_critic(steps=4, cfg=TINY, resume=True, **kw)  # the same settings: resumes
    assert (
        len(done["history"]) == 4
        and "--fit-targets"
        not in (json.loads((tmp_path / "critic.json").read_text())["training"]["command"])
    )


def test_the_recorded_command_names_lattice_targets(tmp_path):
    cfg = dataclasses.replace(TINY, fit_targets="lattice")
    train_critic(steps=1, cfg=cfg, specs={"r": TOYS["r"]}, n_variants=1, batch_per_family=2,
                 progress=False, out_dir=tmp_path)  # fmt: skip
    meta = json.loads((tmp_path / "critic.json").read_text())
    assert "--fit-targets lattice" in meta["training"]["command"]
    assert meta["config"]["fit_targets"] == "lattice"
