"""Tests of the baseline encoders (range-azimuth histogram, egocentric minimap)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import DummyVecEnv

from usvhunt_sb3.algos import DPOMHPPO
from usvhunt_sb3.config import HuntConfig
from usvhunt_sb3.extractors import FEBExtractor, HistogramExtractor, MinimapExtractor, SetGeometry

D_COMM, D_OBS = HuntConfig().d_comm, HuntConfig().d_obs  # the extractors default scales
ATOL = 1e-6


def contract_space(k_friends: int = 4, k_evaders: int = 3, global_k: int = 0) -> spaces.Dict:
    """The hunting env's local layout (friends F=8, evaders F=9, encircle, self), optional global set."""
    d = {
        "friends": spaces.Box(-1.0, 1.0, (k_friends, 8), np.float32),
        "friends_mask": spaces.Box(0.0, 1.0, (k_friends,), np.float32),
        "evaders": spaces.Box(-1.0, 1.0, (k_evaders, 9), np.float32),
        "evaders_mask": spaces.Box(0.0, 1.0, (k_evaders,), np.float32),
        "encircle": spaces.Box(-1.0, 1.0, (2,), np.float32),
        "self": spaces.Box(-1.0, 1.0, (4,), np.float32),
    }
    if global_k:
        d["global_x"] = spaces.Box(-1.0, 1.0, (global_k, 3), np.float32)
        d["global_x_mask"] = spaces.Box(0.0, 1.0, (global_k,), np.float32)
    return spaces.Dict(d)


def rows(xy_m: list[tuple[float, float]], k: int, n_feat: int, scale: float) -> tuple[np.ndarray, np.ndarray]:
    """Set rows in the env's layout ``[d, x, y, ...] / scale`` for entities at ``xy_m`` metres."""
    items = np.zeros((k, n_feat), np.float32)
    mask = np.zeros(k, np.float32)
    for i, (x, y) in enumerate(xy_m):
        items[i, :3] = np.array([np.hypot(x, y), x, y]) / scale
        mask[i] = 1.0
    return items, mask


def make_obs(
    friends: list[tuple[float, float]] = (),
    evaders: list[tuple[float, float]] = (),
    k_friends: int = 4,
    k_evaders: int = 3,
) -> dict[str, torch.Tensor]:
    f, fm = rows(list(friends), k_friends, 8, D_COMM)
    e, em = rows(list(evaders), k_evaders, 9, D_OBS)
    obs = {
        "friends": f,
        "friends_mask": fm,
        "evaders": e,
        "evaders_mask": em,
        "encircle": np.array([0.1, -0.2], np.float32),
        "self": np.array([0.3, 0.0, -0.5, 1.0], np.float32),
    }
    return {k: torch.as_tensor(v).unsqueeze(0) for k, v in obs.items()}


def random_obs(space: spaces.Dict, batch: int, seed: int = 0) -> dict[str, torch.Tensor]:
    """Random contract observation; padding rows zero, valid rows first."""
    g = torch.Generator().manual_seed(seed)
    out = {}
    for key, sp in space.spaces.items():
        if key.endswith("_mask"):
            continue
        if key + "_mask" in space.spaces:
            k = sp.shape[0]
            items = (torch.rand(batch, *sp.shape, generator=g) * 2 - 1) * 0.6
            counts = torch.randint(0, k + 1, (batch,), generator=g)
            mask = (torch.arange(k).unsqueeze(0) < counts.unsqueeze(1)).float()
            out[key] = items * mask.unsqueeze(-1)
            out[key + "_mask"] = mask
        else:
            out[key] = torch.rand(batch, *sp.shape, generator=g) * 2 - 1
    return out


def seeded(cls: type, space: spaces.Dict, **kwargs) -> HistogramExtractor | MinimapExtractor:
    torch.manual_seed(0)
    return cls(space, **kwargs).eval()


