"""Warm start by behaviour cloning of the heuristic (usvhunt_sb3.imitation)."""

from __future__ import annotations

import dataclasses
import json
import math

import gymnasium as gym
import numpy as np
import pytest
import torch as th
import yaml
from stable_baselines3.common.vec_env import DummyVecEnv

from usvhunt_sb3 import DPOMHPPO, HeuristicPolicy, HuntConfig, make_vec_env
from usvhunt_sb3.envs.usv_hunt import observed_active
from usvhunt_sb3.imitation import (
    PRETRAIN_DEFAULTS,
    Demonstrations,
    _append,
    _batch_losses,
    _episodes,
    _flatten,
    _minibatches,
    collect,
    evaluate_bc,
    fit,
    pretrain,
    validate_pretrain,
)
from usvhunt_sb3.zoo import uses_teacher, validate_hyperparams

SMALL = dict(n_usvs=3, n_evaders=1, t_max=20.0)
#: Hyperparameters of a seconds-long `train` run on usv_hunt-3v1 (the tests add a pretrain section).
TINY_TRAIN = {
    "n_envs": 1,
    "n_steps": 8,
    "batch_size": 24,
    "n_epochs": 1,
    "policy_kwargs": {"lstm_hidden_size": 16, "pre_rnn_arch": [16], "features_extractor_kwargs": {"embed_dim": 8}},
    "curriculum": None,
    "env_kwargs": {"t_max": 10.0},
}


def _model(config: HuntConfig, n_envs: int = 2, seed: int = 0) -> tuple[DPOMHPPO, object]:
    venv = make_vec_env(config, n_envs=n_envs, seed=seed)
    model = DPOMHPPO(
        env=venv,
        n_steps=8,
        batch_size=24,
        seed=seed,
        policy_kwargs=dict(lstm_hidden_size=16, pre_rnn_arch=[16], features_extractor_kwargs=dict(embed_dim=8)),
    )
    return model, venv


def test_validate_pretrain_defaults_and_errors():
    assert validate_pretrain({}) == PRETRAIN_DEFAULTS
    assert validate_pretrain({"steps": 10.0})["steps"] == 10
    with pytest.raises(ValueError, match=r"unknown key\(s\) \['stepz'\]"):
        validate_pretrain({"stepz": 3})
    with pytest.raises(ValueError, match=r"pretrain\.steps=-1 is out of range: must be an integer >= 0"):
        validate_pretrain({"steps": -1})
    with pytest.raises(ValueError, match=r"pretrain\.steps=0 \(no teacher play\) needs dagger_rounds >= 1"):
        validate_pretrain({"steps": 0, "dagger_rounds": 0})
    assert validate_pretrain({"steps": 0, "dagger_rounds": 1})["steps"] == 0
    with pytest.raises(ValueError, match=r"pretrain\.on_init must be true or false, got 'yes'"):
        validate_pretrain({"on_init": "yes"})
    with pytest.raises(ValueError, match=r"pretrain\.dagger_rounds=1\.5 is out of range: must be an integer >= 0"):
        validate_pretrain({"dagger_rounds": 1.5})
    with pytest.raises(ValueError, match=r"pretrain\.learning_rate=nan is out of range: allowed \[0, inf\)"):
        validate_pretrain({"learning_rate": float("nan")})
    with pytest.raises(ValueError, match=r"pretrain\.log_std=3 is out of range: allowed \[-5, 1\]"):
        validate_pretrain({"log_std": 3})
    with pytest.raises(ValueError, match=r"pretrain\.epochs must be an integer >= 1, got True"):
        validate_pretrain({"epochs": True})
    with pytest.raises(ValueError, match=r"pretrain\.teacher must be one of \['heuristic', 'bc_teacher'\], got 'ra"):
        validate_pretrain({"teacher": "random"})
    assert validate_pretrain({"teacher": "bc_teacher"})["teacher"] == "bc_teacher"
    with pytest.raises(ValueError, match=r"pretrain\.bucket must be true or false, got 'yes'"):
        validate_pretrain({"bucket": "yes"})


@pytest.mark.parametrize("bucket", [False, True])
def test_minibatches_cover_every_episode_once(bucket):
    lengths = np.random.default_rng(0).integers(1, 400, size=101)
    batches = _minibatches(lengths, 8, np.random.default_rng(1), bucket)
    assert sorted(np.concatenate(batches).tolist()) == list(range(101))
    assert [len(b) for b in batches].count(8) == 12


def test_bucketed_minibatches_pad_less_and_stay_shuffled():
    lengths = np.random.default_rng(0).integers(1, 400, size=320)

    def padded(batches):
        return sum(int(lengths[b].max()) * len(b) - int(lengths[b].sum()) for b in batches)

    plain = _minibatches(lengths, 32, np.random.default_rng(1), bucket=False)
    bucketed = _minibatches(lengths, 32, np.random.default_rng(1), bucket=True)
    assert padded(bucketed) < 0.25 * padded(plain)
    # The batch order is random (not shortest first) and differs between epochs.
    first = [int(lengths[b].max()) for b in bucketed]
    assert first != sorted(first)
    again = _minibatches(lengths, 32, np.random.default_rng(2), bucket=True)
    assert [b.tolist() for b in again] != [b.tolist() for b in bucketed]


def test_zoo_pretrain_section_is_validated():
    hp = validate_hyperparams({"pretrain": {"steps": 50}})
    assert hp["pretrain"]["steps"] == 50 and hp["pretrain"]["epochs"] == PRETRAIN_DEFAULTS["epochs"]
    assert validate_hyperparams({"pretrain": None})["pretrain"] is None
    with pytest.raises(ValueError, match="pretrain.epochs"):
        validate_hyperparams({"pretrain": {"epochs": -1}})


def test_collect_records_the_teacher_and_episode_bounds():
    config = HuntConfig(**{**SMALL, "t_max": 5.0})
    venv = make_vec_env(config, n_envs=2, seed=3)
    demo = collect(venv, HeuristicPolicy(config), steps=12)
    assert demo.actions.shape == (12, 6, 2) and demo.obs["friends"].shape == (12, 6, 2, 8)
    assert demo.starts[0].all() and demo.n_transitions == 72
    # 5-step episodes: every slot restarts after each truncation.
    assert np.array_equal(np.flatnonzero(demo.starts[:, 0]), [0, 5, 10])
    assert np.array_equal(np.flatnonzero(demo.dones[:, 0]), [4, 9])
    # The labels are the teacher's actions on those observations: replaying them gives the same.
    replay = HeuristicPolicy(config)
    for t in range(12):
        obs = {k: v[t] for k, v in demo.obs.items() if not k.startswith("global_")}
        np.testing.assert_allclose(replay(obs, episode_start=demo.starts[t]), demo.actions[t], atol=1e-6)
    # Every end here is the time limit: truncated, so no episode's return is known.
    assert np.array_equal(demo.truncated, demo.dones) and demo.truncated.any()
    segments, returns = _episodes(demo, gamma=0.5)
    assert sorted(seg[2] for seg in segments if seg[0] == 0) == [2, 5, 5]
    assert [seg[3] for seg in segments if seg[0] == 0] == [False, False, False]
    # Had they terminated (no truncation flags), the two ended episodes would be complete.
    terminated = dataclasses.replace(demo, truncated=None)
    assert [seg[3] for seg in _episodes(terminated, gamma=0.5)[0] if seg[0] == 0] == [True, True, False]
    # Discounted returns restart at episode ends.
    t = 4
    np.testing.assert_allclose(returns[t, 0], demo.rewards[t, 0], rtol=1e-6)
    np.testing.assert_allclose(returns[3, 0], demo.rewards[3, 0] + 0.5 * returns[4, 0], rtol=1e-6)


