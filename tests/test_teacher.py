"""A saved policy as the teacher of the behaviour-cloning term (``ModelTeacher``), with and without the guard."""

from __future__ import annotations

import numpy as np
import pytest

from usvhunt_sb3.algos.dpomh.teacher import ModelTeacher
from usvhunt_sb3.config import HuntConfig
from usvhunt_sb3.contract import is_critic_key
from usvhunt_sb3.envs.usv_hunt import USVHuntEnv
from usvhunt_sb3.evaluation import load_model
from usvhunt_sb3.policies import guard_actions, stack_observations
from usvhunt_sb3.pretrained import pretrained_path


def _play(steps: int = 4) -> tuple[HuntConfig, list[dict[str, np.ndarray]]]:
    cfg = HuntConfig.from_scenario("12v6", evader_memory=True)
    env = USVHuntEnv(cfg)
    obs, _ = env.reset(seed=5)
    batches = []
    for _ in range(steps):
        batch = stack_observations(obs, env.agents)
        batches.append(batch)
        obs, *_ = env.step({a: np.array([1.0, 0.0], dtype=np.float32) for a in env.agents})
    return cfg, batches


def test_model_teacher_is_the_actor_blind_to_the_critic_keys_and_keeps_its_state():
    cfg, batches = _play()
    model = load_model(pretrained_path(), cfg)
    teacher = ModelTeacher(load_model(pretrained_path(), cfg), cfg)
    state = None
    for t, batch in enumerate(batches):
        start = np.full(12, t == 0)
        expected, state = model.predict(batch, state=state, episode_start=start, deterministic=True)
        actor_only = {k: v for k, v in batch.items() if not is_critic_key(k)}
        got = teacher(actor_only, episode_start=start)
        np.testing.assert_allclose(got, expected, atol=1e-6)  # zeros for the critic keys change nothing
    teacher.reset()
    np.testing.assert_allclose(teacher(actor_only), model.predict(batches[-1], deterministic=True)[0], atol=1e-6)


def test_guarded_model_teacher_changes_only_the_rows_with_close_friends():
    cfg, batches = _play(1)
    actor_only = {k: v for k, v in batches[0].items() if not is_critic_key(k)}
    plain = ModelTeacher(load_model(pretrained_path(), cfg), cfg)(actor_only)
    guarded = ModelTeacher(load_model(pretrained_path(), cfg), cfg, guard=150.0)(actor_only)
    np.testing.assert_allclose(guarded, guard_actions(plain, actor_only, cfg, 150.0), atol=1e-6)
    assert not np.allclose(guarded, plain)  # the line-abreast start: friends 100 m apart
    far = ModelTeacher(load_model(pretrained_path(), cfg), cfg, guard=50.0)(actor_only)
    np.testing.assert_allclose(far, plain, atol=1e-6)  # nobody within 50 m
    with pytest.raises(ValueError, match=r"guard=0.0 is out of range"):
        ModelTeacher(None, cfg, guard=0.0)
    with pytest.raises(KeyError, match=r"the teacher model observes '\w+', which the observations lack"):
        ModelTeacher(load_model(pretrained_path(), cfg), cfg)({"self": actor_only["self"]})


def test_model_teacher_ignores_keys_its_model_does_not_observe():
    # A teacher trained without the evader memory teaching a student that observes it.
    from usvhunt_sb3 import DPOMHPPO, make_vec_env

    small = dict(n_usvs=3, n_evaders=1, t_max=20.0)
    plain, with_memory = HuntConfig(**small), HuntConfig(**small, evader_memory=True)
    model = DPOMHPPO(
        env=make_vec_env(plain, n_envs=1, seed=0),
        n_steps=8,
        batch_size=24,
        seed=0,
        device="cpu",
        policy_kwargs=dict(lstm_hidden_size=16, pre_rnn_arch=[16], features_extractor_kwargs=dict(embed_dim=8)),
    )
    env = USVHuntEnv(with_memory)
    obs, _ = env.reset(seed=1)
    batch = {k: v for k, v in stack_observations(obs, env.agents).items() if not is_critic_key(k)}
    assert "evader_memory" in batch and "evader_memory" not in model.observation_space.spaces
    got = ModelTeacher(model, with_memory)(batch, episode_start=np.ones(3, bool))
    without = {k: v for k, v in batch.items() if not k.startswith("evader_memory")}
    np.testing.assert_array_equal(got, ModelTeacher(model, plain)(without, episode_start=np.ones(3, bool)))
