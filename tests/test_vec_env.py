"""Tests of usvhunt_sb3.vec_env: the SuperSuit VecEnv of hunting worlds and its fixes."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.vec_env import VecMonitor

from usvhunt_sb3.algos import DPOMHPPO
from usvhunt_sb3.config import HuntConfig
from usvhunt_sb3.envs.usv_hunt import USVHuntEnv
from usvhunt_sb3.vec_env import HUNT_INFO_KEYWORDS, HuntVecEnv, find_hunt_vec_env, make_vec_env

SMALL_POLICY = dict(lstm_hidden_size=16, pre_rnn_arch=[32], features_extractor_kwargs=dict(embed_dim=8))


def _slot(obs: dict[str, np.ndarray], i: int) -> dict[str, np.ndarray]:
    return {k: v[i] for k, v in obs.items()}


def _zeros(venv) -> np.ndarray:
    return np.zeros((venv.num_envs, 2), dtype=np.float32)


def test_slots_spaces_and_step_values():
    venv = make_vec_env("6v3", n_envs=2, seed=0, t_max=10)
    assert isinstance(venv, VecMonitor) and isinstance(venv.venv, HuntVecEnv)
    assert venv.num_envs == 12 and venv.agents_per_world == 6 and len(venv.hunt_envs) == 2
    assert venv.hunt_envs[0] is not venv.hunt_envs[1]
    assert isinstance(venv.observation_space, spaces.Dict) and venv.action_space.shape == (2,)
    obs = venv.reset()
    assert set(obs) == set(venv.observation_space.spaces)
    for key, space in venv.observation_space.spaces.items():
        assert obs[key].shape == (12, *space.shape) and obs[key].dtype == np.float32, key
    assert obs["friends"].shape == (12, 5, 8) and obs["evaders"].shape == (12, 3, 9)
    assert len(venv.reset_infos) == 12
    # env_checker-style: every slot's observation lies in the (per-agent) space.
    rng = np.random.default_rng(0)
    for _ in range(3):
        obs, rewards, dones, infos = venv.step(rng.uniform(-1, 1, (12, 2)).astype(np.float32))
        assert all(venv.observation_space.contains(_slot(obs, i)) for i in range(12))
        assert rewards.shape == (12,) and rewards.dtype == np.float32 and np.all(np.isfinite(rewards))
        assert dones.shape == (12,) and dones.dtype == bool and not dones.any()
        assert len(infos) == 12 and all(isinstance(i, dict) for i in infos)
        assert not infos[0]["TimeLimit.truncated"]
    venv.close()


def test_config_forms_and_overrides():
    cfg = HuntConfig.from_scenario("6v3", t_max=30)
    assert make_vec_env(cfg, monitor=False).hunt_envs[0].config == cfg
    venv = make_vec_env(cfg, monitor=False, t_max=12)
    assert isinstance(venv, HuntVecEnv) and venv.hunt_envs[0].config.t_max == 12
    assert make_vec_env(None, n_usvs=4, n_evaders=2, monitor=False).num_envs == 4
    assert make_vec_env("usv_hunt-3v1", n_envs=3).num_envs == 9


@pytest.mark.parametrize("n_envs", [0, -1, 1.5, True, "2"])
def test_bad_n_envs(n_envs):
    with pytest.raises(ValueError, match="n_envs"):
        make_vec_env("6v3", n_envs=n_envs)


def test_bad_arguments():
    with pytest.raises(ValueError, match="seed"):
        make_vec_env("6v3", seed=-1)
    with pytest.raises(TypeError, match="config"):
        make_vec_env(12)
    with pytest.raises(ValueError, match="unknown HuntConfig field"):
        make_vec_env("6v3", not_a_field=1)
    with pytest.raises(ValueError, match="scenario"):
        make_vec_env("six-v-three")


def test_seeding_per_copy_and_reproducible():
    def first_obs(seed):
        venv = make_vec_env("3v2", n_envs=2, seed=seed)
        return venv.reset()["global_evaders"]

    a, b, c = first_obs(3), first_obs(3), first_obs(4)
    np.testing.assert_array_equal(a, b)  # reproducible
    assert not np.array_equal(a[:3], a[3:])  # the two copies differ
    np.testing.assert_array_equal(c[:3], a[3:])  # copy k gets seed + k
    # seed() re-seeds the next reset (what PPO(seed=...) calls); one seed per slot, by world.
    venv = make_vec_env("3v2", n_envs=2, seed=None)
    assert venv.seed(3) == [3, 3, 3, 4, 4, 4]
    np.testing.assert_array_equal(venv.reset()["global_evaders"], a)
    # Trajectories are reproducible too (auto-resets included).
    runs = []
    for _ in range(2):
        venv = make_vec_env("3v2", n_envs=2, seed=5, t_max=4)
        venv.reset()
        rng = np.random.default_rng(1)
        runs.append([venv.step(rng.uniform(-1, 1, (6, 2)).astype(np.float32))[0]["friends"] for _ in range(6)])
    for x, y in zip(*runs, strict=True):
        np.testing.assert_array_equal(x, y)


def test_truncation_info_terminal_observation_and_monitor():
    venv = make_vec_env("3v2", n_envs=2, seed=0, t_max=3)
    venv.reset()
    for _ in range(2):
        _, _, dones, infos = venv.step(_zeros(venv))
        assert not dones.any() and not any(i["TimeLimit.truncated"] for i in infos)
        assert not any("terminal_observation" in i or "episode" in i for i in infos)
    obs, _, dones, infos = venv.step(_zeros(venv))
    assert dones.all()
    for info in infos:
        assert info["TimeLimit.truncated"] is True  # reaches SB3 -> time-limit bootstrapping
        terminal = info["terminal_observation"]
        assert venv.observation_space.contains(terminal)
        assert set(info["episode"]) == {"r", "l", "t", *HUNT_INFO_KEYWORDS}
        assert info["episode"]["l"] == 3 and info["episode"]["completion_time"] == 3.0
    # The returned observation is already the next episode's first one.
    assert not np.array_equal(obs["global_evaders"][0], infos[0]["terminal_observation"]["global_evaders"])


def test_env_access_and_set_difficulty():
    venv = make_vec_env("3v2", n_envs=2, seed=0, t_max=5)
    hunt = find_hunt_vec_env(venv)
    assert hunt is venv.venv and venv.hunt_envs is hunt.hunt_envs
    assert list(hunt.world_slots) == [0, 3]
    assert venv.get_attr("difficulty") == [1.0] * 6
    assert venv.env_method("set_difficulty", 0.3) == [None] * 6
    assert [e.difficulty for e in venv.hunt_envs] == [0.3, 0.3]
    venv.env_method("set_difficulty", 0.6, indices=[4])  # a slot of world 1 only
    assert [e.difficulty for e in venv.hunt_envs] == [0.3, 0.6]
    assert venv.get_attr("difficulty", indices=[0, 5]) == [0.3, 0.6]
    venv.set_difficulty(0.5)  # the wrapper's own method, found through VecMonitor
    venv.set_attr("render_mode", None, indices=2)
    assert [e.difficulty for e in venv.hunt_envs] == [0.5, 0.5]
    assert venv.env_is_wrapped(VecMonitor) == [False] * 6
    with pytest.raises(ValueError, match="difficulty"):
        venv.set_difficulty(1.5)
    with pytest.raises(IndexError):
        venv.get_attr("difficulty", indices=[6])
    # Takes effect at the next reset: d_cap doubles at d = 0.
    venv.set_difficulty(0.0)
    venv.reset()
    cfg = venv.hunt_envs[0].config
    assert all(float(e.trajectory[-1]["d_cap"]) == cfg.effective_d_cap(0.0) for e in venv.hunt_envs)
    assert venv.step(_zeros(venv))[3][0]["difficulty"] == 0.0
    # Reset options reach every world too (the env's own "difficulty" option).
    venv.set_options({"difficulty": 0.25})
    venv.reset()
    assert [e.difficulty for e in venv.hunt_envs] == [0.25, 0.25]
    with pytest.raises(ValueError, match="options"):
        venv.set_options([{"difficulty": 0.1}] * 3 + [{}] * 3)


def _learn(seed: int = 0, **kwargs) -> DPOMHPPO:
    env = make_vec_env("6v3", n_envs=2, seed=0, t_max=40)
    model = DPOMHPPO("DPOMHPolicy", env, n_steps=32, batch_size=64, seed=seed, **kwargs)
    return model.learn(128)


def test_dpomh_learns_and_is_deterministic():
    # PPO(seed=...) must work (SuperSuit alone raises) and make the run reproducible.
    a = _learn(policy_kwargs=SMALL_POLICY, n_epochs=2)
    b = _learn(policy_kwargs=SMALL_POLICY, n_epochs=2)
    assert a.num_timesteps == 384
    sa, sb = a.policy.state_dict(), b.policy.state_dict()
    assert all(th.equal(sa[k], sb[k]) for k in sa)
    np.testing.assert_array_equal(a.rollout_buffer.observations["friends"], b.rollout_buffer.observations["friends"])


def test_ep_info_buffer_has_hunting_metrics():
    env = make_vec_env("3v2", n_envs=2, seed=0, t_max=8)
    model = DPOMHPPO("DPOMHPolicy", env, n_steps=8, batch_size=24, n_epochs=1, seed=0, policy_kwargs=SMALL_POLICY)
    model.learn(48)
    assert len(model.ep_info_buffer) == 6  # each agent slot counts as an episode (SB3 convention)
    assert all(set(HUNT_INFO_KEYWORDS) <= set(ep) for ep in model.ep_info_buffer)


# ---------------------------------------------------------------------- benchmark smoke runs (no timing asserted)
def _run_benchmark(name: str, argv: list[str]) -> dict:
    import json
    import pathlib
    import runpy

    path = pathlib.Path(__file__).resolve().parents[1] / "benchmarks" / f"{name}.py"
    main = runpy.run_path(str(path), run_name=f"bench_{name}")["main"]
    out = pathlib.Path(argv[argv.index("--out") + 1])
    assert main(argv) == 0
    return json.loads(out.read_text())


def test_env_throughput_quick(tmp_path):
    data = _run_benchmark("env_throughput", ["--quick", "--out", str(tmp_path / "env.json")])
    assert data["package_version"] and data["command"]
    methods = {(r["scenario"], r["method"]) for r in data["records"]}
    assert ("6v3", "raw_parallel_env") in methods and ("6v3", "vec_env_n2") in methods
    assert ("12v6", "trainer_dpomh_ppo") in methods and data["env_over_trainer"]["env_over_trainer"] > 0


def test_env_throughput_times_the_evader_memory_beside_the_plain_env(tmp_path):
    argv = ["--quick", "--evader-memory", "--trainer-steps", "0", "--out", str(tmp_path / "env.json")]
    data = _run_benchmark("env_throughput", argv)
    methods = {(r["scenario"], r["method"]) for r in data["records"]}
    assert {("6v3", "vec_env_n1_memory"), ("6v3", "vec_env_n2_memory"), ("6v3", "vec_env_n2")} <= methods
    assert set(data["evader_memory_ratio"]) == {"6v3_n1", "6v3_n2"}
    assert all(r > 0 for r in data["evader_memory_ratio"].values())


def test_trainer_throughput_quick(tmp_path):
    data = _run_benchmark("trainer_throughput", ["--quick", "--out", str(tmp_path / "trainer.json")])
    assert [r["method"] for r in data["records"]] == ["recurrent_ppo", "dpomh_ppo_gru", "dpomh_ppo_lstm", "ppo"]
    assert "dpomh_ppo_gru/recurrent_ppo" in data["ratios"] and data["package_version"]


def test_trainer_throughput_counts_every_episode():
    import pathlib
    import runpy

    path = pathlib.Path(__file__).resolve().parents[1] / "benchmarks" / "trainer_throughput.py"
    bench = runpy.run_path(str(path), run_name="bench_trainer_throughput")
    # 4 worlds of 6v3 for 64 steps with t_max 8 s: each world ends 8 episodes, 32 in all (SB3's
    # window of 100 slot-episodes held 16 of them).
    record = bench["time_method"]("ppo", "6v3", 64 * 24, 4, 64, 384, 1, 0, t_max=8.0)
    assert record["episodes"] == 32


def test_extractor_throughput_quick(tmp_path):
    data = _run_benchmark("extractor_throughput", ["--quick", "--out", str(tmp_path / "ext.json")])
    assert [r["method"] for r in data["records"]] == ["feb", "hist", "minimap", "minimap_nchw"]
    assert all(r["cpu_ms_per_1k"] > 0 and r["samples"] == 96 for r in data["records"])
    assert data["summary"]["minimap_nhwc_speedup"] > 0 and data["package_version"]


def test_extractor_throughput_rejects_an_unknown_method(tmp_path):
    with pytest.raises(SystemExit):
        _run_benchmark("extractor_throughput", ["--quick", "--methods", "feb,cnn", "--out", str(tmp_path / "x.json")])


@pytest.mark.parametrize("method", ["dpomh", "minimap"])
def test_imitation_fit_benchmark_quick(tmp_path, method):
    argv = [
        "--scenario",
        "3v1",
        "--n-envs",
        "2",
        "--steps",
        "40",
        "--epochs",
        "1",
        "--repeats",
        "1",
        "--held-out",
        "20",
    ]
    data = _run_benchmark("imitation_fit", [*argv, "--method", method, "--out", str(tmp_path / "fit.json")])
    assert data["transitions"] == 40 * 2 * 3 and data["settings"]["method"] == method
    padded, random, bucketed = (data["records"][k][0] for k in ("padded", "random", "bucketed"))
    assert bucketed["padded_fraction"] <= random["padded_fraction"] == padded["padded_fraction"]
    assert data["cpu_ratio_bucketed_over_random"] > 0 and data["cpu_ratio_skipped_over_padded"] > 0
    assert all(np.isfinite(r["held_out_bc_loss"]) for r in (padded, random, bucketed))
    assert data["package_version"]


def test_imitation_fit_benchmark_rejects_an_unknown_method(tmp_path):
    with pytest.raises(SystemExit):
        _run_benchmark("imitation_fit", ["--method", "cnn", "--out", str(tmp_path / "x.json")])


def test_imitation_capacity_benchmark_quick(tmp_path):
    argv = ["--scenario", "3v1", "--n-envs", "2", "--steps", "30", "--held-out-steps", "20", "--epochs", "2"]
    argv += ["--every", "1", "--extractors", "feb,relational"]
    data = _run_benchmark("imitation_capacity", [*argv, "--out", str(tmp_path / "cap.json")])
    assert data["transitions"] == {"heuristic": {"train": 30 * 2 * 3, "held_out": 20 * 2 * 3}}
    assert [(r["extractor"], r["epochs"]) for r in data["records"]] == [
        ("feb", 1),
        ("feb", 2),
        ("relational", 1),
        ("relational", 2),
    ]
    assert all(r["held_out_bc_loss"] > 0 for r in data["records"])


def test_imitation_capacity_benchmark_compares_teachers(tmp_path):
    argv = ["--scenario", "3v1", "--n-envs", "2", "--steps", "30", "--held-out-steps", "20", "--epochs", "1"]
    argv += ["--extractors", "feb", "--teachers", "heuristic,heuristic:group_radius=2.5"]
    data = _run_benchmark("imitation_capacity", [*argv, "--out", str(tmp_path / "cap.json")])
    assert data["teachers"] == {"heuristic": {}, "heuristic:group_radius=2.5": {"group_radius": 2.5}}
    losses = {r["teacher"]: r["held_out_bc_loss"] for r in data["records"]}
    assert set(losses) == set(data["teachers"]) and losses["heuristic"] != losses["heuristic:group_radius=2.5"]
    for bad in ("random", "heuristic:radius=1"):
        with pytest.raises(SystemExit):
            _run_benchmark("imitation_capacity", [*argv[:-1], bad, "--out", str(tmp_path / "bad.json")])


def _same_info(ours: dict, theirs: dict) -> bool:
    if ours.keys() != theirs.keys():
        return False
    for key, value in ours.items():
        if key == "terminal_observation":
            if not all(np.array_equal(value[k], theirs[key][k]) for k in value):
                return False
        elif value != theirs[key]:
            return False
    return True


def test_stacked_markov_vector_env_matches_supersuit():
    """The batched step gives SuperSuit's observations, rewards, flags and infos, through failures and resets."""
    from supersuit.vector.markov_vector_wrapper import MarkovVectorEnv

    from usvhunt_sb3.vec_env import StackedMarkovVectorEnv

    kwargs = dict(n_usvs=5, n_evaders=2, t_max=12.0, max_failures=2, failure_interval=3.0)
    fast, ref = StackedMarkovVectorEnv(USVHuntEnv(**kwargs)), MarkovVectorEnv(USVHuntEnv(**kwargs))
    obs_f, _ = fast.reset(seed=4)
    obs_r, _ = ref.reset(seed=4)
    rng = np.random.default_rng(0)
    ends = 0
    for _ in range(30):  # crosses two episode ends (auto-reset inside MarkovVectorEnv)
        for key in obs_r:
            np.testing.assert_array_equal(obs_f[key], obs_r[key])
        acts = rng.uniform(-1, 1, (5, 2)).astype(np.float32)
        obs_f, rew_f, term_f, trunc_f, info_f = fast.step(acts)
        obs_r, rew_r, term_r, trunc_r, info_r = ref.step(acts)
        for ours, theirs in ((rew_f, rew_r), (term_f, term_r), (trunc_f, trunc_r)):
            assert ours.dtype == theirs.dtype
            np.testing.assert_array_equal(ours, theirs)
        if trunc_r.any() or term_r.any():
            ends += 1
            # SuperSuit merges the reset infos ({"active": True}) over the final ones; ours keep the final.
            for ours, theirs in zip(info_f, info_r, strict=True):
                assert _same_info({**ours, "active": True}, theirs)
        else:
            assert all(_same_info(o, t) for o, t in zip(info_f, info_r, strict=True))
    assert ends == 2
    # Observations that are not the env's own latest ones take SuperSuit's path.
    other = {
        a: {k: v[i].copy() for k, v in fast.par_env.last_observation_batch[1].items()}
        for i, a in enumerate(fast.par_env.possible_agents)
    }
    stacked = fast.concat_obs(other)
    assert all(np.array_equal(stacked[k], obs_f[k]) for k in obs_f)