def test_fit_imitates_the_teacher():
    th.manual_seed(0)
    config = HuntConfig(**SMALL)
    model, venv = _model(config)
    demo = collect(venv, HeuristicPolicy(config), steps=40)
    first = fit(model.policy, demo, epochs=1, batch_episodes=4, learning_rate=3e-3)
    later = fit(model.policy, demo, epochs=15, batch_episodes=4, learning_rate=3e-3)
    assert later["bc_loss"] < 0.5 * first["bc_loss"]
    assert 0.0 <= later["padded_fraction"] < 1.0
    assert np.isfinite(later["value_loss"])
    # The fitted mean, run step by step through predict (the rollout path), matches the sequence fit.
    obs0 = {k: v[0] for k, v in demo.obs.items()}
    action, _ = model.predict(obs0, episode_start=np.ones(6, dtype=bool), deterministic=True)
    assert np.mean((np.clip(demo.actions[0], -1, 1) - action) ** 2) < 4 * later["bc_loss"] + 0.05


def test_fit_with_the_heading_speed_error_keeps_the_teachers_speed():
    """Every state labelled twice, with opposite unit actions: the student cannot tell the heading. The
    MSE fit shrinks its mean action towards 0 (a slower USV); the heading_speed error keeps it at the
    teacher's speed, 1."""
    config = HuntConfig(**SMALL)
    norms = {}
    for metric in ("mse", "heading_speed"):
        th.manual_seed(0)
        model, venv = _model(config)
        demo = collect(venv, HeuristicPolicy(config), steps=40)
        unit = demo.actions / np.maximum(np.linalg.norm(demo.actions, axis=-1, keepdims=True), 1e-6)
        flipped = Demonstrations(demo.obs, -unit, demo.starts, demo.rewards, demo.dones)
        both = Demonstrations.concat([Demonstrations(demo.obs, unit, demo.starts, demo.rewards, demo.dones), flipped])
        fit(model.policy, both, epochs=15, batch_episodes=4, learning_rate=3e-3, bc_metric=metric)
        obs0 = {k: v[0] for k, v in demo.obs.items()}
        action, _ = model.predict(obs0, episode_start=np.ones(6, dtype=bool), deterministic=True)
        norms[metric] = float(np.linalg.norm(action, axis=-1).mean())
    assert norms["mse"] < 0.3 and norms["heading_speed"] > 0.6, norms
    with pytest.raises(ValueError, match=r"pretrain\.bc_metric must be one of \['mse', 'heading_speed'\]"):
        validate_pretrain({"bc_metric": "l1"})


def test_evaluate_bc_measures_the_fit_without_training():
    th.manual_seed(0)
    config = HuntConfig(**SMALL)
    model, venv = _model(config)
    demo = collect(venv, HeuristicPolicy(config), steps=80)  # 40 steps generalise too little to measure
    held_out = collect(make_vec_env(config, n_envs=2, seed=5), HeuristicPolicy(config), steps=40)
    before = evaluate_bc(model.policy, held_out)
    weights = [p.detach().clone() for p in model.policy.parameters()]
    assert evaluate_bc(model.policy, held_out) == before  # deterministic, and no update
    assert all(th.equal(a, b) for a, b in zip(weights, model.policy.parameters(), strict=True))
    last = fit(model.policy, demo, epochs=15, batch_episodes=4, learning_rate=3e-3)
    on_train, after = evaluate_bc(model.policy, demo), evaluate_bc(model.policy, held_out)
    assert on_train["bc_loss"] == pytest.approx(last["bc_loss"], rel=0.5)  # the fit's own measure, after its updates
    assert after["bc_loss"] < 0.9 * before["bc_loss"]  # some of what was learnt carries over to unseen episodes
    assert math.isnan(after["value_loss"])  # every held-out episode was truncated: no known return
    assert np.isfinite(evaluate_bc(model.policy, dataclasses.replace(held_out, truncated=None))["value_loss"])


def test_bucketed_fit_imitates_with_less_padding():
    th.manual_seed(0)
    config = HuntConfig(**SMALL)
    model, venv = _model(config, n_envs=3)
    demo = collect(venv, HeuristicPolicy(config), steps=50)
    start = {k: v.clone() for k, v in model.policy.state_dict().items()}
    plain = fit(model.policy, demo, epochs=1, batch_episodes=4, learning_rate=3e-3)
    model.policy.load_state_dict(start)
    first = fit(model.policy, demo, epochs=1, batch_episodes=4, learning_rate=3e-3, bucket=True)
    later = fit(model.policy, demo, epochs=15, batch_episodes=4, learning_rate=3e-3, bucket=True)
    assert first["padded_fraction"] < plain["padded_fraction"]
    assert later["bc_loss"] < 0.5 * first["bc_loss"]


def _fit_twice(extractor_kwargs: dict, extractor_class=None) -> tuple[DPOMHPPO, Demonstrations, list[dict]]:
    """Fit one start without and with skip_padding: per run the weights, buffers, rows seen, history."""
    config = HuntConfig(**SMALL)
    venv = make_vec_env(config, n_envs=3, seed=0)
    kwargs = dict(lstm_hidden_size=16, pre_rnn_arch=[16], features_extractor_kwargs=extractor_kwargs)
    if extractor_class is not None:
        kwargs["features_extractor_class"] = extractor_class
    model = DPOMHPPO(env=venv, n_steps=8, batch_size=24, seed=0, policy_kwargs=kwargs)
    demo = collect(venv, HeuristicPolicy(config), steps=50)  # 20 s episodes: cut ones are shorter, so padding
    start = {k: v.clone() for k, v in model.policy.state_dict().items()}
    runs = []
    for skip in (False, True):
        rows: list[int] = []
        hook = model.policy.pi_features_extractor.register_forward_pre_hook(
            lambda _m, args, rows=rows: rows.append(next(iter(args[0].values())).shape[0])
        )
        model.policy.load_state_dict(start)
        th.manual_seed(7)
        history = fit(model.policy, demo, epochs=2, batch_episodes=4, learning_rate=3e-3, skip_padding=skip)
        hook.remove()
        state = {k: v.clone() for k, v in model.policy.state_dict().items()}
        runs.append({"state": state, "rows": rows, "history": history})
    return model, demo, runs


@pytest.mark.parametrize("extractor", ["feb", "minimap"])
def test_fit_skipping_padding_is_the_same_fit_for_stateless_encoders(extractor):
    from usvhunt_sb3.extractors.minimap import MinimapExtractor

    no_stats = {"standardize": False}  # the running standardisers are what padding changed (next test)
    cls, kw = (
        (None, {"embed_dim": 8, **no_stats})
        if extractor == "feb"
        else (MinimapExtractor, {"size": 5, "conv_channels": [4], "global_extractor_kwargs": no_stats})
    )
    _, _, (full, skip) = _fit_twice(kw, cls)
    padded = full["history"]["padded_fraction"]
    assert skip["history"]["padded_fraction"] == padded > 0.1
    # Only the real steps are encoded: the rows seen shrink by the padded fraction.
    assert sum(skip["rows"]) == pytest.approx((1 - padded) * sum(full["rows"]), rel=1e-6)
    # Padding reaches no loss term, so the fit is the same up to float rounding.
    assert skip["history"]["bc_loss"] == pytest.approx(full["history"]["bc_loss"], rel=1e-4)
    for key, value in full["state"].items():
        th.testing.assert_close(skip["state"][key], value, rtol=1e-4, atol=1e-5, msg=key)


