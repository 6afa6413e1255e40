"""Tests of the FEB features extractor (masked set embedding + flat pass-through)."""

from __future__ import annotations

import warnings

import gymnasium
import numpy as np
import pytest
import torch
from gymnasium import spaces
from torch import nn

from usvhunt_sb3.extractors import FEBExtractor

ATOL = 1e-6
RTOL = 1e-5


def make_space(k: int = 5, f: int = 3, flat: int = 2) -> spaces.Dict:
    return spaces.Dict(
        {
            "pts": spaces.Box(-10.0, 10.0, (k, f), np.float32),
            "pts_mask": spaces.Box(0.0, 1.0, (k,), np.float32),
            "vec": spaces.Box(-1.0, 1.0, (flat,), np.float32),
        }
    )


def hunting_like_space(n_usv: int = 4, n_evaders: int = 2) -> spaces.Dict:
    def box(*shape: int) -> spaces.Box:
        return spaces.Box(-np.inf, np.inf, shape, np.float32)

    return spaces.Dict(
        {
            "friends": box(n_usv - 1, 8),
            "friends_mask": spaces.Box(0.0, 1.0, (n_usv - 1,), np.float32),
            "evaders": box(n_evaders, 9),
            "evaders_mask": spaces.Box(0.0, 1.0, (n_evaders,), np.float32),
            "encircle": box(2),
            "self": box(4),
            "global_usvs": box(n_usv, 6),
            "global_usvs_mask": spaces.Box(0.0, 1.0, (n_usv,), np.float32),
            "global_evaders": box(n_evaders, 5),
            "global_evaders_mask": spaces.Box(0.0, 1.0, (n_evaders,), np.float32),
        }
    )