# ---------------------------------------------------------------------------------------- grids
def test_histogram_known_cells() -> None:
    ext = seeded(HistogramExtractor, contract_space())
    assert ext.channels == ["evaders", "friends"]
    # 24 bins of 15 deg, bin j centred on j * 15 deg; 20 m range bins.
    obs = make_obs(friends=[(100.0, 0.0), (0.0, -50.0)], evaders=[(-30.0, 30.0), (10.0, -1.0)])
    hist = ext.histogram(obs)
    assert hist.shape == (1, 2, 20, 24)
    fr, ev = hist[0, ext.channels.index("friends")], hist[0, ext.channels.index("evaders")]
    assert fr[5, 0] == 1 and fr[2, 18] == 1 and fr.sum() == 2  # 100 m at 0 deg; 50 m at 270 deg
    # (-30, 30): 42.4 m at 135 deg; (10, -1): 10 m at -5.7 deg, still bin 0 (it is centred on 0 deg).
    assert ev[2, 9] == 1 and ev[0, 0] == 1 and ev.sum() == 2


def test_histogram_range_drop_and_clamp() -> None:
    obs = make_obs(friends=[(500.0, 0.0), (0.0, 399.0)], evaders=[(0.0, 400.0)])
    hist = seeded(HistogramExtractor, contract_space()).histogram(obs)
    assert hist[0, 1].sum() == 1 and hist[0, 1, 19, 6] == 1  # 399 m north kept, 500 m dropped
    assert hist[0, 0].sum() == 0  # exactly n_range * range_cell is outside
    clamped = seeded(HistogramExtractor, contract_space(), clamp_range=True).histogram(obs)
    assert clamped[0, 1, 19, 0] == 1 and clamped[0, 1, 19, 6] == 1 and clamped[0, 0, 19, 6] == 1


def test_minimap_known_pixels() -> None:
    ext = seeded(MinimapExtractor, contract_space())
    # Row 0 is north (+y), column 0 is west (-x); the USV is in pixel (10, 10).
    obs = make_obs(friends=[(0.0, 0.0), (0.0, 400.0), (430.0, 0.0)], evaders=[(80.0, -40.0), (-419.0, -419.0)])
    img = ext.minimap(obs)
    assert img.shape == (1, 2, 21, 21)
    fr, ev = img[0, ext.channels.index("friends")], img[0, ext.channels.index("evaders")]
    assert fr[10, 10] == 1 and fr[0, 10] == 1 and fr.sum() == 2  # 430 m east is off the map
    assert ev[11, 12] == 1 and ev[20, 0] == 1 and ev.sum() == 2


def test_cell_mean_channel() -> None:
    space = contract_space()
    ext = seeded(HistogramExtractor, space, cell_mean_columns={"evaders": [8]})
    assert ext.channels == ["evaders", "friends", "evaders.mean[8]"]
    obs = make_obs(evaders=[(100.0, 1.0), (101.0, -1.0), (-200.0, 0.0)])
    obs["evaders"][0, :, 8] = torch.tensor([0.2, 0.6, -0.5])
    hist = ext.histogram(obs)
    assert hist[0, 0, 5, 0] == 2
    assert torch.isclose(hist[0, 2, 5, 0], torch.tensor(0.4)) and torch.isclose(hist[0, 2, 10, 12], torch.tensor(-0.5))
    assert torch.count_nonzero(hist[0, 2]) == 2  # empty cells are 0
    assert ext(obs).shape == (1, ext.features_dim)


# ---------------------------------------------------------------------------------------- invariances
@pytest.mark.parametrize("cls", [HistogramExtractor, MinimapExtractor])
def test_padding_ignored(cls: type) -> None:
    space = contract_space()
    ext = seeded(cls, space)
    obs = random_obs(space, batch=6)
    ref = ext(obs)
    dirty = {k: v.clone() for k, v in obs.items()}
    for key in ("friends", "evaders"):
        pad = dirty[key + "_mask"] < 0.5
        garbage = torch.full_like(dirty[key], float("nan"))
        garbage[..., 1] = 0.01  # a plausible position, so only the mask can exclude the row
        dirty[key] = torch.where(pad.unsqueeze(-1), garbage, dirty[key])
    assert torch.equal(ext.grid(dirty), ext.grid(obs))
    torch.testing.assert_close(ext(dirty), ref, atol=ATOL, rtol=0)


@pytest.mark.parametrize("cls", [HistogramExtractor, MinimapExtractor])
def test_permutation_invariant(cls: type) -> None:
    space = contract_space(k_friends=5, k_evaders=4)
    ext = seeded(cls, space)
    obs = random_obs(space, batch=4, seed=1)
    perm = dict(obs)
    for key, k in (("friends", 5), ("evaders", 4)):
        p = torch.randperm(k, generator=torch.Generator().manual_seed(k))
        perm[key], perm[key + "_mask"] = obs[key][:, p], obs[key + "_mask"][:, p]
    torch.testing.assert_close(ext(perm), ext(obs), atol=ATOL, rtol=0)