def test_fit_skipping_padding_keeps_it_out_of_the_running_statistics():
    # Padding repeats the first recorded step of its slot; the FEB's standardisers must count real steps only.
    model, demo, (full, skip) = _fit_twice({"embed_dim": 8, "dropout": 0.2})
    assert sum(skip["rows"]) < sum(full["rows"])
    key = "evaders"
    items, mask = demo.obs[key], demo.obs[key + "_mask"] > 0.5  # (T, S, K, F), (T, S, K)
    real = items[mask]
    name = f"features_extractor.extractor.set_embeddings.{model.policy.pi_features_extractor.extractor._set_index[key]}"
    for run, want in ((skip, True), (full, False)):
        mean = run["state"][f"{name}.norm.running_mean"].numpy()
        count = float(run["state"][f"{name}.norm.count"])
        assert (count == 2 * len(real)) is want  # two epochs over every real row, and nothing else
        assert np.allclose(mean, real.mean(axis=0), rtol=1e-4, atol=1e-4) is want


def test_pretrain_runs_dagger_and_sets_log_std():
    config = HuntConfig(**SMALL)
    model, venv = _model(config)
    result = pretrain(model, config, venv, steps=20, dagger_rounds=1, dagger_steps=10, epochs=1, log_std=-1.5)
    assert result["env_steps"] == (20 + 10) * 6
    assert len(result["fits"]) == 2
    assert th.allclose(model.policy.log_std, th.full_like(model.policy.log_std, -1.5))
    assert result["bucket"] is False
    with pytest.raises(ValueError, match=r"unknown key\(s\) \['stepz'\]"):
        pretrain(model, config, venv, stepz=3)


def test_pretrain_without_teacher_play_runs_dagger_rounds_only(tmp_path):
    """``steps=0``: the learner plays from the first round, every recording is its own play."""
    config = HuntConfig(**SMALL)
    model, venv = _model(config)
    before = {k: v.clone() for k, v in model.policy.state_dict().items()}
    result = pretrain(model, config, venv, state_dir=tmp_path, steps=0, dagger_rounds=2, dagger_steps=10, epochs=1)
    assert result["env_steps"] == 2 * 10 * 6 and len(result["fits"]) == 2
    assert not (tmp_path / "recording_0.npz").exists() and (tmp_path / "recording_2.npz").is_file()
    after = model.policy.state_dict()
    assert any(not th.equal(before[k], after[k]) for k in before if "features_extractor" in k)


def test_pretrain_without_teacher_play_resumes_after_its_first_round(tmp_path, monkeypatch):
    config = HuntConfig(**SMALL)
    settings = dict(steps=0, dagger_rounds=2, dagger_steps=10, epochs=1)
    model, venv = _model(config)
    with monkeypatch.context() as patch:
        _interrupt_after(patch, lambda stage, fit_state: stage == 2 and fit_state is None)
        with pytest.raises(KeyboardInterrupt):
            pretrain(model, config, venv, state_dir=tmp_path, **settings)
    model, venv = _model(config)
    result = pretrain(model, config, venv, state_dir=tmp_path, **settings)
    assert result["resumed"] == 1 and len(result["fits"]) == 2 and result["env_steps"] == 2 * 10 * 6


def _interrupt_after(monkeypatch, when):
    """Make the warm start's state saver raise Ctrl-C right after the save for which ``when`` holds."""
    from usvhunt_sb3 import imitation

    original = imitation._WarmStartState.save

    def save(self, policy, stage, recorded, fit_state, *rest):
        original(self, policy, stage, recorded, fit_state, *rest)
        if when(stage, fit_state):
            raise KeyboardInterrupt

    monkeypatch.setattr(imitation._WarmStartState, "save", save)


def _dropout_model(config: HuntConfig) -> tuple[DPOMHPPO, object]:
    venv = make_vec_env(config, n_envs=2, seed=0)
    kwargs = dict(lstm_hidden_size=16, pre_rnn_arch=[16], features_extractor_kwargs=dict(embed_dim=8, dropout=0.2))
    return DPOMHPPO(env=venv, n_steps=8, batch_size=24, seed=0, policy_kwargs=kwargs), venv


def test_pretrain_resumed_mid_fit_gives_the_uninterrupted_weights(tmp_path, monkeypatch):
    config = HuntConfig(**SMALL)
    settings = dict(steps=20, dagger_rounds=0, epochs=3)
    model, venv = _dropout_model(config)
    whole = pretrain(model, config, venv, state_dir=tmp_path / "a", **settings)
    expected = [p.detach().clone() for p in model.policy.parameters()]

    with monkeypatch.context() as patch:
        _interrupt_after(patch, lambda stage, fit_state: fit_state is not None and fit_state["epoch"] == 2)
        model, venv = _dropout_model(config)
        with pytest.raises(KeyboardInterrupt):
            pretrain(model, config, venv, state_dir=tmp_path / "b", **settings)
    assert (tmp_path / "b" / "recording_0.npz").is_file()
    model, venv = _dropout_model(config)  # a new process: fresh weights, fresh worlds
    resumed = pretrain(model, config, venv, state_dir=tmp_path / "b", **settings)
    assert resumed["resumed"] == 1 and whole["resumed"] == 0
    assert resumed["env_steps"] == whole["env_steps"] == 20 * 6  # the teacher play is not counted twice
    assert resumed["fits"] == whole["fits"]
    for got, want in zip(model.policy.parameters(), expected, strict=True):
        assert th.equal(got, want)  # same optimiser moments, minibatch order and dropout draws


def test_pretrain_resumed_before_a_fit_gives_the_uninterrupted_weights(tmp_path, monkeypatch):
    config = HuntConfig(**SMALL)
    settings = dict(steps=20, dagger_rounds=0, epochs=2)
    model, venv = _dropout_model(config)
    pretrain(model, config, venv, **settings)
    expected = [p.detach().clone() for p in model.policy.parameters()]
    with monkeypatch.context() as patch:  # stop right after the recording is saved, before any epoch
        _interrupt_after(patch, lambda stage, fit_state: stage == 0 and fit_state is None)
        model, venv = _dropout_model(config)
        with pytest.raises(KeyboardInterrupt):
            pretrain(model, config, venv, state_dir=tmp_path, **settings)
    model, venv = _dropout_model(config)
    th.manual_seed(123)  # another process's RNG state: the saved one must replace it
    assert pretrain(model, config, venv, state_dir=tmp_path, **settings)["resumed"] == 1
    for got, want in zip(model.policy.parameters(), expected, strict=True):
        assert th.equal(got, want)


