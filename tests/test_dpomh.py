"""Tests of DPOMH-PPO (usvhunt_sb3.algos.dpomh) on a small contract-following toy env."""

from __future__ import annotations

import copy

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from sb3_contrib.common.recurrent.buffers import RecurrentDictRolloutBuffer
from sb3_contrib.common.recurrent.policies import RecurrentActorCriticPolicy
from sb3_contrib.common.recurrent.type_aliases import RNNStates
from stable_baselines3.common.torch_layers import CombinedExtractor
from stable_baselines3.common.vec_env import DummyVecEnv

from usvhunt_sb3.algos import DPOMHPPO, DPOMHPolicy
from usvhunt_sb3.algos.dpomh import PreRNNEncoder, check_capacity_compatible
from usvhunt_sb3.contract import is_critic_key
from usvhunt_sb3.extractors.feb import FEBExtractor
from usvhunt_sb3.vec_env import make_vec_env

HIDDEN = 16
SMALL_POLICY = dict(
    lstm_hidden_size=HIDDEN,
    pre_rnn_arch=[32, 32],
    features_extractor_kwargs=dict(embed_dim=8),
)


class ToyHuntEnv(gym.Env):
    """Point agent that must reach one of a few targets; friends are static distractors.

    Local keys: ``self`` (flat: position, velocity), ``friends`` / ``targets`` (sets; targets only
    when within sensing range). Critic keys: ``global_targets`` (set: all targets' absolute
    positions) and ``global_time`` (flat).

    :param friend_capacity: capacity K of the friends set (``n_friends`` rows are valid).
    :param target_capacity: capacity K of the targets sets (``n_targets`` rows are valid).
    :param n_friends: number of valid friends.
    :param n_targets: number of valid targets.
    :param max_steps: truncation horizon (short, so that episodes start often).
    :param friend_features: per-row feature size F of the friends set.
    """

    def __init__(
        self,
        friend_capacity: int = 3,
        target_capacity: int = 3,
        n_friends: int = 2,
        n_targets: int = 2,
        max_steps: int = 9,
        friend_features: int = 4,
    ) -> None:
        super().__init__()
        self.n_friends, self.n_targets, self.max_steps = n_friends, n_targets, max_steps
        self.friend_features = friend_features
        box = spaces.Box
        self.observation_space = spaces.Dict(
            {
                "self": box(-10.0, 10.0, (4,), np.float32),
                "friends": box(-10.0, 10.0, (friend_capacity, friend_features), np.float32),
                "friends_mask": box(0.0, 1.0, (friend_capacity,), np.float32),
                "targets": box(-10.0, 10.0, (target_capacity, 3), np.float32),
                "targets_mask": box(0.0, 1.0, (target_capacity,), np.float32),
                "global_targets": box(-10.0, 10.0, (target_capacity, 2), np.float32),
                "global_targets_mask": box(0.0, 1.0, (target_capacity,), np.float32),
                "global_time": box(0.0, 1.0, (1,), np.float32),
            }
        )
        self.action_space = box(-1.0, 1.0, (2,), np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[dict, dict]:
        super().reset(seed=seed)
        self.pos = self.np_random.uniform(-1, 1, 2)
        self.vel = np.zeros(2)
        self.friends = self.np_random.uniform(-1, 1, (self.n_friends, 2))
        self.goals = self.np_random.uniform(-1, 1, (self.n_targets, 2))
        self.t = 0
        return self._obs(), {}

    def _obs(self) -> dict[str, np.ndarray]:
        space = self.observation_space.spaces
        obs = {k: np.zeros(s.shape, np.float32) for k, s in space.items()}
        obs["self"][:] = np.concatenate([self.pos, self.vel])
        rel_f = self.friends - self.pos
        obs["friends"][: self.n_friends, :2] = rel_f
        obs["friends"][: self.n_friends, 2:] = np.linalg.norm(rel_f, axis=1, keepdims=True)
        obs["friends_mask"][: self.n_friends] = 1.0
        rel_t = self.goals - self.pos
        dist = np.linalg.norm(rel_t, axis=1)
        seen = dist < 1.0
        obs["targets"][: self.n_targets] = np.concatenate([rel_t, dist[:, None]], axis=1) * seen[:, None]
        obs["targets_mask"][: self.n_targets] = seen
        obs["global_targets"][: self.n_targets] = self.goals
        obs["global_targets_mask"][: self.n_targets] = 1.0
        obs["global_time"][0] = self.t / self.max_steps
        return obs

    def step(self, action: np.ndarray) -> tuple[dict, float, bool, bool, dict]:
        self.vel = 0.2 * np.clip(action, -1, 1)
        self.pos = np.clip(self.pos + self.vel, -2, 2)
        self.t += 1
        dist = np.linalg.norm(self.goals - self.pos, axis=1).min()
        terminated = bool(dist < 0.2)
        truncated = self.t >= self.max_steps
        return self._obs(), float(-dist + 5.0 * terminated), terminated, truncated, {}


def make_venv(n_envs: int = 2, **env_kwargs) -> DummyVecEnv:
    return DummyVecEnv([lambda: ToyHuntEnv(**env_kwargs) for _ in range(n_envs)])


def make_model(venv: DummyVecEnv, rnn_type: str = "gru", seed: int = 0, **kwargs) -> DPOMHPPO:
    policy_kwargs = {**SMALL_POLICY, "rnn_type": rnn_type, **kwargs.pop("policy_kwargs", {})}
    params = dict(n_steps=16, batch_size=32, n_epochs=2, seed=seed, device="cpu")
    params.update(kwargs)
    return DPOMHPPO("DPOMHPolicy", venv, policy_kwargs=policy_kwargs, **params)


def zero_states(policy: DPOMHPolicy, n: int) -> tuple[th.Tensor, th.Tensor]:
    shape = (policy.n_lstm_layers, n, policy.lstm_hidden_size)
    return th.zeros(shape), th.zeros(shape)


def random_obs(space: spaces.Dict, n: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
    obs = {k: rng.normal(size=(n, *s.shape)).astype(np.float32) for k, s in space.spaces.items()}
    for k in obs:
        if k.endswith("_mask"):
            obs[k] = (rng.random(obs[k].shape) < 0.6).astype(np.float32)
    return obs


def filled_buffer(policy: DPOMHPolicy, rng: np.random.Generator, n_steps: int = 24, n_envs: int = 3):
    """A real RecurrentDictRolloutBuffer with random observations, states and episode starts."""
    shape = (n_steps, policy.n_lstm_layers, n_envs, policy.lstm_hidden_size)
    buf = RecurrentDictRolloutBuffer(
        n_steps,
        policy.observation_space,
        policy.action_space,
        shape,
        "cpu",
        gae_lambda=0.95,
        gamma=0.99,
        n_envs=n_envs,
    )
    for _ in range(n_steps):
        states = RNNStates(
            tuple(th.randn(shape[1:]) for _ in range(2)),
            tuple(th.randn(shape[1:]) for _ in range(2)),
        )
        buf.add(
            random_obs(policy.observation_space, n_envs, rng),
            rng.uniform(-1, 1, (n_envs, 2)).astype(np.float32),
            rng.normal(size=n_envs).astype(np.float32),
            rng.random(n_envs) < 0.25,
            th.randn(n_envs),
            th.randn(n_envs),
            lstm_states=states,
        )
    buf.compute_returns_and_advantage(last_values=th.zeros(n_envs), dones=np.zeros(n_envs))
    return buf


def obs_tensor(obs: dict[str, np.ndarray]) -> dict[str, th.Tensor]:
    return {k: th.as_tensor(v) for k, v in obs.items()}


# --------------------------------------------------------------------------- fast sequence path
@pytest.mark.parametrize("rnn_type", ["gru", "lstm"])
def test_fast_sequence_matches_loop_on_buffer_batches(rnn_type: str, monkeypatch: pytest.MonkeyPatch) -> None:
    th.manual_seed(0)
    model = make_model(make_venv(), rnn_type=rnn_type)
    policy = model.policy
    policy.set_training_mode(False)  # the FEB's running statistics must not move between the two passes
    buf = filled_buffer(policy, np.random.default_rng(0))
    n_batches = n_reset_sequences = 0
    for batch in buf.get(batch_size=20):
        args = (batch.observations, batch.actions, batch.lstm_states, batch.episode_starts)
        policy.fast_sequence = False
        with th.no_grad():
            values_loop, logp_loop, ent_loop = policy.evaluate_actions(*args)
        policy.fast_sequence = True
        with monkeypatch.context() as m:  # buffer batches satisfy the precondition: no fallback allowed
            m.setattr(policy, "_process_sequence_loop", lambda *a: pytest.fail("fell back to the loop"))
            with th.no_grad():
                values_fast, logp_fast, ent_fast = policy.evaluate_actions(*args)
        th.testing.assert_close(values_fast, values_loop, atol=1e-5, rtol=0)
        th.testing.assert_close(logp_fast, logp_loop, atol=1e-5, rtol=0)
        th.testing.assert_close(ent_fast, ent_loop, atol=1e-5, rtol=0)
        n_seq = batch.lstm_states.pi[0].shape[1]
        n_reset_sequences += int(batch.episode_starts.reshape(n_seq, -1)[:, 0].sum())
        n_batches += 1
    assert n_batches >= 3 and n_reset_sequences > 0  # the reset at t=0 was exercised


@pytest.mark.parametrize("rnn_type", ["gru", "lstm"])
def test_fast_sequence_final_states_and_fallback(rnn_type: str) -> None:
    th.manual_seed(1)
    policy = make_model(make_venv(), rnn_type=rnn_type).policy
    rnn = policy.lstm_actor
    n_seq, length = 5, 7
    features = th.randn(n_seq * length, rnn.input_size)
    states = (th.randn(1, n_seq, HIDDEN), th.randn(1, n_seq, HIDDEN))
    # episode starts at t=0 only: fast path, identical outputs and final states
    starts = th.zeros(n_seq, length)
    starts[[0, 3], 0] = 1.0
    out_fast, st_fast = policy._process_sequence(features, states, starts.flatten(), rnn)
    out_loop, st_loop = policy._process_sequence_loop(features, states, starts.flatten(), rnn)
    th.testing.assert_close(out_fast, out_loop, atol=1e-5, rtol=0)
    for a, b in zip(st_fast, st_loop, strict=True):
        th.testing.assert_close(a, b, atol=1e-5, rtol=0)
    if rnn_type == "gru":
        assert th.all(st_fast[1] == 0)  # dummy cell state
    else:  # the reference loop is sb3-contrib's own semantics
        out_ref, _ = RecurrentActorCriticPolicy._process_sequence(features, states, starts.flatten(), rnn)
        th.testing.assert_close(out_fast, out_ref, atol=1e-5, rtol=0)
    # an episode start after t=0 violates the precondition: the result must still be the loop's
    starts[1, 4] = 1.0
    out_fast, _ = policy._process_sequence(features, states, starts.flatten(), rnn)
    out_loop, _ = policy._process_sequence_loop(features, states, starts.flatten(), rnn)
    th.testing.assert_close(out_fast, out_loop, atol=1e-5, rtol=0)


# --------------------------------------------------------------------------- structure / CTDE
def test_default_structure() -> None:
    policy = DPOMHPPO("DPOMHPolicy", make_venv(), n_steps=8, device="cpu").policy
    assert isinstance(policy.lstm_actor, th.nn.GRU) and isinstance(policy.lstm_critic, th.nn.GRU)
    assert policy.lstm_actor.hidden_size == 128 and policy.lstm_actor.num_layers == 1
    for enc in (policy.pi_features_extractor, policy.vf_features_extractor):
        assert isinstance(enc, PreRNNEncoder)
        widths = [m.out_features for m in enc.pre_rnn if isinstance(m, th.nn.Linear)]
        assert widths == [128, 128]
        assert type(enc.extractor).__name__ == "FEBExtractor"
    assert policy.pi_features_extractor is not policy.vf_features_extractor
    assert not any(is_critic_key(k) for k in policy.pi_features_extractor.keys)
    assert "global_targets" in policy.vf_features_extractor.keys
    # actor FEB drops the global set and flat key, the critic's keeps them
    assert policy.pi_features_extractor.extractor.features_dim < policy.vf_features_extractor.extractor.features_dim
    assert policy.action_net.in_features == 128  # net_arch after the RNN is empty by default


@pytest.mark.parametrize(
    "centralised, extractor",
    [(True, FEBExtractor), (False, FEBExtractor), (True, CombinedExtractor), (False, CombinedExtractor)],
)
def test_actor_blind_to_global_state(centralised: bool, extractor: type) -> None:
    venv = make_venv(n_envs=3)
    kwargs = dict(centralised_critic=centralised, features_extractor_class=extractor)
    if extractor is CombinedExtractor:  # no exclude_critic_keys: the encoder gets the local sub-space
        kwargs["features_extractor_kwargs"] = {}
    policy = make_model(venv, policy_kwargs=kwargs).policy
    policy.set_training_mode(False)
    obs = venv.reset()
    other = copy.deepcopy(obs)
    rng = np.random.default_rng(3)
    for k in other:
        if is_critic_key(k):
            other[k] = rng.normal(size=other[k].shape).astype(np.float32) + 3.0
    states, starts = zero_states(policy, 3), th.ones(3)
    with th.no_grad():
        dist_a, _ = policy.get_distribution(obs_tensor(obs), states, starts)
        dist_b, _ = policy.get_distribution(obs_tensor(other), states, starts)
        th.testing.assert_close(dist_a.distribution.mean, dist_b.distribution.mean, atol=0, rtol=0)
        th.testing.assert_close(dist_a.distribution.stddev, dist_b.distribution.stddev, atol=0, rtol=0)
        v_a = policy.predict_values(obs_tensor(obs), states, starts)
        v_b = policy.predict_values(obs_tensor(other), states, starts)
    act_a, _ = policy.predict(obs, deterministic=True)
    act_b, _ = policy.predict(other, deterministic=True)
    np.testing.assert_array_equal(act_a, act_b)
    if centralised:
        assert not th.allclose(v_a, v_b)  # the centralised critic does read the global state
    else:
        th.testing.assert_close(v_a, v_b, atol=0, rtol=0)  # IL: critic blind too
        assert not any(is_critic_key(k) for k in policy.vf_features_extractor.keys)


def test_predict_with_local_keys_only() -> None:
    venv = make_venv(n_envs=2)
    model = make_model(venv)
    obs = venv.reset()
    local = {k: v for k, v in obs.items() if not is_critic_key(k)}
    state, starts = None, np.ones(2, dtype=bool)
    state_l = None
    for _ in range(4):
        act, state = model.predict(obs, state=state, episode_start=starts, deterministic=True)
        act_l, state_l = model.predict(local, state=state_l, episode_start=starts, deterministic=True)
        np.testing.assert_array_equal(act, act_l)
        obs, _, dones, _ = venv.step(act)
        local = {k: v for k, v in obs.items() if not is_critic_key(k)}
        starts = dones
    # a single, non-vectorised local observation
    single, _ = ToyHuntEnv().reset(seed=0)
    act1, _ = model.predict({k: v for k, v in single.items() if not is_critic_key(k)}, deterministic=True)
    assert act1.shape == (2,)


# --------------------------------------------------------------------------- training
@pytest.mark.parametrize("rnn_type", ["gru", "lstm"])
def test_learn_writes_tensorboard(rnn_type: str, tmp_path) -> None:
    model = make_model(make_venv(n_envs=2), rnn_type=rnn_type, n_steps=64, batch_size=64, tensorboard_log=str(tmp_path))
    model.learn(256)
    assert model.num_timesteps == 256
    events = list(tmp_path.glob("DPOMHPPO_1/events.out.tfevents.*"))
    assert events and events[0].stat().st_size > 0
    # the GRU's dummy cell state stays zero through rollouts
    if rnn_type == "gru":
        assert th.all(model._last_lstm_states.pi[1] == 0) and th.all(model._last_lstm_states.vf[1] == 0)


def test_seeded_training_is_deterministic() -> None:
    vecs = []
    for seed in (0, 0, 1):
        model = make_model(make_venv(n_envs=2), seed=seed)
        model.learn(32)
        vecs.append(model.policy.parameters_to_vector())
    np.testing.assert_array_equal(vecs[0], vecs[1])
    assert not np.array_equal(vecs[0], vecs[2])


def test_stock_alias_still_works() -> None:
    model = DPOMHPPO("MultiInputLstmPolicy", make_venv(), n_steps=8, batch_size=16, n_epochs=1, device="cpu")
    assert not isinstance(model.policy, DPOMHPolicy)
    model.learn(16)


def test_feedforward_critic_option() -> None:
    model = make_model(make_venv(), policy_kwargs=dict(enable_critic_lstm=False, pre_rnn_arch=[]))
    assert model.policy.lstm_critic is None
    assert model.policy.critic.in_features == model.policy.vf_features_extractor.features_dim
    model.learn(32)


# --------------------------------------------------------------------------- save / load
def rollout_actions(model: DPOMHPPO, observations: list[dict], starts: list[np.ndarray]) -> np.ndarray:
    state, acts = None, []
    for obs, start in zip(observations, starts, strict=True):
        act, state = model.predict(obs, state=state, episode_start=start, deterministic=True)
        acts.append(act)
    return np.stack(acts)


def collect(venv: DummyVecEnv, n: int = 6) -> tuple[list[dict], list[np.ndarray]]:
    rng = np.random.default_rng(0)
    obs, observations, starts, start = venv.reset(), [], [], np.ones(venv.num_envs, dtype=bool)
    for _ in range(n):
        observations.append(obs)
        starts.append(start)
        obs, _, start, _ = venv.step(rng.uniform(-1, 1, (venv.num_envs, 2)).astype(np.float32))
    return observations, starts


@pytest.mark.parametrize("rnn_type", ["gru", "lstm"])
def test_save_load_identical_actions(rnn_type: str, tmp_path) -> None:
    venv = make_venv()
    model = make_model(venv, rnn_type=rnn_type, policy_kwargs=dict(pre_rnn_arch=dict(pi=[32], vf=[16, 16])))
    model.learn(32)
    model.save(tmp_path / "model.zip")
    loaded = DPOMHPPO.load(tmp_path / "model.zip", env=make_venv(), device="cpu")
    assert loaded.policy.rnn_type == rnn_type and isinstance(loaded.policy, DPOMHPolicy)
    observations, starts = collect(make_venv())
    np.testing.assert_array_equal(
        rollout_actions(model, observations, starts), rollout_actions(loaded, observations, starts)
    )
    # policy-only save/load keeps the DPOMH options too
    model.policy.save(str(tmp_path / "policy.pt"))
    policy = DPOMHPolicy.load(str(tmp_path / "policy.pt"), device="cpu")
    assert policy.rnn_type == rnn_type and policy._pre_rnn_arch == {"pi": [32], "vf": [16, 16]}
    act, _ = policy.predict(observations[0], episode_start=starts[0], deterministic=True)
    np.testing.assert_array_equal(act, rollout_actions(model, observations[:1], starts[:1])[0])


def pad_sets(obs: dict[str, np.ndarray], space: spaces.Dict, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Pad every set of a batched obs to the capacities of ``space`` (garbage rows, mask 0)."""
    out = {}
    for k, v in obs.items():
        target = space.spaces[k].shape
        if v.shape[1:] == target:
            out[k] = v
            continue
        pad = rng.normal(size=(v.shape[0], target[0] - v.shape[1], *target[1:])).astype(np.float32)
        if k.endswith("_mask"):
            pad[:] = 0.0
        out[k] = np.concatenate([v, pad], axis=1)
    return out


def test_load_with_capacity_change(tmp_path) -> None:
    small = make_venv(friend_capacity=3, target_capacity=2)
    model = make_model(small)
    model.learn(32)
    path = tmp_path / "small.zip"
    model.save(path)
    big = make_venv(friend_capacity=7, target_capacity=5)
    with pytest.raises(ValueError, match="Observation spaces do not match"):
        DPOMHPPO.load(path, env=big, device="cpu")
    loaded = DPOMHPPO.load(path, env=big, device="cpu", allow_capacity_change=True)
    assert loaded.policy.observation_space["friends"].shape == (7, 4)
    for key, value in model.policy.state_dict().items():
        th.testing.assert_close(loaded.policy.state_dict()[key], value, atol=0, rtol=0)
    # same valid rows, extra padding rows: identical deterministic actions
    observations, starts = collect(small)
    rng = np.random.default_rng(5)
    padded = [pad_sets(o, loaded.observation_space, rng) for o in observations]
    np.testing.assert_array_equal(rollout_actions(model, observations, starts), rollout_actions(loaded, padded, starts))
    loaded.learn(32)  # and it trains at the new capacity
    # without an env: give the target space directly (prediction only)
    bare = DPOMHPPO.load(path, device="cpu", allow_capacity_change=True, observation_space=big.observation_space)
    np.testing.assert_array_equal(rollout_actions(bare, padded, starts), rollout_actions(model, observations, starts))


def test_capacity_change_errors(tmp_path) -> None:
    model = make_model(make_venv())
    path = tmp_path / "m.zip"
    model.save(path)
    wrong_f = make_venv(friend_capacity=5, friend_features=6)
    with pytest.raises(ValueError, match=r"'friends'.*\(3, 4\).*\(5, 6\)"):
        DPOMHPPO.load(path, env=wrong_f, device="cpu", allow_capacity_change=True)
    space = make_venv().observation_space
    fewer = spaces.Dict({k: s for k, s in space.spaces.items() if k != "global_time"})
    with pytest.raises(ValueError, match="missing \\['global_time'\\]"):
        check_capacity_compatible(space, fewer)
    flat_changed = spaces.Dict({**space.spaces, "self": spaces.Box(-1, 1, (5,), np.float32)})
    with pytest.raises(ValueError, match="flat key 'self'"):
        check_capacity_compatible(space, flat_changed)
    assert check_capacity_compatible(space, space) is False
    # an extractor whose weights depend on K cannot change capacity
    flat_model = make_model(
        make_venv(),
        policy_kwargs=dict(features_extractor_class=CombinedExtractor, features_extractor_kwargs={}),
    )
    flat_model.save(tmp_path / "flat.zip")
    with pytest.raises(RuntimeError, match="depend on K"):
        DPOMHPPO.load(tmp_path / "flat.zip", env=make_venv(friend_capacity=5), allow_capacity_change=True)


# --------------------------------------------------------------------------- argument errors
def test_bad_arguments() -> None:
    with pytest.raises(ValueError, match=r"rnn_type.*\['gru', 'lstm'\]"):
        make_model(make_venv(), rnn_type="rnn")
    with pytest.raises(ValueError, match="share_features_extractor"):
        make_model(make_venv(), policy_kwargs=dict(share_features_extractor=True))

    class BoxEnv(gym.Env):
        observation_space = spaces.Box(-1, 1, (3,), np.float32)
        action_space = spaces.Box(-1, 1, (2,), np.float32)

        def reset(self, *, seed=None, options=None):
            return np.zeros(3, np.float32), {}

        def step(self, action):
            return np.zeros(3, np.float32), 0.0, False, False, {}

    with pytest.raises(TypeError, match="Dict observation space"):
        DPOMHPPO("DPOMHPolicy", DummyVecEnv([BoxEnv]), n_steps=8, device="cpu")
    with pytest.raises(TypeError, match="Dict observation space"):
        DPOMHPolicy(BoxEnv.observation_space, BoxEnv.action_space, lambda _: 3e-4)


@pytest.mark.parametrize(
    ("policy_kwargs", "message"),
    [
        ({"centralised_critic": "no"}, "centralised_critic must be a bool, got 'no'"),  # a truthy string
        ({"features_extractor_kwargs": {"exclude_critic_keys": True}}, "hide the global_\\* keys"),
        ({"lstm_hidden_size": 0}, "lstm_hidden_size must be an integer >= 1, got 0"),
        ({"pre_rnn_arch": 128}, "pre_rnn_arch must be a list of layer widths"),
        ({"pre_rnn_arch": {"pi": [0]}}, r"pre_rnn_arch\['pi'\] must be a list"),
    ],
)
def test_bad_policy_values_name_the_field(policy_kwargs, message) -> None:
    with pytest.raises(ValueError, match=message):
        make_model(make_venv(), policy_kwargs={**SMALL_POLICY, **policy_kwargs})


def test_a_local_critic_may_exclude_the_critic_keys() -> None:
    # Without the centralised critic nothing reads the global_* keys: the flag changes nothing there.
    model = make_model(
        make_venv(),
        policy_kwargs={
            **SMALL_POLICY,
            "centralised_critic": False,
            "features_extractor_kwargs": {"embed_dim": 8, "exclude_critic_keys": True},
        },
    )
    assert not any(is_critic_key(k) for k in model.policy.vf_features_extractor.keys)


@pytest.mark.parametrize(
    "policy_kwargs, match",
    [
        ({"features_extractor_kwargs": 5}, "features_extractor_kwargs must be a mapping"),
        ({"features_extractor_class": th.nn.ReLU}, "features_extractor_class must be a BaseFeaturesExtractor subclass"),
        ({"features_extractor_class": "FEBExtractor"}, "features_extractor_class must be a BaseFeaturesExtractor"),
    ],
)
def test_bad_extractor_arguments_are_named(policy_kwargs, match):
    venv = make_vec_env("3v1", n_envs=1, seed=0)
    with pytest.raises(ValueError, match=match):
        DPOMHPPO("DPOMHPolicy", venv, n_steps=8, batch_size=12, policy_kwargs=policy_kwargs)


@pytest.mark.parametrize("kwargs", [{"n_steps": 0}, {"n_epochs": 0}, {"batch_size": 1}, {"n_steps": 8.0}])
def test_rollout_and_update_sizes_are_checked_by_name(kwargs):
    venv = make_vec_env("3v1", n_envs=1, seed=0)
    name = next(iter(kwargs))
    with pytest.raises(ValueError, match=rf"{name} must be an integer >= "):
        DPOMHPPO("DPOMHPolicy", venv, **{"n_steps": 8, "batch_size": 12, **kwargs})