@pytest.mark.parametrize("cls", [HistogramExtractor, MinimapExtractor])
def test_capacity_change(cls: type) -> None:
    small = contract_space(k_friends=11, k_evaders=3, global_k=2)
    ext = seeded(cls, small)
    obs = random_obs(small, batch=3, seed=2)
    big = {}
    for key, v in obs.items():
        if key.endswith("_mask") or v.dim() == 3:  # grow every set (and its mask) with padding rows
            extra = 47 - v.shape[1]
            big[key] = torch.cat([v, torch.zeros(v.shape[0], extra, *v.shape[2:])], dim=1)
        else:
            big[key] = v
    out = ext(big)
    assert out.shape == (3, ext.features_dim)
    torch.testing.assert_close(out, ext(obs), atol=ATOL, rtol=0)


# ---------------------------------------------------------------------------------------- dims and keys
def test_features_dim_and_layout() -> None:
    space = contract_space(global_k=2)
    actor = HistogramExtractor(space, exclude_critic_keys=True)
    assert actor.features_dim == 128 + 2 + 4 and actor.global_extractor is None
    assert actor.layout == {"histogram": slice(0, 128), "encircle": slice(128, 130), "self": slice(130, 134)}
    critic = MinimapExtractor(space, features_dim_map=16, global_extractor_kwargs=dict(embed_dim=8))
    assert isinstance(critic.global_extractor, FEBExtractor)
    assert critic.features_dim == 16 + 6 + 2 * 8 and critic.layout["global"] == slice(22, 38)
    obs = random_obs(space, batch=2)
    out = critic(obs)
    assert out.shape == (2, critic.features_dim)
    torch.testing.assert_close(out[:, critic.layout["self"]], obs["self"])
    flat = HistogramExtractor(space, conv_channels=(), features_dim_hist=8, exclude_keys=["encircle", "friends"])
    assert flat.channels == ["evaders"] and flat.features_dim == 8 + 4 + 2 * 32


def test_actor_copy_ignores_critic_keys() -> None:
    space = contract_space(global_k=3)
    obs = random_obs(space, batch=4, seed=3)
    other = dict(obs, global_x=obs["global_x"] + 0.5, global_x_mask=torch.ones_like(obs["global_x_mask"]))
    actor = seeded(HistogramExtractor, space, exclude_critic_keys=True)
    torch.testing.assert_close(actor(other), actor(obs), atol=0, rtol=0)
    assert actor({k: v for k, v in obs.items() if not k.startswith("global_")}).shape == (4, 134)
    critic = seeded(HistogramExtractor, space)
    assert not torch.allclose(critic(other), critic(obs))


def test_matches_hunting_env_counts() -> None:
    from usvhunt_sb3.envs.usv_hunt import USVHuntEnv

    env = USVHuntEnv()
    env.reset(seed=3)
    rng = np.random.default_rng(0)
    observations, *_ = env.step({a: rng.uniform(-1, 1, 2) for a in env.agents})
    space = env.observation_space(env.possible_agents[0])
    obs = {k: torch.as_tensor(np.stack([o[k] for o in observations.values()])).float() for k in space.spaces}
    hist = HistogramExtractor(space).histogram(obs)
    for c, key, scale in ((0, "evaders", D_OBS), (1, "friends", D_COMM)):
        # Range from the position columns (the d column can sit exactly on the 400 m edge at spawn).
        dist = torch.hypot(obs[key][..., 1] * scale, obs[key][..., 2] * scale)
        in_range = ((dist < 400.0) & (obs[key + "_mask"] > 0.5)).sum(dim=1)
        torch.testing.assert_close(hist[:, c].sum(dim=(1, 2)), in_range.float())