def test_pretrain_resumed_between_fits_plays_fresh_worlds(tmp_path, monkeypatch):
    config = HuntConfig(**SMALL)
    settings = dict(steps=20, dagger_rounds=1, dagger_steps=10, epochs=1, log_std=-1.5)
    model, venv = _model(config)
    with monkeypatch.context() as patch:
        _interrupt_after(patch, lambda stage, fit_state: stage == 1 and fit_state is None)
        with pytest.raises(KeyboardInterrupt):
            pretrain(model, config, venv, state_dir=tmp_path, **settings)
    assert not (tmp_path / "recording_1.npz").exists()
    model, venv = _model(config)
    (tmp_path / "recording_0.npz").rename(tmp_path / "kept.npz")
    with pytest.raises(ValueError, match="lacks recording_0.npz"):
        pretrain(model, config, venv, state_dir=tmp_path, **settings)
    (tmp_path / "kept.npz").rename(tmp_path / "recording_0.npz")
    result = pretrain(model, config, venv, state_dir=tmp_path, **settings)
    assert result["resumed"] == 1 and len(result["fits"]) == 2
    assert result["env_steps"] == (20 + 10) * 6
    assert th.allclose(model.policy.log_std, th.full_like(model.policy.log_std, -1.5))
    with np.load(tmp_path / "recording_0.npz") as teacher, np.load(tmp_path / "recording_1.npz") as learner:
        # The rebuilt VecEnv starts from the run's seed: the DAgger round must not replay those worlds.
        keys = [k for k in teacher.files if k.startswith("obs.")]
        assert not all(np.array_equal(teacher[k][0], learner[k][0]) for k in keys)
        assert learner["actions"].shape == (10, 6, 2)


def _interrupted_in_its_fit(tmp_path, monkeypatch) -> tuple[HuntConfig, DPOMHPPO, object]:
    """A warm start (20 teacher steps, 2 epochs) saved in ``tmp_path`` and interrupted in its fit."""
    config = HuntConfig(**SMALL)
    model, venv = _model(config)
    with monkeypatch.context() as patch:
        _interrupt_after(patch, lambda stage, fit_state: fit_state is not None)
        with pytest.raises(KeyboardInterrupt):
            pretrain(model, config, venv, state_dir=tmp_path, steps=20, dagger_rounds=0, epochs=2)
    return config, model, venv


def test_pretrain_state_of_other_settings_seed_or_teacher_is_refused(tmp_path, monkeypatch):
    config, model, venv = _interrupted_in_its_fit(tmp_path, monkeypatch)
    with pytest.raises(ValueError, match=r"differs in \['settings', 'pretrain.epochs'\]"):
        pretrain(model, config, venv, state_dir=tmp_path, steps=20, dagger_rounds=0, epochs=3)
    with pytest.raises(ValueError, match=r"differs in \['seed'\]"):
        pretrain(model, config, venv, seed=1, state_dir=tmp_path, steps=20, dagger_rounds=0, epochs=2)
    # Another teacher: another warm start; the message names the parameter and both values.
    with pytest.raises(
        ValueError, match=r"differs in \['settings', 'pretrain.teacher_params.gain \(saved 0.08, now 0.05\)'\]"
    ):
        pretrain(
            model, config, venv, state_dir=tmp_path, teacher_kwargs={"gain": 0.05}, steps=20, dagger_rounds=0, epochs=2
        )
    # Keyed on the teacher's parameters, not on how they were given: the defaults spelled out resume.
    same = {"separation": HeuristicPolicy(config).params["separation"]}
    result = pretrain(model, config, venv, state_dir=tmp_path, teacher_kwargs=same, steps=20, dagger_rounds=0, epochs=2)
    assert result["resumed"] == 1 and result["skip_padding"] is True
    (tmp_path / "state.pt").write_bytes(b"truncated")
    with pytest.raises(ValueError, match="cannot read the saved warm start"):
        pretrain(model, config, venv, state_dir=tmp_path, steps=20, dagger_rounds=0, epochs=2)


def test_pretrain_state_of_an_older_teacher_resumes_at_its_neutral_parameters(tmp_path, monkeypatch):
    # A warm start saved before a teacher parameter existed (search_outward) must resume with the
    # parameter at the value that reproduces the old teacher, and be refused at any other value.
    config, model, venv = _interrupted_in_its_fit(tmp_path, monkeypatch)
    file = tmp_path / "state.pt"
    state = th.load(file, map_location="cpu", weights_only=True)
    assert set(HeuristicPolicy.NEUTRAL) <= set(state["key"]["settings"]["teacher_params"])
    for name in HeuristicPolicy.NEUTRAL:
        del state["key"]["settings"]["teacher_params"][name]
    del state["key"]["settings"]["bc_metric"]  # nor the fit's error (MSE then)
    assert state.pop("skip_padding") is True  # that version's fits encoded the padding
    th.save(state, file)
    with pytest.raises(ValueError, match=r"teacher_params.search_outward \(saved 0.0, now 0.5\)"):
        pretrain(
            model,
            config,
            venv,
            state_dir=tmp_path,
            teacher_kwargs={"search_outward": 0.5},
            steps=20,
            dagger_rounds=0,
            epochs=2,
        )
    result = pretrain(model, config, venv, state_dir=tmp_path, steps=20, dagger_rounds=0, epochs=2)
    assert result["resumed"] == 1 and result["skip_padding"] == "mixed"


def test_heuristic_neutral_parameters_give_the_default_policy():
    # NEUTRAL must hold each parameter's default, the value that keeps the policy of before it existed.
    defaults = HeuristicPolicy(HuntConfig()).params
    assert HeuristicPolicy.NEUTRAL and all(defaults[k] == v for k, v in HeuristicPolicy.NEUTRAL.items())
    assert HeuristicPolicy.complete_params({"gain": 0.1}) == {**HeuristicPolicy.NEUTRAL, "gain": 0.1}
    assert HeuristicPolicy.complete_params({"search_outward": 0.3})["search_outward"] == 0.3


def test_pretrain_without_a_state_drops_stale_recordings(tmp_path):
    config = HuntConfig(**SMALL)
    model, venv = _model(config)
    np.savez(tmp_path / "recording_0.npz", actions=np.zeros((3, 6, 2)))  # a start killed between two writes
    result = pretrain(model, config, venv, state_dir=tmp_path, steps=20, dagger_rounds=0, epochs=1)
    assert result["resumed"] == 0 and result["env_steps"] == 20 * 6
    with np.load(tmp_path / "recording_0.npz") as rec:
        assert rec["actions"].shape == (20, 6, 2)


def test_concat_demonstrations():
    config = HuntConfig(**SMALL)
    venv = make_vec_env(config, n_envs=1, seed=0)
    a = collect(venv, HeuristicPolicy(config), steps=6)
    joined = Demonstrations.concat([a, a])
    assert joined.actions.shape == (6, 6, 2) and joined.obs["self"].shape == (6, 6, 4)


def test_train_with_pretrain_section(tmp_path):
    from usvhunt_sb3.train import train

    hp = {**TINY_TRAIN, "pretrain": {"steps": 16, "dagger_rounds": 0, "epochs": 1}}
    model, run_dir = train("dpomh", "usv_hunt-3v1", n_timesteps=24, log_folder=tmp_path, hyperparams=hp)
    report = json.loads((run_dir / "pretrain.json").read_text())
    assert report["env_steps"] == 16 * 3 and (run_dir / "pretrained.zip").is_file()
    assert model.num_timesteps == 24  # PPO's counter does not include the warm start's transitions
    assert report["resumed"] == 0 and not (run_dir / "pretrain_state").exists()


