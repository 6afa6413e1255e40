"""Tests of the FEB extension with friend-evader relation columns (RelationalFEBExtractor)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from gymnasium import spaces

from usvhunt_sb3 import DPOMHPPO, make_vec_env
from usvhunt_sb3.extractors import FEBExtractor, RelationalFEBExtractor
from usvhunt_sb3.extractors.relational import NO_SOURCE_DISTANCE

D_OBS, D_COMM = 400.0, 1200.0  # HuntConfig's defaults, the extractor's default scales


def space(k_friends: int = 3, k_evaders: int = 2) -> spaces.Dict:
    def box(*shape: int) -> spaces.Box:
        return spaces.Box(-np.inf, np.inf, shape, np.float32)

    return spaces.Dict(
        {
            "friends": box(k_friends, 8),
            "friends_mask": spaces.Box(0.0, 1.0, (k_friends,), np.float32),
            "evaders": box(k_evaders, 9),
            "evaders_mask": spaces.Box(0.0, 1.0, (k_evaders,), np.float32),
            "self": box(4),
        }
    )


def observation(friends_m: list[tuple[float, float]], evaders_m: list[tuple[float, float]], k_friends: int = 3):
    """One observation with rows at the given positions (m, relative to the observer)."""
    fr = torch.zeros(1, k_friends, 8)
    fr_mask = torch.zeros(1, k_friends)
    for i, (x, y) in enumerate(friends_m):
        fr[0, i, 0], fr[0, i, 1], fr[0, i, 2] = np.hypot(x, y) / D_COMM, x / D_COMM, y / D_COMM
        fr_mask[0, i] = 1.0
    ev = torch.zeros(1, len(evaders_m), 9)
    for i, (x, y) in enumerate(evaders_m):
        ev[0, i, 0], ev[0, i, 1], ev[0, i, 2] = np.hypot(x, y) / D_OBS, x / D_OBS, y / D_OBS
    return {
        "friends": fr,
        "friends_mask": fr_mask,
        "evaders": ev,
        "evaders_mask": torch.ones(1, len(evaders_m)),
        "self": torch.zeros(1, 4),
    }


def test_relation_columns_count_hunters_and_rank_the_observer():
    ext = RelationalFEBExtractor(space(), radii=(150.0, 375.0))
    # Evader A at (200, 0): friends 50 m, 300 m and 403 m from it, one nearer than me (200 m).
    # Evader B at (0, -300): friends 391 m, 632 m and 403 m from it, all farther than me.
    obs = observation([(250.0, 0.0), (200.0, 300.0), (-200.0, 50.0)], [(200.0, 0.0), (0.0, -300.0)])
    rel = ext.relations(obs)[0]
    np.testing.assert_allclose(rel[0].numpy(), [1.0, 2.0, 1.0, 50.0 / D_OBS], rtol=1e-5)
    np.testing.assert_allclose(rel[1].numpy(), [0.0, 0.0, 0.0, np.hypot(250.0, 300.0) / D_OBS], rtol=1e-5)
    assert ext.n_relation_columns == 4 and ext.features_dim == FEBExtractor(space()).features_dim


def test_padding_rows_and_row_order_do_not_matter():
    ext = RelationalFEBExtractor(space(k_friends=4))
    obs = observation([(250.0, 0.0), (200.0, 300.0)], [(200.0, 0.0), (0.0, -300.0)], k_friends=4)
    ref = ext.relations(obs)
    junk = {k: v.clone() for k, v in obs.items()}
    junk["friends"][0, 2:] = 0.01  # padding rows near every evader must not count
    swapped = {k: v.clone() for k, v in obs.items()}
    swapped["friends"][0, [0, 1]] = obs["friends"][0, [1, 0]]
    for other in (junk, swapped):
        torch.testing.assert_close(ext.relations(other), ref)
    ext.eval()
    torch.testing.assert_close(ext(junk), ext(obs))


def test_no_friends_in_view_or_no_room_for_any():
    ext = RelationalFEBExtractor(space())
    alone = ext.relations(observation([], [(200.0, 0.0), (0.0, 100.0)]))
    np.testing.assert_allclose(alone[0].numpy(), [[0, 0, 0, NO_SOURCE_DISTANCE]] * 2)
    lone_usv = RelationalFEBExtractor(space(k_friends=0))
    obs = observation([], [(200.0, 0.0)], k_friends=0)
    np.testing.assert_allclose(lone_usv.relations(obs)[0].numpy(), [[0, 0, 0, NO_SOURCE_DISTANCE]])
    assert torch.isfinite(lone_usv(obs)).all()


def test_bad_arguments_name_the_field():
    with pytest.raises(
        ValueError, match=r"target='targets' is not a kept set key; kept set keys: \['evaders', 'friends'\]"
    ):
        RelationalFEBExtractor(space(), target="targets")
    with pytest.raises(ValueError, match="source='friends' is not a kept set key"):
        RelationalFEBExtractor(space(), exclude_keys=["friends"])
    with pytest.raises(ValueError, match="target and source must differ"):
        RelationalFEBExtractor(space(), source="evaders")
    with pytest.raises(ValueError, match=r"radii\[1\] must be a finite number > 0, got -1"):
        RelationalFEBExtractor(space(), radii=(150.0, -1))
    with pytest.raises(ValueError, match=r"sets\['friends'\].x_column must be an integer in \[0, 7\]"):
        RelationalFEBExtractor(space(), sets={"friends": (9, 2, D_COMM)})
    with pytest.raises(ValueError, match="dropout must be a number in"):
        RelationalFEBExtractor(space(), dropout=1.5)


def test_trains_saves_and_runs_on_other_fleet_sizes(tmp_path):
    kwargs = dict(features_extractor_class=RelationalFEBExtractor, features_extractor_kwargs=dict(embed_dim=8))
    env = make_vec_env("6v3", n_envs=1, seed=0, t_max=20.0)
    model = DPOMHPPO(env=env, n_steps=8, batch_size=24, n_epochs=1, seed=0, policy_kwargs=kwargs)
    model.learn(48)
    model.save(tmp_path / "m.zip")
    big = make_vec_env("12v6", n_envs=1, seed=0)
    loaded = DPOMHPPO.load(tmp_path / "m.zip", custom_objects={"observation_space": big.observation_space})
    obs = big.reset()
    actions, _ = loaded.predict(obs, episode_start=np.ones(12, dtype=bool), deterministic=True)
    assert actions.shape == (12, 2) and np.isfinite(actions).all()


def test_exclude_keys_may_name_a_critic_key_as_with_the_feb():
    env = make_vec_env("3v1", n_envs=1, seed=0)
    model = DPOMHPPO(
        "DPOMHPolicy",
        env,
        n_steps=8,
        batch_size=24,
        device="cpu",
        policy_kwargs={
            "features_extractor_class": RelationalFEBExtractor,
            "features_extractor_kwargs": {"embed_dim": 8, "exclude_keys": ["global_evaders"]},
        },
    )
    critic = model.policy.vf_features_extractor.extractor
    assert "global_usvs" in critic.set_keys and "global_evaders" not in critic.set_keys
    actor = model.policy.pi_features_extractor.extractor
    assert not any(k.startswith("global_") for k in actor.set_keys)
