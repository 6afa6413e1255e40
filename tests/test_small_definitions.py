"""Small definitions: the standardiser clip, the heading-speed cap, slot indices, the random actor's
stream, the logged clip fraction (a mutation review found each unguarded; each test fails on its mutant)."""

import numpy as np
import pytest
from test_imitation import _broken_world_model  # noqa: E402

from usvhunt_sb3 import DPOMHPPO, HeuristicPolicy, HuntConfig, make_vec_env
from usvhunt_sb3.envs.usv_hunt import observed_active
from usvhunt_sb3.evaluation import _Actor
from usvhunt_sb3.policies.handover import add_hunt_handover


class _FailedRatiosOff(DPOMHPPO):
    def train(self) -> None:
        buffer = self.rollout_buffer
        buffer.log_probs[~observed_active(buffer.observations, batch_ndim=2)] -= (
            5.0  # ratio x e^5 there: beyond the clip
        )
        super().train()


def test_clip_fraction_counts_the_rows_ppo_trains_on():
    plain, off = _broken_world_model(), _broken_world_model(cls=_FailedRatiosOff)
    assert off.logger.name_to_value["train/clip_fraction"] == plain.logger.name_to_value["train/clip_fraction"]


@pytest.fixture(scope="module")
def tiny_path(tmp_path_factory, tiny_model):
    return tiny_model(tmp_path_factory.mktemp("m") / "tiny.zip")


def test_handover_reads_a_positional_episode_start(tiny_path):
    cfg = HuntConfig.from_scenario("6v3")

    class Recorder(HeuristicPolicy):
        def __call__(self, obs, episode_start=None):
            self.last = episode_start
            return super().__call__(obs, episode_start=episode_start)

    heur = Recorder(cfg)
    model = add_hunt_handover(DPOMHPPO.load(tiny_path), cfg, 3, heur)
    obs = make_vec_env(cfg, n_envs=1, seed=0, monitor=False).reset()
    starts = np.ones(6, dtype=bool)
    model.predict(obs, None, starts, True)
    assert heur.last is not None and np.array_equal(heur.last, starts)


def test_a_random_actors_stream_is_not_the_worlds():
    cfg = HuntConfig.from_scenario("3v1")
    actor = _Actor("random", cfg, True, seed=0)
    actor.reset(123)
    first = actor.act({"self": np.zeros((3, 4), np.float32)}, np.ones(3, bool))
    world_first = np.random.default_rng(123).uniform(-1.0, 1.0, (3, 2))  # the world's reset draws from this
    assert not np.allclose(first, world_first)