def test_train_resumes_an_interrupted_warm_start(tmp_path, monkeypatch):
    from usvhunt_sb3.train import TrainingInterrupted, main, train

    hp = {**TINY_TRAIN, "pretrain": {"steps": 16, "dagger_rounds": 1, "dagger_steps": 8, "epochs": 2}}
    with monkeypatch.context() as patch:
        _interrupt_after(patch, lambda stage, fit_state: stage == 1 and fit_state is not None)
        with pytest.raises(TrainingInterrupted, match="the warm start interrupted") as stop:
            train("dpomh", "usv_hunt-3v1", n_timesteps=24, log_folder=tmp_path, hyperparams=hp)
    assert stop.value.warm_start and stop.value.num_timesteps == 0
    state_dir = stop.value.checkpoint
    assert (state_dir / "state.pt").is_file() and (state_dir / "recording_1.npz").is_file()
    # Other hyperparameters than the interrupted warm start's are refused (as for a PPO checkpoint).
    changed = {**hp, "pretrain": {**hp["pretrain"], "epochs": 3}}
    with pytest.raises(ValueError, match="--resume"):
        train("dpomh", "usv_hunt-3v1", n_timesteps=24, log_folder=tmp_path, hyperparams=changed, resume=True)
    model, run_dir = train("dpomh", "usv_hunt-3v1", n_timesteps=24, log_folder=tmp_path, hyperparams=hp, resume=True)
    report = json.loads((run_dir / "pretrain.json").read_text())
    assert report["resumed"] == 1 and len(report["fits"]) == 2
    assert report["env_steps"] == (16 + 8) * 3
    assert model.num_timesteps == 24 and not state_dir.exists()

    # The command line says where the state is and how to go on.
    with monkeypatch.context() as patch:
        _interrupt_after(patch, lambda stage, fit_state: fit_state is not None)
        args = ["--algo", "dpomh", "--env", "usv_hunt-3v1", "-n", "24", "-f", str(tmp_path / "cli"), "--no-progress"]
        args += ["--hyperparams", "n_envs=1", "n_steps=8", "batch_size=24", "pretrain.steps=16", "pretrain.epochs=1"]
        assert main(args) == 130


def test_bc_coef_zero_is_plain_recurrent_ppo():
    """Without a teacher term the update is RecurrentPPO's: same seed, same weights after learn()."""
    from sb3_contrib import RecurrentPPO

    config = HuntConfig(**SMALL)
    kwargs = dict(
        n_steps=8,
        batch_size=24,
        n_epochs=2,
        seed=3,
        policy_kwargs=dict(lstm_hidden_size=16, pre_rnn_arch=[16], features_extractor_kwargs=dict(embed_dim=8)),
    )
    ours = DPOMHPPO(env=make_vec_env(config, n_envs=2, seed=3), **kwargs)
    ours.learn(48)

    class Stock(DPOMHPPO):  # DPOMHPPO's policy and buffer, RecurrentPPO's train()
        def train(self) -> None:
            RecurrentPPO.train(self)

    ref = Stock(env=make_vec_env(config, n_envs=2, seed=3), **kwargs)
    ref.learn(48)
    for a, b in zip(ours.policy.parameters(), ref.policy.parameters(), strict=True):
        assert th.equal(a, b)


class _SpaceEnv(gym.Env):
    """A one-agent env of the given spaces with random observations (for space checks only)."""

    def __init__(self, observation_space: gym.spaces.Space, action_space: gym.spaces.Space) -> None:
        self.observation_space, self.action_space = observation_space, action_space

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[object, dict]:
        super().reset(seed=seed)
        return self.observation_space.sample(), {}

    def step(self, action: object) -> tuple[object, float, bool, bool, dict]:
        return self.observation_space.sample(), 0.0, False, False, {}


def _fit_towards_teacher(world: HuntConfig, **algo_kwargs) -> tuple[float, float, DPOMHPPO]:
    """PPO updates with the teacher term (PPO's own terms weighted ~0): the squared gap between the
    policy's and the heuristic's actions on a heuristic demo, before and after, and the model."""
    demo = collect(make_vec_env(world, n_envs=2, seed=11), HeuristicPolicy(world), steps=20)
    model = DPOMHPPO(
        env=make_vec_env(world, n_envs=2, seed=0),
        n_steps=32,
        batch_size=48,
        n_epochs=10,
        learning_rate=3e-3,
        vf_coef=0.0,
        max_grad_norm=10.0,
        seed=0,
        policy_kwargs=dict(lstm_hidden_size=16, pre_rnn_arch=[16], features_extractor_kwargs=dict(embed_dim=8)),
        **algo_kwargs,
    )
    model.set_teacher(HeuristicPolicy(world))

    def gap() -> float:
        obs = {k: v[0] for k, v in demo.obs.items()}
        action, _ = model.predict(obs, episode_start=np.ones(6), deterministic=True)
        return float(np.mean((action - demo.actions[0]) ** 2))

    before = gap()
    model.learn(4 * 32 * 6)
    return before, gap(), model


def test_bc_term_pulls_the_policy_to_the_teacher():
    """With only the teacher term (PPO terms weighted ~0) PPO updates imitate the heuristic; the same
    updates without it do not."""
    config = HuntConfig(**SMALL)
    before, after, model = _fit_towards_teacher(config, bc_coef=100.0)
    assert model.rollout_buffer.labelled
    assert model.logger.name_to_value.get("train/bc_loss", 0.0) >= 0.0
    _, control, _ = _fit_towards_teacher(config, bc_coef=0.0)
    assert after < 0.7 * before and after < 0.7 * control
    _, polar, _ = _fit_towards_teacher(config, bc_coef=100.0, bc_metric="heading_speed")
    assert polar < 0.7 * before and polar < 0.7 * control


def test_bc_min_friends_weighs_only_rows_that_see_enough_friends(tmp_path):
    """``bc_min_friends``: rows of USVs that see fewer friends leave the teacher term; where no row
    qualifies the same updates do not imitate the teacher."""
    config = HuntConfig(**SMALL)
    blind = HuntConfig(**SMALL, d_comm=1.0)  # nobody sees a friend

    def run(world: HuntConfig, bc_min_friends: int) -> tuple[float, float, DPOMHPPO]:
        return _fit_towards_teacher(world, bc_coef=100.0, bc_min_friends=bc_min_friends)

    before, after, model = run(config, 1)  # the USVs start in sight of each other: every row counts
    assert after < 0.7 * before and model.logger.name_to_value["train/bc_rows"] > 0.9
    before, after, model = run(blind, 1)
    model.save(tmp_path / "m.zip")
    assert DPOMHPPO.load(tmp_path / "m.zip").bc_min_friends == 1
    assert model.logger.name_to_value["train/bc_rows"] == 0.0 and model.logger.name_to_value["train/bc_loss"] == 0.0
    assert after > 0.7 * before  # nothing pulled it to the teacher
    _, _, model = run(blind, 0)  # 0: every row, as before
    assert "train/bc_rows" not in model.logger.name_to_value and model.logger.name_to_value["train/bc_loss"] > 0
    # Errors name the field and the range; the setting is saved with the model.
    with pytest.raises(ValueError, match=r"bc_min_friends=-1 is out of range: allowed an integer >= 0"):
        DPOMHPPO(env=make_vec_env(config, n_envs=1), bc_min_friends=-1)
    with pytest.raises(ValueError, match=r"bc_min_friends=1\.5 is out of range"):
        validate_hyperparams({"bc_min_friends": 1.5})
    assert validate_hyperparams({"bc_min_friends": 8})["bc_min_friends"] == 8
    # A world without the friends set cannot count friends: refused when the model is built.
    sets = dict(evaders=gym.spaces.Box(-1, 1, (3, 4), np.float32), evaders_mask=gym.spaces.Box(0, 1, (3,), np.float32))
    no_friends = DummyVecEnv([lambda: _SpaceEnv(gym.spaces.Dict(sets), gym.spaces.Box(-1, 1, (2,), np.float32))])
    kwargs = dict(n_steps=8, batch_size=8, policy_kwargs=dict(centralised_critic=False))
    DPOMHPPO(env=no_friends, **kwargs)  # fine without the option
    with pytest.raises(ValueError, match=r"bc_min_friends=2 needs a 'friends_mask' key in the observation"):
        DPOMHPPO(env=no_friends, bc_min_friends=2, **kwargs)
    too_many = DPOMHPPO(env=make_vec_env(config, n_envs=1), n_steps=8, batch_size=24, bc_min_friends=3)
    with pytest.raises(ValueError, match=r"bc_min_friends=3 is out of range for this world: allowed 0\.\.2"):
        too_many.learn(8)