def test_minimap_channels_last_same_features_and_gradients() -> None:
    """The NHWC image order is a speed choice: features and weight gradients match the NCHW ones."""
    space = contract_space(k_friends=6, k_evaders=4)
    obs = random_obs(space, batch=64, seed=3)
    fast, plain = seeded(MinimapExtractor, space), seeded(MinimapExtractor, space, channels_last=False)
    assert fast.channels_last and not plain.channels_last
    out_fast, out_plain = fast(obs), plain(obs)
    torch.testing.assert_close(out_fast, out_plain, atol=1e-5, rtol=1e-5)
    assert fast.minimap(obs).sum() > 20  # the images are not empty: the convolutions see entities
    (out_fast**2).sum().backward()
    (out_plain**2).sum().backward()
    for (name, p_fast), p_plain in zip(fast.named_parameters(), plain.parameters(), strict=True):
        assert p_fast.grad is not None, name
        torch.testing.assert_close(p_fast.grad, p_plain.grad, atol=1e-4, rtol=1e-4, msg=name)
    # Without convolutions there is no memory order to choose.
    assert not MinimapExtractor(space, conv_channels=()).channels_last


def test_bad_arguments() -> None:
    space = contract_space()
    with pytest.raises(ValueError, match="n_range must be an integer >= 1"):
        HistogramExtractor(space, n_range=0)
    with pytest.raises(ValueError, match="n_azimuth"):
        HistogramExtractor(space, n_azimuth=2.5)
    with pytest.raises(ValueError, match="range_cell must be a finite number > 0"):
        HistogramExtractor(space, range_cell=-20.0)
    with pytest.raises(ValueError, match="size must be an odd integer"):
        MinimapExtractor(space, size=20)
    with pytest.raises(ValueError, match="pixel_size"):
        MinimapExtractor(space, pixel_size=float("inf"))
    with pytest.raises(ValueError, match=r"conv_channels\[1\]"):
        MinimapExtractor(space, conv_channels=(8, 0))
    with pytest.raises(ValueError, match="channels_last must be True or False"):
        MinimapExtractor(space, channels_last="yes")
    with pytest.raises(ValueError, match=r"sets\['evaders'\]\.y_column must be an integer in \[0, 8\]"):
        HistogramExtractor(space, sets={"evaders": SetGeometry(1, 9, 400.0)})
    with pytest.raises(ValueError, match=r"sets\['friends'\]\.scale"):
        HistogramExtractor(space, sets={"friends": (1, 2, 0.0)})
    with pytest.raises(ValueError, match="unknown exclude_keys"):
        HistogramExtractor(space, exclude_keys=["nope"])
    with pytest.raises(ValueError, match="cell_mean_columns"):
        HistogramExtractor(space, cell_mean_columns={"evaders": [9]})
    with pytest.raises(ValueError, match="at least one local"):
        MinimapExtractor(space, exclude_keys=["friends", "evaders"])
    odd = spaces.Dict({**space.spaces, "rocks": spaces.Box(-1, 1, (2, 2)), "rocks_mask": spaces.Box(0, 1, (2,))})
    with pytest.raises(ValueError, match="set 'rocks' has no position columns"):
        MinimapExtractor(odd)
    rocks = MinimapExtractor(odd, sets={"rocks": SetGeometry(0, 1, 100.0)})
    assert rocks.channels == ["evaders", "friends", "rocks"]
    with pytest.raises(TypeError):
        HistogramExtractor(spaces.Box(-1, 1, (3,)))


# ---------------------------------------------------------------------------------------- training
class ToyContractEnv(gym.Env):
    """Random friends/evaders around the agent; reward for steering towards the nearest evader."""

    def __init__(self, k_friends: int = 3, k_evaders: int = 2, global_k: int = 0, max_steps: int = 7) -> None:
        super().__init__()
        self.observation_space = contract_space(k_friends, k_evaders, global_k)
        self.action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.max_steps = max_steps

    def _obs(self) -> dict[str, np.ndarray]:
        obs = {}
        for key, sp in self.observation_space.spaces.items():
            if key.endswith("_mask"):
                continue
            if key + "_mask" in self.observation_space.spaces:
                k = sp.shape[0]
                n = int(self.np_random.integers(0, k + 1))
                items = np.zeros(sp.shape, np.float32)
                items[:n] = self.np_random.uniform(-0.7, 0.7, (n, sp.shape[1]))
                mask = (np.arange(k) < n).astype(np.float32)
                obs[key], obs[key + "_mask"] = items, mask
            else:
                obs[key] = self.np_random.uniform(-1, 1, sp.shape).astype(np.float32)
        self._target = obs["evaders"][0, 1:3].copy()
        return obs

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[dict, dict]:
        super().reset(seed=seed)
        self.t = 0
        return self._obs(), {}

    def step(self, action: np.ndarray) -> tuple[dict, float, bool, bool, dict]:
        reward = -float(np.sum((np.clip(action, -1, 1) - self._target) ** 2))
        self.t += 1
        return self._obs(), reward, False, self.t >= self.max_steps, {}