def random_obs(batch: int, k: int, f: int = 3, n_valid: int | None = None, seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    pts = torch.randn(batch, k, f, generator=g) * 3.0 + 1.0
    if n_valid is None:
        counts = torch.randint(0, k + 1, (batch,), generator=g)
    else:
        counts = torch.full((batch,), n_valid)
    mask = (torch.arange(k).unsqueeze(0) < counts.unsqueeze(1)).float()
    pts = pts * mask.unsqueeze(-1)  # contract: padding rows are zeros
    return {"pts": pts, "pts_mask": mask, "vec": torch.randn(batch, 2, generator=g)}


def seeded(space: spaces.Dict, seed: int = 0, **kwargs) -> FEBExtractor:
    torch.manual_seed(seed)
    return FEBExtractor(space, **kwargs)


def trained_stats(ext: FEBExtractor, seed: int = 1) -> FEBExtractor:
    """Give the running statistics non-trivial values, then switch to eval mode."""
    ext.train()
    with torch.no_grad():
        ext(random_obs(16, 5, seed=seed))
    return ext.eval()


# --------------------------------------------------------------------------- dims & layout


def test_a_set_without_its_mask_is_flattened_with_a_warning() -> None:
    space = make_space()
    misspelt = spaces.Dict({"pts": space["pts"], "pts_msk": space["pts_mask"], "vec": space["vec"]})
    with pytest.warns(UserWarning, match=r"'pts' is a Box of shape \(5, 3\) with no 'pts_mask'"):
        ext = FEBExtractor(misspelt)
    assert ext.set_keys == [] and ext.features_dim == 15 + 5 + 2  # every key read flat
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        FEBExtractor(make_space())  # a proper set: no warning


def test_hunting_features_dim_is_134() -> None:
    ext = FEBExtractor(hunting_like_space(), exclude_critic_keys=True)
    assert ext.features_dim == 4 * 32 + 2 + 4 == 134
    assert ext.set_keys == ["evaders", "friends"]
    assert ext.flat_keys == ["encircle", "self"]
    # Sorted by key name, masks omitted.
    assert list(ext.layout) == [
        "encircle",
        "evaders.max",
        "evaders.mean",
        "friends.max",
        "friends.mean",
        "self",
    ]
    assert ext.layout["self"] == slice(130, 134)
    full = FEBExtractor(hunting_like_space())
    assert full.features_dim == 134 + 2 * 64


def test_hunting_features_dim_is_independent_of_capacity() -> None:
    a = FEBExtractor(hunting_like_space(4, 2), exclude_critic_keys=True)
    b = FEBExtractor(hunting_like_space(48, 12), exclude_critic_keys=True)
    assert a.features_dim == b.features_dim == 134
    assert {k: v.shape for k, v in a.state_dict().items()} == {k: v.shape for k, v in b.state_dict().items()}


@pytest.mark.parametrize(
    ("use_max", "use_mean", "expected"), [(True, True, 2 * 8 + 2), (True, False, 8 + 2), (False, True, 8 + 2)]
)
def test_pooling_switches_change_features_dim(use_max: bool, use_mean: bool, expected: int) -> None:
    ext = FEBExtractor(make_space(), embed_dim=8, use_max=use_max, use_mean=use_mean)
    assert ext.features_dim == expected
    assert ext(random_obs(3, 5)).shape == (3, expected)


def test_exclude_keys() -> None:
    space = make_space()
    only_flat = FEBExtractor(space, exclude_keys=["pts"])
    assert only_flat.features_dim == 2 and only_flat.set_keys == []
    obs = random_obs(4, 5)
    assert torch.equal(only_flat(obs), obs["vec"])
    only_set = FEBExtractor(space, embed_dim=4, exclude_keys=("vec",))
    assert only_set.features_dim == 8 and only_set.flat_keys == []


def test_exclude_critic_keys_ignores_global_inputs() -> None:
    space = hunting_like_space()
    ext = seeded(space, exclude_critic_keys=True).eval()
    obs = {k: torch.as_tensor(np.stack([space[k].sample() for _ in range(3)])) for k in space.spaces}
    obs = {k: torch.nan_to_num(v.clamp(-5, 5)) for k, v in obs.items()}
    out = ext(obs)
    obs2 = dict(obs)
    for k in ("global_usvs", "global_evaders"):
        obs2[k] = torch.randn_like(obs[k])
    assert torch.equal(out, ext(obs2))
    # The actor does not even need the critic keys to be present.
    assert torch.equal(out, ext({k: v for k, v in obs.items() if not k.startswith("global_")}))


# --------------------------------------------------------------------------- errors


def test_row_counts_tell_a_set_from_the_same_set_twice() -> None:
    space = make_space(k=6)
    plain = trained_stats(seeded(space, embed_dim=8))
    counted = trained_stats(seeded(space, embed_dim=8, use_count=True, count_scale=4.0))
    assert counted.features_dim == plain.features_dim + 1
    assert counted.layout["pts.count"] == slice(16, 17) and counted.layout["vec"] == slice(17, 19)
    obs = random_obs(1, 6, n_valid=3, seed=7)
    twice = dict(obs, pts=torch.cat([obs["pts"][:, :3]] * 2, dim=1), pts_mask=torch.ones(1, 6))
    # Max and average pooling cannot tell them apart; the count can.
    assert torch.allclose(plain(twice), plain(obs), atol=ATOL, rtol=RTOL)
    assert counted(obs)[0, 16].item() == pytest.approx(3 / 4.0)
    assert counted(twice)[0, 16].item() == pytest.approx(6 / 4.0)
    # The rest of the layout is the plain extractor's (same seed, same weights).
    rest = [i for i in range(counted.features_dim) if i != 16]
    assert torch.allclose(counted(obs)[:, rest], plain(obs), atol=ATOL, rtol=RTOL)
    empty = random_obs(2, 6, n_valid=0)
    assert torch.equal(counted(empty)[:, 16], torch.zeros(2))


def test_errors() -> None:
    with pytest.raises(TypeError, match="Dict observation space following"):
        FEBExtractor(spaces.Box(0, 1, (3,)))  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"embed_dim must be an integer >= 1"):
        FEBExtractor(make_space(), embed_dim=0)
    for p in (-0.1, 1.0, "1e-1", None, True):
        with pytest.raises(ValueError, match=r"dropout must be a number in \[0, 1\)"):
            FEBExtractor(make_space(), dropout=p)
    for flag in ("use_max", "use_mean", "standardize", "exclude_critic_keys", "use_count"):
        with pytest.raises(ValueError, match=rf"{flag} must be a bool"):
            FEBExtractor(make_space(), **{flag: "false"})  # a quoted YAML value is truthy
    assert FEBExtractor(make_space(), exclude_keys=None).features_dim == FEBExtractor(make_space()).features_dim
    with pytest.raises(ValueError, match="use_max and use_mean"):
        FEBExtractor(make_space(), use_max=False, use_mean=False)
    for scale in (0, -1.0, float("nan"), "10", True):
        with pytest.raises(ValueError, match="count_scale must be a"):
            FEBExtractor(make_space(), use_count=True, count_scale=scale)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"unknown exclude_keys \['nope'\]; available keys: \['pts', 'vec'\]"):
        FEBExtractor(make_space(), exclude_keys=["nope", "vec"])
    with pytest.raises(ValueError, match="unknown exclude_keys"):
        FEBExtractor(make_space(), exclude_keys=["pts_mask"])  # masks go with their set
    with pytest.raises(ValueError, match="no observation key left"):
        FEBExtractor(make_space(), exclude_keys=["pts", "vec"])
    critic_only = spaces.Dict({"global_x": spaces.Box(0, 1, (2,))})
    with pytest.raises(ValueError, match="no observation key left"):
        FEBExtractor(critic_only, exclude_critic_keys=True)