def test_bc_sparse_coef_weighs_the_rows_below_the_threshold(tmp_path):
    """``bc_sparse_coef``: a second teacher term on the rows that ``bc_min_friends`` leaves out; in a
    world where nobody sees a friend it alone (``bc_coef`` 0) pulls the policy to the teacher."""
    blind = HuntConfig(**SMALL, d_comm=1.0)  # every row is below the threshold
    before, after, model = _fit_towards_teacher(blind, bc_coef=0.0, bc_min_friends=1, bc_sparse_coef=100.0)
    assert model.rollout_buffer.labelled  # labelled although bc_coef is 0
    values = model.logger.name_to_value
    assert values["train/bc_rows"] == 0.0 and values["train/bc_sparse_loss"] > 0.0
    assert after < 0.7 * before
    model.save(tmp_path / "m.zip")
    assert DPOMHPPO.load(tmp_path / "m.zip").bc_sparse_coef == 100.0
    config = HuntConfig(**SMALL)
    with pytest.raises(ValueError, match=r"bc_sparse_coef=1\.0 needs bc_min_friends > 0"):
        DPOMHPPO(env=make_vec_env(config, n_envs=1), bc_sparse_coef=1.0)
    with pytest.raises(ValueError, match=r"bc_sparse_coef=-1 is out of range: must be a finite number >= 0"):
        DPOMHPPO(env=make_vec_env(config, n_envs=1), bc_min_friends=1, bc_sparse_coef=-1)
    with pytest.raises(ValueError, match=r"bc_sparse_coef=2\.0 needs bc_min_friends > 0"):
        validate_hyperparams({"bc_sparse_coef": 2.0})
    hp = validate_hyperparams({"bc_min_friends": 8, "bc_sparse_coef": 3})
    assert hp["bc_sparse_coef"] == 3.0 and uses_teacher(hp)
    assert not uses_teacher(validate_hyperparams({"bc_min_friends": 8}))


def test_bc_error_heading_speed_does_not_pay_for_shrinking():
    from usvhunt_sb3.algos.dpomh.dpomh import bc_error

    c = 0.5**0.5
    targets = th.tensor([[c, c], [c, -c]])  # the teacher goes one of two ways, at full speed

    def loss(norm: float, metric: str) -> float:
        return float(bc_error(th.tensor([[norm, 0.0]] * 2), targets, metric).mean())

    # The squared error is lowest for the averaged, shrunk vector; heading_speed for full speed.
    assert loss(c, "mse") < loss(1.0, "mse")
    assert loss(1.0, "heading_speed") < loss(c, "heading_speed")
    m, t = th.tensor([[0.3, -0.4], [0.0, 0.9]]), th.tensor([[0.5, 0.0], [0.9, 0.0]])
    assert th.allclose(bc_error(m, t, "heading_speed"), bc_error(m, t, "mse"), atol=1e-6)  # |m| = |t| <= 1
    assert float(bc_error(t, t, "heading_speed").abs().max()) < 1e-6
    # Near a zero mean the gradient stays bounded (2 s^2 / HEADING_EPS), pointing along the teacher.
    from usvhunt_sb3.algos.dpomh.dpomh import HEADING_EPS

    for norm in (0.0, 1e-4, 0.01):
        small = th.tensor([[0.0, norm]], requires_grad=True)  # at right angles to the teacher
        bc_error(small, th.tensor([[1.0, 0.0]]), "heading_speed").sum().backward()
        assert small.grad[0, 0] < 0 and float(small.grad.norm()) <= 2.0 / HEADING_EPS + 2.0 + 1e-4
    # Above HEADING_EPS it is the cosine's: the value is the formula's.
    m = th.tensor([[0.06, 0.08]])  # |m| = 0.1
    t = th.tensor([[1.0, 0.0]])
    assert abs(float(bc_error(m, t, "heading_speed")) - ((0.1 - 1.0) ** 2 + 2.0 * (1.0 - 0.6))) < 1e-6
    with pytest.raises(ValueError, match=r"bc_metric='l1' is invalid: allowed \['mse', 'heading_speed'\]"):
        bc_error(m, t, "l1")
    with pytest.raises(ValueError, match=r"bc_metric='l1' is invalid"):
        DPOMHPPO(env=make_vec_env(HuntConfig(**SMALL), n_envs=1), bc_metric="l1")
    with pytest.raises(ValueError, match=r"bc_metric='l1' is invalid"):
        validate_hyperparams({"bc_metric": "l1"})
    assert validate_hyperparams({"bc_metric": "heading_speed"})["bc_metric"] == "heading_speed"


def test_bc_coef_is_validated_and_not_saved_with_teacher(tmp_path):
    with pytest.raises(ValueError, match="bc_coef=-1"):
        DPOMHPPO(env=make_vec_env(HuntConfig(**SMALL), n_envs=1), bc_coef=-1)
    model, _ = _model(HuntConfig(**SMALL))
    model.bc_coef = 0.5
    model.set_teacher(HeuristicPolicy(HuntConfig(**SMALL)))
    model.save(tmp_path / "m.zip")
    loaded = DPOMHPPO.load(tmp_path / "m.zip")
    assert loaded.bc_coef == 0.5 and loaded.teacher is None
    with pytest.raises(ValueError, match="bc_coef"):
        validate_hyperparams({"bc_coef": -0.1})


