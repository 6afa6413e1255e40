"""Shared test set-up."""

from __future__ import annotations

import pytest
import torch as th


@pytest.fixture(autouse=True)
def one_torch_thread():
    """Small networks on 2 shared cores: one torch thread is many times faster than the default."""
    before = th.get_num_threads()
    th.set_num_threads(1)
    yield
    th.set_num_threads(before)


def train_tiny_model(path, **env_kwargs):
    """Train a DPOMH-PPO model for one short rollout on 6v3 (tiny networks) and save it to ``path``.

    :param path: the ``.zip`` to write.
    :param env_kwargs: HuntConfig fields of the training worlds (``t_max`` is 20 s).
    :return: ``path``.
    """
    from usvhunt_sb3.algos import DPOMHPPO
    from usvhunt_sb3.vec_env import make_vec_env

    th.set_num_threads(1)
    venv = make_vec_env("6v3", n_envs=1, seed=0, **{"t_max": 20.0, **env_kwargs})
    model = DPOMHPPO(
        env=venv,
        n_steps=8,
        batch_size=24,
        n_epochs=1,
        seed=0,
        policy_kwargs={"lstm_hidden_size": 8, "pre_rnn_arch": [16], "features_extractor_kwargs": {"embed_dim": 8}},
    )
    model.learn(48)
    model.save(path)
    venv.close()
    return path


@pytest.fixture(scope="session")
def tiny_model():
    """:func:`train_tiny_model`, for tests and fixtures that need a small trained checkpoint."""
    return train_tiny_model