# --------------------------------------------------------------------------- set semantics


@pytest.mark.parametrize("standardize", [True, False])
def test_permutation_invariance(standardize: bool) -> None:
    ext = trained_stats(seeded(make_space(k=7), standardize=standardize, embed_dim=16))
    obs = random_obs(6, 7, seed=3)
    out = ext(obs)
    g = torch.Generator().manual_seed(5)
    for _ in range(3):
        perm = torch.randperm(7, generator=g)  # permutes valid and padding rows alike
        permuted = dict(obs, pts=obs["pts"][:, perm], pts_mask=obs["pts_mask"][:, perm])
        assert torch.allclose(ext(permuted), out, atol=ATOL, rtol=RTOL)


def test_padding_garbage_and_extra_capacity_do_not_matter() -> None:
    ext = trained_stats(seeded(make_space(k=5), embed_dim=8, activation_fn=nn.Tanh))
    obs = random_obs(4, 5, seed=2)
    out = ext(obs)
    # Garbage (including inf/NaN) in padding rows.
    pad = obs["pts_mask"] == 0
    garbage = obs["pts"].clone()
    garbage[pad] = torch.randn_like(garbage[pad]) * 1e6
    garbage[:, -1][pad[:, -1]] = float("nan")
    assert torch.allclose(ext(dict(obs, pts=garbage)), out, atol=ATOL, rtol=RTOL)
    # Mask values are thresholded at 0.5.
    soft = obs["pts_mask"] * 0.7 + (1 - obs["pts_mask"]) * 0.3
    assert torch.allclose(ext(dict(obs, pts_mask=soft)), out, atol=ATOL, rtol=RTOL)
    # The same valid rows padded to K=9 (module was built for K=5).
    pts9 = torch.cat([obs["pts"], torch.randn(4, 4, 3) * 50], dim=1)
    mask9 = torch.cat([obs["pts_mask"], torch.zeros(4, 4)], dim=1)
    assert torch.allclose(ext(dict(obs, pts=pts9, pts_mask=mask9)), out, atol=ATOL, rtol=RTOL)