def test_bc_coef_schedule_fades_the_teacher_term(tmp_path):
    from stable_baselines3.common.utils import LinearSchedule

    from usvhunt_sb3.zoo import algo_kwargs, uses_teacher

    config = HuntConfig(**SMALL)

    def model_with(schedule):
        model = DPOMHPPO(
            env=make_vec_env(config, n_envs=2, seed=0),
            n_steps=8,
            batch_size=24,
            n_epochs=1,
            bc_coef=schedule,
            policy_kwargs=dict(lstm_hidden_size=16, pre_rnn_arch=[16], features_extractor_kwargs=dict(embed_dim=8)),
        )
        model.set_teacher(HeuristicPolicy(config))
        return model

    # Four rollouts: the updates see progress remaining 0.75, 0.5, 0.25, 0.
    half = model_with(LinearSchedule(1.0, 0.5, 1.0))
    assert half.current_bc_coef() == 1.0
    half.learn(4 * 8 * 6)
    assert half.rollout_buffer.labelled and half.logger.name_to_value["train/bc_coef"] == pytest.approx(0.5)
    # Faded to 0: the last rollout is not labelled (its update would not use the labels) and that
    # update is plain PPO.
    faded = model_with(LinearSchedule(1.0, 0.0, 1.0))
    faded.learn(4 * 8 * 6)
    assert not faded.rollout_buffer.labelled and "train/bc_coef" not in faded.logger.name_to_value
    assert faded.current_bc_coef() == pytest.approx(0.0)
    faded.save(tmp_path / "m.zip")
    assert DPOMHPPO.load(tmp_path / "m.zip").current_bc_coef(0.5) == pytest.approx(0.5)
    # Zoo configs: "lin_<start>" is validated, kept as the string and turned into the schedule.
    hp = validate_hyperparams({"bc_coef": "lin_2.0"})
    assert hp["bc_coef"] == "lin_2.0" and uses_teacher(hp) and not uses_teacher({"bc_coef": 0.0})
    assert algo_kwargs(hp)["bc_coef"](0.5) == pytest.approx(1.0)
    with pytest.raises(ValueError, match=r"bc_coef must be a number in \(0, inf\), got 'x'"):
        validate_hyperparams({"bc_coef": "lin_x"})
    with pytest.raises(ValueError, match=r"bc_coef='fast' is invalid: allowed a number >= 0 or 'lin_<number > 0>'"):
        validate_hyperparams({"bc_coef": "fast"})
    with pytest.raises(ValueError, match=r"bc_coef\(1\.0\)=-1\.0 is out of range"):
        DPOMHPPO(env=make_vec_env(config, n_envs=1), bc_coef=lambda _: -1.0)


def test_tuned_zoo_config_is_valid():
    """The shipped policy's recipe parses and keeps the warm start and the teacher term."""
    import pathlib

    from usvhunt_sb3.train import resolve_hyperparams

    conf = pathlib.Path(__file__).resolve().parents[1] / "zoo_configs" / "dpomh_tuned.yml"
    hp = resolve_hyperparams("dpomh", "usv_hunt-12v6", conf=conf)
    assert hp["bc_coef"] > 0 and hp["curriculum"] is None
    assert hp["pretrain"]["dagger_rounds"] >= 1 and hp["pretrain"]["log_std"] == -2.0
    # The teacher of the shipped policy's base run, whatever HeuristicPolicy's defaults are today.
    assert hp["teacher_kwargs"] == {"separation": 40.0, "join_weight": 150.0}


def test_set_teacher_rejects_a_non_callable():
    model, _ = _model(HuntConfig(**SMALL))
    with pytest.raises(TypeError, match="teacher must be callable"):
        model.set_teacher(42)


def test_teacher_kwargs_are_validated():
    assert validate_hyperparams({"teacher_kwargs": {"group_radius": "2.5"}})["teacher_kwargs"] == {"group_radius": 2.5}
    assert validate_hyperparams({})["teacher_kwargs"] == {}
    with pytest.raises(
        ValueError, match=r"teacher_kwargs: unknown key\(s\) \['radius'\]; valid keys: \['ring_fraction'"
    ):
        validate_hyperparams({"teacher_kwargs": {"radius": 1.0}})
    with pytest.raises(ValueError, match=r"teacher_kwargs: HeuristicPolicy group_radius=-1.0 is out of range"):
        validate_hyperparams({"teacher_kwargs": {"group_radius": -1}})
    with pytest.raises(ValueError, match=r"teacher_kwargs.gain must be a number, got 'fast'"):
        validate_hyperparams({"teacher_kwargs": {"gain": "fast"}})
    with pytest.raises(ValueError, match="teacher_kwargs must be a mapping"):
        validate_hyperparams({"teacher_kwargs": 2.5})


def test_train_gives_teacher_kwargs_to_the_warm_start_and_the_bc_term(tmp_path):
    from usvhunt_sb3.train import train

    hp = {
        **TINY_TRAIN,
        "bc_coef": 1.0,
        "teacher_kwargs": {"group_radius": 2.5},
        "pretrain": {"steps": 8, "dagger_rounds": 0, "epochs": 1},
    }
    model, run_dir = train("dpomh", "usv_hunt-3v1", n_timesteps=24, log_folder=tmp_path, hyperparams=hp)
    report = json.loads((run_dir / "pretrain.json").read_text())
    assert report["teacher_kwargs"] == {"group_radius": 2.5} and report["teacher_params"]["group_radius"] == 2.5
    assert report["skip_padding"] is True
    assert model.teacher.group_radius == 2.5
    record = yaml.safe_load((run_dir / "config.yml").read_text())
    assert record["teacher_params"] == HeuristicPolicy(HuntConfig(), group_radius=2.5).params
    assert set(record["teacher_params"]) == set(HeuristicPolicy.RANGES)


def test_resumed_run_keeps_the_teacher_it_recorded_when_a_default_changed(tmp_path, capsys):
    """A run started before a change of HeuristicPolicy's defaults resumes with its old teacher."""
    from usvhunt_sb3.train import train

    hp = {**TINY_TRAIN, "bc_coef": 1.0}
    model, run_dir = train("dpomh", "usv_hunt-3v1", n_timesteps=24, log_folder=tmp_path, hyperparams=hp)
    assert model.teacher.join_weight == HeuristicPolicy(HuntConfig()).join_weight == 0.0
    # As a version whose default join_weight was 150 would have recorded it.
    path = run_dir / "config.yml"
    record = yaml.safe_load(path.read_text())
    record["teacher_params"]["join_weight"] = 150.0
    path.write_text(yaml.safe_dump(record, sort_keys=False))
    again = dict(log_folder=tmp_path, hyperparams=hp, resume=True)
    model, _ = train("dpomh", "usv_hunt-3v1", n_timesteps=48, verbose=1, **again)
    assert model.num_timesteps == 48 and model.teacher.join_weight == 150.0
    assert "teacher keeps the parameters the run started with: join_weight 150 (today's default 0)" in (
        capsys.readouterr().out
    )
    record = yaml.safe_load(path.read_text())
    assert record["teacher_params"]["join_weight"] == 150.0
    assert record["hyperparams"]["teacher_kwargs"]["join_weight"] == 150.0
    # ... and so does the next resumption, from the rewritten record.
    model, _ = train("dpomh", "usv_hunt-3v1", n_timesteps=72, **again)
    assert model.num_timesteps == 72 and model.teacher.join_weight == 150.0