def test_ppo_learns_with_histogram() -> None:
    env = ToyContractEnv()
    model = PPO(
        "MultiInputPolicy",
        env,
        # A small encoder keeps the test fast; the default-sized one is exercised above.
        policy_kwargs=dict(
            features_extractor_class=HistogramExtractor,
            features_extractor_kwargs=dict(features_dim_hist=32, conv_channels=(8,)),
        ),
        n_steps=32,
        batch_size=32,
        n_epochs=1,
        seed=0,
        device="cpu",
    )
    model.learn(64)
    assert isinstance(model.policy.features_extractor, HistogramExtractor)
    action, _ = model.predict(env.reset(seed=1)[0], deterministic=True)
    assert action.shape == (2,)


def test_dpomh_learns_with_minimap() -> None:
    venv = DummyVecEnv([lambda: ToyContractEnv(global_k=3) for _ in range(2)])
    model = DPOMHPPO(
        "DPOMHPolicy",
        venv,
        policy_kwargs=dict(
            features_extractor_class=MinimapExtractor,
            features_extractor_kwargs=dict(features_dim_map=32, conv_channels=(8, 8)),
            lstm_hidden_size=32,
            pre_rnn_arch=[32],
        ),
        n_steps=16,
        batch_size=32,
        n_epochs=1,
        seed=0,
        device="cpu",
    )
    model.learn(64)
    actor = model.policy.pi_features_extractor.extractor
    critic = model.policy.vf_features_extractor.extractor
    assert isinstance(actor, MinimapExtractor) and isinstance(critic, MinimapExtractor)
    assert actor.global_extractor is None and actor.critic_keys == []
    assert critic.critic_keys == ["global_x"] and critic.global_extractor is not None


@pytest.mark.parametrize("algo", ["hist", "minimap", "dpomh_relational"])
def test_trained_grid_encoders_place_rows_with_the_worlds_ranges(algo):
    from usvhunt_sb3.envs.usv_hunt import USVHuntEnv
    from usvhunt_sb3.train import resolve_hyperparams
    from usvhunt_sb3.zoo import algo_kwargs

    assert "sets" not in resolve_hyperparams(algo, "6v3")["policy_kwargs"].get("features_extractor_kwargs", {})
    hp = resolve_hyperparams(algo, "6v3", env_kwargs={"d_obs": 600.0, "evader_memory": True})
    assert hp["policy_kwargs"]["features_extractor_kwargs"]["sets"] == {
        "friends": [1, 2, 1200.0],
        "evaders": [1, 2, 600.0],
        "evader_memory": [1, 2, 1200.0],
    }
    if algo == "dpomh_relational":
        return
    # An evader 300 m east, in view at d_obs 600, lands 300 m east on the grid.
    config = HuntConfig(n_usvs=2, n_evaders=1, d_obs=600.0, evader_memory=True)
    env = USVHuntEnv(config)
    obs, _ = env.reset(seed=0, options={"usv_xy": [[0.0, 0.0], [0.0, 5000.0]], "evader_xy": [[300.0, 0.0]]})
    batch = {k: torch.as_tensor(v[None]) for k, v in obs["usv_0"].items()}
    kwargs = algo_kwargs(hp)["policy_kwargs"]
    encoder = kwargs["features_extractor_class"](
        env.observation_space("usv_0"), **kwargs["features_extractor_kwargs"], exclude_critic_keys=True
    )
    if algo == "hist":
        grid = encoder.histogram(batch)[0, encoder.channels.index("evaders")]
        assert torch.nonzero(grid)[0, 0].item() == 15  # the 300-320 m range bin (20 m bins)
    else:
        grid = encoder.minimap(batch)[0, encoder.channels.index("evaders")]
        assert torch.nonzero(grid)[0, 1].item() == 10 + round(300 / 40)  # the pixel 7.5 -> 8 east of the centre


def test_grid_encoders_take_exclude_keys_none():
    # A YAML `exclude_keys:` with no value is None: no key excluded (it crashed in the contract).
    space = contract_space()
    for cls in (HistogramExtractor, MinimapExtractor):
        assert cls(space, exclude_keys=None).features_dim == cls(space).features_dim