def test_matches_reference_on_valid_rows() -> None:
    ext = seeded(make_space(k=5), embed_dim=4, standardize=False).eval()
    obs = random_obs(3, 5, n_valid=3, seed=4)
    emb = torch.relu(ext.set_embedding("pts").linear(obs["pts"][:, :3]))
    expected = torch.cat([emb.amax(dim=1), emb.mean(dim=1), obs["vec"]], dim=1)
    assert torch.allclose(ext(obs), expected, atol=ATOL, rtol=RTOL)


def test_empty_sets_give_zero_pooling_and_finite_gradients() -> None:
    ext = seeded(make_space(k=5), embed_dim=8, activation_fn=nn.Tanh)  # tanh: embeddings can be < 0
    obs = random_obs(3, 5, n_valid=0, seed=6)
    obs["pts"] = torch.randn(3, 5, 3) * 100  # non-zero padding too
    for mode in (True, False):
        ext.train(mode)
        out = ext(obs)
        assert torch.isfinite(out).all()
        assert torch.equal(out[:, :16], torch.zeros(3, 16))
        assert torch.equal(out[:, 16:], obs["vec"])
    # Mixed batch: gradients through masked max/mean stay finite.
    mixed = random_obs(8, 5, seed=7)
    mixed["pts_mask"][0] = 0.0
    ext.train()
    ext(mixed).sum().backward()
    assert all(torch.isfinite(p.grad).all() for p in ext.parameters())
    # Zero-capacity set.
    zero_k = dict(obs, pts=torch.zeros(3, 0, 3), pts_mask=torch.zeros(3, 0))
    assert torch.equal(ext.eval()(zero_k)[:, :16], torch.zeros(3, 16))


# --------------------------------------------------------------------------- running stats & dropout


def test_running_stats_use_valid_rows_only() -> None:
    ext = seeded(make_space(k=6), embed_dim=4)
    norm = ext.set_embedding("pts").norm
    assert norm.running_mean.shape == norm.running_var.shape == (3,)
    batches = [random_obs(5, 6, seed=s) for s in (10, 11)]
    for b in batches:
        b["pts"][b["pts_mask"] == 0] = 1e3  # garbage padding must not leak into the stats
    ext.train()
    for b in batches:
        ext(b)
    rows = torch.cat([b["pts"][b["pts_mask"] > 0.5] for b in batches]).double()
    assert norm.count.item() == rows.shape[0]
    assert torch.allclose(norm.running_mean.double(), rows.mean(0), atol=1e-5)
    assert torch.allclose(norm.running_var.double(), rows.var(0, unbiased=False), atol=1e-4)

    # An all-padding batch does not change the stats in train mode.
    before = {k: v.clone() for k, v in ext.state_dict().items()}
    empty = random_obs(4, 6, n_valid=0)
    empty["pts"].normal_()
    ext(empty)
    # Eval mode never changes them.
    ext.eval()
    ext(random_obs(4, 6, seed=12))
    after = ext.state_dict()
    assert all(torch.equal(before[k], after[k]) for k in before)


def test_standardize_false_has_no_stats() -> None:
    ext = FEBExtractor(make_space(), standardize=False)
    assert ext.set_embedding("pts").norm is None
    assert not any("running" in k for k in ext.state_dict())


def test_dropout_only_in_train_mode() -> None:
    ext = seeded(make_space(k=5), embed_dim=16, dropout=0.5)
    obs = random_obs(8, 5, n_valid=4, seed=8)
    ext.eval()
    assert torch.equal(ext(obs), ext(obs))
    ext.train()
    torch.manual_seed(0)
    a = ext(obs)
    b = ext(obs)
    assert not torch.equal(a, b)


# --------------------------------------------------------------------------- SB3 end to end