def _broken_world_model(teacher_of=None, seed: int = 0, cls: type[DPOMHPPO] = DPOMHPPO, **kwargs) -> DPOMHPPO:
    """Three rollouts (PPO updates) in a world where USVs fail; with ``teacher_of``, a teacher term
    (``bc_coef`` 10) towards ``teacher_of(world)``."""
    world = HuntConfig(**SMALL, max_failures=2, failure_interval=3.0)
    model = cls(
        env=make_vec_env(world, n_envs=2, seed=seed),
        n_steps=16,
        batch_size=48,
        n_epochs=2,
        seed=seed,
        policy_kwargs=dict(lstm_hidden_size=8, pre_rnn_arch=[8], features_extractor_kwargs=dict(embed_dim=8)),
        **({"bc_coef": 10.0} if teacher_of is not None else {}),
        **kwargs,
    )
    if teacher_of is not None:
        model.set_teacher(teacher_of(world))
    model.learn(16 * 2 * 3)
    return model


def test_ppo_teacher_terms_skip_failed_usvs():
    """A failed USV's action is ignored, so its teacher label must not pull the policy: with labels
    that differ only on failed USVs' rows, the same updates give the same weights."""

    class Garbled:  # the heuristic, but a far-off action wherever the USV has failed
        def __init__(self, world: HuntConfig) -> None:
            self.inner = HeuristicPolicy(world)

        def __call__(self, obs, episode_start=None):
            act = np.array(self.inner(obs, episode_start=episode_start))
            act[~observed_active(obs)] = [-1.0, 1.0]
            return act

    plain = _broken_world_model(HeuristicPolicy)
    garbled = _broken_world_model(Garbled)
    active = plain.rollout_buffer.teacher_active.ravel() > 0.5  # (steps * envs, 1) once flattened
    assert 0.2 < active.mean() < 0.95  # both kinds of rows were in the rollout
    assert np.array_equal(active, observed_active(plain.rollout_buffer.observations))
    for a, b in zip(plain.policy.parameters(), garbled.policy.parameters(), strict=True):
        assert th.equal(a, b)


class _FailedRowsPerturbed(DPOMHPPO):
    """Before each update, the failed USVs' advantages are made large (their returns kept)."""

    def train(self) -> None:
        buffer = self.rollout_buffer
        failed = ~observed_active(buffer.observations, batch_ndim=2)
        self.failed_share = float(failed.mean())
        buffer.advantages[failed] = 50.0
        super().train()


def test_ppo_policy_terms_skip_failed_usvs():
    """A failed USV's action is ignored by the world: with ppo_skip_failed (the default) its rows'
    advantages do not move the policy; with it off, they do. The value loss keeps the rows."""
    plain = _broken_world_model()
    perturbed = _broken_world_model(cls=_FailedRowsPerturbed)
    assert 0.05 < perturbed.failed_share < 0.95  # both kinds of rows were in the rollout
    for a, b in zip(plain.policy.parameters(), perturbed.policy.parameters(), strict=True):
        assert th.equal(a, b)
    plain_off = _broken_world_model(ppo_skip_failed=False)
    perturbed_off = _broken_world_model(cls=_FailedRowsPerturbed, ppo_skip_failed=False)
    assert not all(
        th.equal(a, b) for a, b in zip(plain_off.policy.parameters(), perturbed_off.policy.parameters(), strict=True)
    )
    with pytest.raises(ValueError, match="ppo_skip_failed=1 must be a bool"):
        DPOMHPPO(env=make_vec_env(HuntConfig(**SMALL), n_envs=1), ppo_skip_failed=1)
    with pytest.raises(ValueError, match="ppo_dropout must be true or false"):
        validate_hyperparams({"ppo_dropout": "no"})


def test_a_model_saved_before_ppo_skip_failed_loads_with_the_old_update(tmp_path):
    """A model saved before the option trained on every row: loading it (e.g. --resume) keeps that."""
    from usvhunt_sb3.pretrained import pretrained_path

    assert DPOMHPPO.load(pretrained_path()).ppo_skip_failed is False  # saved on 2026-12-15
    assert DPOMHPPO.load(pretrained_path(), ppo_skip_failed=True).ppo_skip_failed is True
    model = DPOMHPPO(env=make_vec_env(HuntConfig(**SMALL), n_envs=1), n_steps=8, batch_size=24)
    assert model.ppo_skip_failed is True and model.ppo_dropout is True
    model.save(tmp_path / "new.zip")
    assert DPOMHPPO.load(tmp_path / "new.zip").ppo_skip_failed is True
    assert DPOMHPPO.load(tmp_path / "new").ppo_skip_failed is True  # SB3 adds the suffix
    with open(tmp_path / "new.zip", "rb") as file:
        assert DPOMHPPO.load(file).ppo_skip_failed is True


def test_ppo_dropout_off_keeps_the_first_ratio_at_one():
    """The rollout's log-probabilities are taken without dropout; with ppo_dropout=False so is the
    update's, so before any step the ratio is 1 (nothing clipped); with dropout on it is not."""
    clipped = {}
    for flag in (True, False):
        model = DPOMHPPO(
            env=make_vec_env(HuntConfig(**SMALL), n_envs=2, seed=0),
            n_steps=16,
            batch_size=96,
            n_epochs=1,
            learning_rate=0.0,
            clip_range=0.05,
            seed=0,
            ppo_dropout=flag,
            # a narrow policy, so that the dropout's shift of the mean shows in the ratio; no
            # standardiser (its statistics move in train mode too)
            policy_kwargs=dict(
                log_std_init=-4.0,
                lstm_hidden_size=8,
                pre_rnn_arch=[8],
                features_extractor_kwargs=dict(embed_dim=8, dropout=0.5, standardize=False),
            ),
        )
        model.learn(16 * 2 * 3)
        clipped[flag] = model.logger.name_to_value["train/clip_fraction"]
        layers = [m for m in model.policy.modules() if isinstance(m, th.nn.Dropout)]
        assert layers and all(m.p == 0.5 for m in layers)  # restored after the update
    assert clipped[False] == 0.0 and clipped[True] > 0.2


def test_warm_start_skips_failed_usvs_and_append_keeps_every_step():
    world = HuntConfig(**SMALL, max_failures=2, failure_interval=3.0)
    demo = collect(make_vec_env(world, n_envs=1, seed=0), HeuristicPolicy(world), steps=12)
    active = observed_active(demo.obs, batch_ndim=2)
    assert 0 < active.mean() < 1
    model, _ = _model(world, n_envs=1)
    policy = model.policy
    n = demo.starts.shape[1]

    def bc_of(d: Demonstrations) -> tuple[float, float]:
        segments, returns = _episodes(d, 0.99)
        bc, _, bmask, _, _ = _batch_losses(policy, segments, n, *_flatten(d, returns, policy.device))
        return float(bc.detach()), float(bmask.sum())

    bc, rows = bc_of(demo)
    assert rows == active.sum()  # only the active USVs' steps are cloned
    garbled = dataclasses.replace(demo, actions=np.where(active[..., None], demo.actions, 9.0).astype(np.float32))
    assert bc_of(garbled)[0] == bc
    # _append of 12 and 5 steps: chunks of 5, the last padded; every recorded step is kept
    short = collect(make_vec_env(world, n_envs=1, seed=1), HeuristicPolicy(world), steps=5)
    joined = _append(demo, short)
    assert joined.starts.shape[0] == 5
    kept = observed_active(joined.obs, batch_ndim=2).sum()
    assert kept == active.sum() + observed_active(short.obs, batch_ndim=2).sum()
    segments, _ = _episodes(joined, 0.99)
    assert all(observed_active(joined.obs, batch_ndim=2)[t0 : t0 + length, s].any() for s, t0, length, _ in segments)