def test_batched_step_keeps_final_active_flags():
    """At an episode end a failed USV's last info says it was inactive (SuperSuit's merge said True)."""
    from usvhunt_sb3.vec_env import StackedMarkovVectorEnv

    venv = StackedMarkovVectorEnv(USVHuntEnv(n_usvs=4, n_evaders=2, t_max=6.0, max_failures=2, failure_interval=2.0))
    venv.reset(seed=0)
    for _ in range(6):
        *_, truncs, infos = venv.step(np.zeros((4, 2), np.float32))
    assert truncs.all()
    # Failures at t = 2 s and 4 s; the final step's infos report who was active during it.
    assert sum(not info["active"] for info in infos) == 2


def test_make_vec_env_matches_stock_supersuit_stack():
    """make_vec_env's stacking shortcuts give exactly the stock SuperSuit VecEnv's steps."""
    import supersuit as ss

    kwargs = dict(n_usvs=4, n_evaders=2, t_max=10.0, max_failures=1, failure_interval=4.0)
    ours = make_vec_env(HuntConfig(**kwargs), n_envs=3, seed=7, monitor=False)
    stock = ss.concat_vec_envs_v1(
        ss.pettingzoo_env_to_vec_env_v1(USVHuntEnv(**kwargs)), 3, num_cpus=0, base_class="stable_baselines3"
    )
    stock.venv.reset(seed=7)  # ConcatVecEnv seeds copy k with 7 + k, as make_vec_env does
    obs_o = ours.reset()
    obs_s = stock.venv.reset(seed=7)[0]
    rng = np.random.default_rng(1)
    for _ in range(25):  # two episode ends with auto-reset
        for key in obs_s:
            np.testing.assert_array_equal(obs_o[key], obs_s[key])
        # float64 half the time: both paths round the actions to the float32 action space
        acts = rng.uniform(-1, 1, (12, 2)).astype(np.float32 if rng.random() < 0.5 else np.float64)
        obs_o, rew_o, done_o, _ = ours.step(acts)
        obs_s, rew_s, done_s, _ = stock.step(acts)
        np.testing.assert_array_equal(rew_o, rew_s)
        np.testing.assert_array_equal(done_o, done_s.astype(bool))


