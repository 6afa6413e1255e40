"""Loss masks, teacher and handover episode starts, evaluation and guard rules checked against their
definitions (a mutation review found each of them unguarded; each test fails on its mutant)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import torch as th
from test_guard import _moving_obs  # noqa: E402
from test_imitation import SMALL, _broken_world_model, _fit_towards_teacher  # noqa: E402

from usvhunt_sb3 import DPOMHPPO, HeuristicPolicy, HuntConfig, make_vec_env
from usvhunt_sb3 import evaluation as evaluation_module
from usvhunt_sb3.algos.dpomh.dpomh import bc_error
from usvhunt_sb3.envs.usv_hunt import observed_active
from usvhunt_sb3.evaluation import HuntEvalCallback, evaluate
from usvhunt_sb3.extractors.feb import MaskedRunningStandardizer
from usvhunt_sb3.policies.guard import apply_push, predicted_separation_push
from usvhunt_sb3.policies.handover import HandoverVecEnv


def test_standardised_values_are_clipped():
    norm = MaskedRunningStandardizer(1).eval()
    out = norm(th.tensor([[[1e6], [-1e6], [3.0]]]), th.ones(1, 3, dtype=th.bool))
    assert out[0, :2, 0].tolist() == [10.0, -10.0] and out[0, 2, 0].item() == pytest.approx(3.0, rel=1e-4)


def test_bc_min_friends_counts_rows_with_exactly_that_many_friends():
    # 3v1: every USV starts in sight of both others (2 friends = the capacity).
    _, _, model = _fit_towards_teacher(HuntConfig(**SMALL), bc_coef=100.0, bc_min_friends=2)
    assert model.logger.name_to_value["train/bc_rows"] > 0.9


class _Garbled:  # the heuristic, but a far-off action wherever the USV has failed
    def __init__(self, world):
        self.inner = HeuristicPolicy(world)

    def __call__(self, obs, episode_start=None):
        act = np.array(self.inner(obs, episode_start=episode_start))
        act[~observed_active(obs)] = [-1.0, 1.0]
        return act


def test_sparse_teacher_term_skips_failed_usvs():
    kw = dict(bc_min_friends=2, bc_sparse_coef=10.0)
    plain = _broken_world_model(HeuristicPolicy, **kw)
    garbled = _broken_world_model(_Garbled, **kw)
    assert "train/bc_sparse_loss" in plain.logger.name_to_value
    for a, b in zip(plain.policy.parameters(), garbled.policy.parameters(), strict=True):
        assert th.equal(a, b)


def test_heading_speed_caps_the_teachers_speed_at_one():
    t = th.tensor([[1.0, 1.0]])
    assert float(bc_error(t / t.norm(), t, "heading_speed")) < 1e-6  # full speed along the heading: no error


class _FailedReturnsPerturbed(DPOMHPPO):
    def train(self) -> None:
        buffer = self.rollout_buffer
        buffer.returns[~observed_active(buffer.observations, batch_ndim=2)] = 50.0
        super().train()


def test_value_loss_keeps_the_failed_rows():
    plain = _broken_world_model()
    perturbed = _broken_world_model(cls=_FailedReturnsPerturbed)
    assert not all(
        th.equal(a, b) for a, b in zip(plain.policy.parameters(), perturbed.policy.parameters(), strict=True)
    )


def test_teacher_labels_get_the_rollouts_episode_starts():
    world = HuntConfig(**{**SMALL, "t_max": 5.0})
    seen = []

    def teacher(obs, episode_start=None):
        seen.append(np.asarray(episode_start).copy())
        return np.zeros((3, 2), np.float32)

    model = DPOMHPPO(
        env=make_vec_env(world, n_envs=1, seed=0),
        n_steps=16,
        batch_size=24,
        n_epochs=1,
        bc_coef=1.0,
        policy_kwargs=dict(lstm_hidden_size=8, pre_rnn_arch=[8], features_extractor_kwargs=dict(embed_dim=8)),
    )
    model.set_teacher(teacher)
    model.learn(16 * 3)
    n = world.n_steps
    assert [bool(s.all()) for s in seen[:16]] == [t % n == 0 for t in range(16)]


@pytest.fixture(scope="module")
def tiny_path(tmp_path_factory, tiny_model):
    return tiny_model(tmp_path_factory.mktemp("m") / "tiny.zip")


def test_sampling_evaluation_samples(tiny_path):
    kw = dict(seeds=[10000], t_max=10.0)
    mean = evaluate(str(tiny_path), "6v3", deterministic=True, **kw)["records"]
    sampled = evaluate(str(tiny_path), "6v3", deterministic=False, **kw)["records"]
    assert mean != sampled


def test_score_prefers_success_then_faster_then_reward():
    s = HuntEvalCallback.score
    base = {"success_rate": 0.5, "completion_time_s": 30.0, "reward_per_step": 0.0}
    assert s(base) > s({**base, "completion_time_s": 40.0})
    assert s({**base, "success_rate": 0.6, "completion_time_s": 99.0}) > s(base)
    assert s({**base, "reward_per_step": 0.1}) > s(base)


def test_a_tie_does_not_replace_the_best_model(monkeypatch, tmp_path):
    monkeypatch.setattr(
        evaluation_module,
        "evaluate",
        lambda *a, **k: {
            "success_rate": 0.5,
            "completion_time_s": 10.0,
            "reward_per_step": 0.0,
            "collisions_per_episode": 0,
        },
    )
    saved = []
    cb = HuntEvalCallback(HuntConfig.from_scenario("6v3"), eval_freq=10, episodes=1, best_model_path=tmp_path / "b.zip")
    model = SimpleNamespace(
        get_env=lambda: None, logger=SimpleNamespace(record=lambda *a, **k: None), num_timesteps=10, save=saved.append
    )
    cb.init_callback(model)
    cb.run_evaluation()
    cb.run_evaluation()
    assert len(saved) == 1


def test_the_push_acts_on_the_commanded_speed():
    out = apply_push(np.array([[1.0, 1.0]], np.float32), np.array([[-0.5, 0.0]]))
    np.testing.assert_allclose(out[0], [np.sqrt(0.5) - 0.5, np.sqrt(0.5)], atol=1e-6)


def test_a_receding_friend_does_not_push():
    cfg = HuntConfig()
    obs = _moving_obs(cfg, [(60.0, 0.0, 10.0, 0.0)])  # 60 m ahead, opening at 10 m/s
    assert np.array_equal(predicted_separation_push(obs, cfg, 50.0, 10.0), np.zeros((1, 2)))


def test_handover_vec_env_tells_the_heuristic_where_episodes_start():
    cfg = HuntConfig.from_scenario("3v1", t_max=3.0)

    class Recorder(HeuristicPolicy):
        def __init__(self, c):
            super().__init__(c)
            self.starts = []

        def __call__(self, obs, episode_start=None):
            self.starts.append(np.asarray(episode_start).tolist())
            return super().__call__(obs, episode_start=episode_start)

    heur = Recorder(cfg)
    venv = HandoverVecEnv(make_vec_env(cfg, n_envs=1, seed=0), cfg, 2, heur)
    venv.reset()
    n = cfg.n_steps
    for _ in range(n + 1):
        venv.step(np.zeros((3, 2), np.float32))
    assert heur.starts == [[True] * 3] + [[False] * 3] * (n - 1) + [[True] * 3]


def test_a_negative_slot_index_is_the_last_world():
    venv = make_vec_env("3v1", n_envs=2, monitor=False)
    venv.hunt_envs[1].set_difficulty(0.5)
    assert venv.get_attr("difficulty", indices=-1) == [0.5]