class ToyPointsEnv(gymnasium.Env):
    """A tiny Dict env: a variable-length set of random 2-D points (+ mask) and the agent position.

    Reward: minus the distance of the agent to the nearest valid point (move with 5 discrete actions).
    """

    K = 6

    def __init__(self) -> None:
        super().__init__()
        self.observation_space = spaces.Dict(
            {
                "points": spaces.Box(-1.0, 1.0, (self.K, 2), np.float32),
                "points_mask": spaces.Box(0.0, 1.0, (self.K,), np.float32),
                "pos": spaces.Box(-1.0, 1.0, (2,), np.float32),
            }
        )
        self.action_space = spaces.Discrete(5)
        self._moves = np.array([[0, 0], [0.1, 0], [-0.1, 0], [0, 0.1], [0, -0.1]], np.float32)

    def _obs(self) -> dict[str, np.ndarray]:
        points = np.zeros((self.K, 2), np.float32)
        points[: self._n] = self._points
        mask = (np.arange(self.K) < self._n).astype(np.float32)
        return {"points": points, "points_mask": mask, "pos": self._pos.copy()}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._n = int(self.np_random.integers(1, self.K + 1))
        self._points = self.np_random.uniform(-1, 1, (self._n, 2)).astype(np.float32)
        self._pos = np.zeros(2, np.float32)
        self._t = 0
        return self._obs(), {}

    def step(self, action):
        self._pos = np.clip(self._pos + self._moves[int(action)], -1, 1).astype(np.float32)
        self._t += 1
        reward = -float(np.min(np.linalg.norm(self._points - self._pos, axis=1)))
        return self._obs(), reward, False, self._t >= 8, {}


POLICY_KWARGS = dict(features_extractor_class=FEBExtractor, features_extractor_kwargs=dict(embed_dim=8))


def test_ppo_end_to_end() -> None:
    from stable_baselines3 import PPO

    model = PPO(
        "MultiInputPolicy",
        ToyPointsEnv(),
        policy_kwargs=POLICY_KWARGS,
        n_steps=32,
        batch_size=32,
        n_epochs=2,
        device="cpu",
        seed=0,
    )
    assert isinstance(model.policy.features_extractor, FEBExtractor)
    model.learn(64)
    norm = model.policy.features_extractor.set_embedding("points").norm
    assert norm.count.item() > 0  # stats were updated during the gradient steps
    obs, _ = ToyPointsEnv().reset(seed=1)
    action, _ = model.predict(obs, deterministic=True)
    assert ToyPointsEnv().action_space.contains(int(action))


def test_recurrent_ppo_end_to_end() -> None:
    from sb3_contrib import RecurrentPPO

    model = RecurrentPPO(
        "MultiInputLstmPolicy",
        ToyPointsEnv(),
        policy_kwargs=dict(POLICY_KWARGS, lstm_hidden_size=16),
        n_steps=32,
        batch_size=32,
        n_epochs=2,
        device="cpu",
        seed=0,
    )
    assert isinstance(model.policy.features_extractor, FEBExtractor)
    model.learn(64)
    obs, _ = ToyPointsEnv().reset(seed=1)
    action, state = model.predict(obs, deterministic=True)
    assert state is not None


def test_an_orphan_mask_key_is_flat_and_an_excluded_key_may_break_the_contract():
    # PettingZoo's {"observation", "action_mask"}: a NAME_mask with no NAME is an ordinary flat key.
    base = {"pts": spaces.Box(-1, 1, (3, 2)), "pts_mask": spaces.Box(0, 1, (3,))}
    feb = FEBExtractor(spaces.Dict({**base, "action_mask": spaces.Box(0, 1, (4,))}), embed_dim=4)
    assert "action_mask" in feb.layout and feb.layout["action_mask"].stop - feb.layout["action_mask"].start == 4
    # A key the contract refuses is only refused when it is read.
    with pytest.raises(ValueError, match="flat key 'mode' must be a Box"):
        FEBExtractor(spaces.Dict({**base, "mode": spaces.Discrete(3)}), embed_dim=4)
    feb = FEBExtractor(spaces.Dict({**base, "mode": spaces.Discrete(3)}), embed_dim=4, exclude_keys=["mode"])
    assert "mode" not in feb.layout