def test_teacher_disagreement_benchmark_quick(tmp_path):
    argv = ["--scenario", "3v1", "--n-envs", "2", "--steps", "15", "--players", "heuristic,pretrained"]
    data = _run_benchmark("teacher_disagreement", [*argv, "--out", str(tmp_path / "td.json")])
    heur, model = data["records"]
    assert heur["teachers"] == ["heuristic", "heuristic:group_radius=2.5"] and heur["transitions"] == 15 * 2 * 3
    # The acting heuristic is its own teacher: labels and actions agree exactly, memory included.
    assert heur["player_sq"][0] == 0.0 and heur["player_sq"][1] == pytest.approx(heur["pair_sq"])
    assert heur["pair_sq"] > 0 and min(model["player_sq"]) > 0
    assert heur["player_speed"] == pytest.approx(heur["teacher_speed"][0]) and heur["player_cos"][0] == pytest.approx(1)
    assert 0 < model["player_speed"] <= 1 and all(-1 <= c < 1 for c in model["player_cos"])
    for bad in (["--teachers", "pretrained"], ["--players", "nowhere.zip"], ["--steps", "0"], ["--torch-threads", "0"]):
        with pytest.raises(SystemExit):
            _run_benchmark("teacher_disagreement", [*argv, *bad, "--out", str(tmp_path / "bad.json")])


def test_has_attr_and_get_images_follow_sb3s_vecenv_api():
    # SuperSuit's ConcatVecEnv has neither; SB3 (and sb3-contrib's is_masking_supported) calls has_attr.
    venv = make_vec_env("3v2", n_envs=2, seed=0, t_max=5)
    assert venv.has_attr("config") is True
    assert venv.has_attr("no_such_attribute") is False
    venv.reset()
    assert venv.get_images() == [None] * 6  # render_mode None
    venv.set_attr("render_mode", "rgb_array")
    frames = venv.get_images()
    assert len(frames) == 6 and all(isinstance(f, np.ndarray) and f.ndim == 3 for f in frames)
    assert frames[0] is frames[2] and frames[3] is frames[5]  # the slots of one world share its frame
