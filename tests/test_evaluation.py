"""Tests of usvhunt_sb3.evaluation: fixed-seed evaluation, confidence intervals, cross-size loading."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
import torch as th

from usvhunt_sb3 import evaluation as evaluation_module
from usvhunt_sb3.algos import DPOMHPPO
from usvhunt_sb3.config import HuntConfig
from usvhunt_sb3.evaluation import (
    EVAL_SEED_BASE,
    METRICS,
    REWARD_TERM_KEYS,
    VALIDATION_SEED_BASE,
    HuntEvalCallback,
    confidence_interval,
    evaluate,
    load_model,
    paired_difference,
    proportion_interval,
    resolve_checkpoint,
    samples_to_resolve,
)
from usvhunt_sb3.policies.scripted import HeuristicPolicy, RandomPolicy

RECORD_KEYS = {
    "seed",
    "is_success",
    "completion_time_s",
    "reward_per_step",
    "collisions",
    "captures",
    "failures",
    "episode_steps",
    *REWARD_TERM_KEYS,
}
STAT_KEYS = {"mean", "std", "ci95_low", "ci95_high", "ci95_half_width", "n"}


@pytest.fixture(scope="module")
def tiny_model_path(tmp_path_factory, tiny_model):
    """A DPOMH-PPO model trained for one short rollout on 6v3, saved to disk."""
    return tiny_model(tmp_path_factory.mktemp("model") / "tiny.zip")


def check_result(result: dict, episodes: int, scenario: str) -> None:
    assert result["scenario"] == scenario and result["episodes"] == episodes
    assert result["seeds"] == [EVAL_SEED_BASE + k for k in range(episodes)]
    assert result["difficulty"] == 1.0
    assert [r["seed"] for r in result["records"]] == result["seeds"]
    for record in result["records"]:
        assert set(record) == RECORD_KEYS
        assert 0 < record["completion_time_s"] <= result["t_max"]
    assert set(result["metrics"]) == set(METRICS)
    assert set(result["reward_terms"]) == set(REWARD_TERM_KEYS)
    for record in result["records"]:  # the terms say where the reward per step comes from
        assert sum(record[key] for key in REWARD_TERM_KEYS) == pytest.approx(record["reward_per_step"])
    for metric, stats in result["metrics"].items():
        assert set(stats) == STAT_KEYS and stats["n"] == episodes
        assert result[metric] == stats["mean"]
        if episodes > 1 or metric == "success_rate":  # Wilson's interval exists for one episode too
            assert stats["ci95_low"] <= stats["mean"] <= stats["ci95_high"]
        else:
            assert stats["std"] == 0.0 and math.isnan(stats["ci95_half_width"])
    assert 0.0 <= result["success_rate"] <= 1.0


@pytest.mark.parametrize("scenario", ["3v1", "6v3"])
@pytest.mark.parametrize("policy", ["heuristic", "random"])
def test_scripted_policies(scenario, policy):
    result = evaluate(policy, scenario, episodes=2, t_max=30.0)
    check_result(result, 2, scenario)
    # fixed seeds: the same episodes again
    assert evaluate(policy, scenario, episodes=2, t_max=30.0)["records"] == result["records"]


def test_callable_policies_and_config_overrides():
    cfg = HuntConfig.from_scenario("3v1", t_max=30.0)
    result = evaluate(HeuristicPolicy(cfg), cfg, seeds=[5, 6, 7], max_failures=1, failure_interval=5.0)
    assert result["seeds"] == [5, 6, 7] and result["max_failures"] == 1
    assert all(r["failures"] == 1 or r["is_success"] for r in result["records"])
    # a plain callable that sees only the actor's keys
    seen = []

    def still(obs):
        seen.append(set(obs))
        return np.zeros((len(obs["self"]), 2), dtype=np.float32)

    evaluate(still, cfg, episodes=1)
    assert seen and not any(k.startswith("global_") for k in seen[0])
    assert evaluate(RandomPolicy(seed=1), cfg, episodes=1)["episodes"] == 1
    with pytest.raises(ValueError, match="at least one episode"):
        evaluate("random", cfg, episodes=0)
    with pytest.raises(ValueError, match="difficulty"):
        evaluate("random", cfg, episodes=1, difficulty=2.0)


def test_samples_to_resolve_projects_the_seeds_a_gap_needs():
    # docs/results.md section 51's three-seed gaps: reward per step 0.0013 (sd 0.0014), time -6.1 s (sd 12.8)
    assert samples_to_resolve(0.0013, 0.0014) == 7
    assert samples_to_resolve(-6.1, 12.8) == 20
    # the projection is the first n whose Student-t half-width falls below |mean|
    n = samples_to_resolve(0.2, 0.1)
    assert n == 4 and confidence_interval([0.1, 0.2, 0.3])["ci95_half_width"] > 0.2
    assert samples_to_resolve(1.0, 0.0) == 2
    assert samples_to_resolve(0.0, 1.0) is None and samples_to_resolve(0.01, 10.0, max_n=50) is None
    for bad in ((math.nan, 1.0), (1.0, -1.0), (1.0, math.inf)):
        with pytest.raises(ValueError, match="finite"):
            samples_to_resolve(*bad)
    with pytest.raises(ValueError, match="max_n"):
        samples_to_resolve(1.0, 1.0, max_n=1)


def test_confidence_interval():
    stats = confidence_interval([1.0, 2.0, 3.0])
    assert stats["mean"] == 2.0 and stats["std"] == pytest.approx(1.0)
    assert stats["ci95_half_width"] == pytest.approx(4.303 / math.sqrt(3))
    # large samples approach the normal quantile; df 60 -> t = 2.000
    many = confidence_interval(np.tile([0.0, 1.0], 30 + 1)[:61])
    assert many["ci95_half_width"] / (many["std"] / math.sqrt(61)) == pytest.approx(2.000, abs=2e-3)
    one = confidence_interval([4.0])
    assert one["std"] == 0.0 and math.isnan(one["ci95_half_width"])
    rate = confidence_interval([0.0, 1.0], bounds=(0.0, 1.0))
    assert (rate["ci95_low"], rate["ci95_high"]) == (0.0, 1.0)
    with pytest.raises(ValueError):
        confidence_interval([])


def test_proportion_interval_is_wilson():
    none = proportion_interval([0.0] * 100)
    assert none["mean"] == 0.0 and none["ci95_low"] == 0.0
    assert none["ci95_high"] == pytest.approx(0.0370, abs=1e-4)  # not the t-interval's zero width
    assert none["ci95_half_width"] == pytest.approx(none["ci95_high"])
    some = proportion_interval([1.0] * 47 + [0.0] * 53)
    assert (some["ci95_low"], some["ci95_high"]) == (pytest.approx(0.3751, abs=1e-4), pytest.approx(0.5671, abs=1e-4))
    assert some["ci95_half_width"] == pytest.approx(0.5671 - 0.47, abs=1e-4)
    assert proportion_interval([1.0])["ci95_low"] == pytest.approx(0.2065, abs=1e-4)
    assert proportion_interval([1.0] * 5)["ci95_high"] == 1.0
    with pytest.raises(ValueError, match="0/1 outcomes"):
        proportion_interval([0.5])
    with pytest.raises(ValueError, match="at least one"):
        proportion_interval([])


def test_paired_difference_removes_the_shared_variance():
    base = [{"seed": s, "is_success": s % 2, "collisions": s} for s in range(10)]
    other = [{"seed": s, "is_success": 1, "collisions": s + 1} for s in range(10)]
    wins = paired_difference(base, other)
    assert wins["mean"] == pytest.approx(0.5) and wins["n"] == 10
    shift = paired_difference(base, other, "collisions")
    # Every world adds the same +1: the paired interval has zero width, the unpaired ones do not.
    assert shift["mean"] == pytest.approx(1.0) and shift["ci95_half_width"] == pytest.approx(0.0)
    assert confidence_interval([r["collisions"] for r in base])["ci95_half_width"] > 1.0
    with pytest.raises(ValueError, match="same seeds"):
        paired_difference(base, other[::-1])
    with pytest.raises(ValueError, match="no 'captures'"):
        paired_difference(base, other, "captures")


def test_trained_model_and_cross_size_loading(tiny_model_path):
    model = DPOMHPPO.load(tiny_model_path)
    result = evaluate(model, "6v3", episodes=2, t_max=20.0)
    check_result(result, 2, "6v3")
    assert result["records"] == evaluate(model, "6v3", episodes=2, t_max=20.0)["records"]  # deterministic
    # the 6v3 model cannot act on 12v6 as loaded ...
    with pytest.raises(ValueError, match="load_model"):
        evaluate(model, "12v6", episodes=1, t_max=10.0)
    # ... but load_model rebuilds it for the new set capacities, with the same weights
    big = load_model(tiny_model_path, "12v6")
    assert big.observation_space["friends"].shape == (11, 8)
    for (name, a), b in zip(model.policy.state_dict().items(), big.policy.state_dict().values(), strict=True):
        assert th.equal(a, b), name
    check_result(evaluate(big, "12v6", episodes=1, t_max=10.0), 1, "12v6")
    # a checkpoint path works directly, and without the .zip suffix
    by_path = evaluate(str(tiny_model_path.with_suffix("")), "12v6", episodes=1, t_max=10.0)
    assert by_path["policy"].endswith("tiny")


def test_missing_checkpoint(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"checkpoint not found: .*nothing\.zip.*model\.save"):
        load_model(tmp_path / "nothing.zip", "12v6")
    with pytest.raises(FileNotFoundError, match="checkpoint not found"):
        evaluate(str(tmp_path / "nothing.zip"), "6v3", episodes=1)
    with pytest.raises(FileNotFoundError, match="checkpoint not found"):
        resolve_checkpoint(tmp_path)  # a directory without model.zip


def test_the_result_says_how_failures_were_drawn():
    drawn = evaluate("heuristic", "6v3", episodes=1, t_max=10.0, max_failures=2, failures_uniform=True)
    assert drawn["max_failures"] == 2 and drawn["failures_uniform"] is True
    assert evaluate("heuristic", "6v3", episodes=1, t_max=10.0)["failures_uniform"] is False


def test_evaluation_during_training_validates_on_its_own_seeds(monkeypatch):
    """best_model.zip is chosen on a validation block, not on the test seeds that score it."""
    played: list[list[int]] = []

    def fake_evaluate(model, config, seeds=None, **kwargs):
        played.append(list(seeds))
        return {"success_rate": 0.5, "completion_time_s": 10.0, "reward_per_step": 0.0, "collisions_per_episode": 0}

    monkeypatch.setattr(evaluation_module, "evaluate", fake_evaluate)
    callback = HuntEvalCallback(HuntConfig.from_scenario("6v3"), eval_freq=10, episodes=3)
    logged: dict[str, float] = {}
    model = SimpleNamespace(
        get_env=lambda: None, logger=SimpleNamespace(record=logged.__setitem__), num_timesteps=10, save=print
    )
    callback.init_callback(model)
    callback.run_evaluation()
    assert played == [[VALIDATION_SEED_BASE + k for k in range(3)]] and logged["eval/success_rate"] == 0.5
    assert not set(played[0]) & set(range(EVAL_SEED_BASE, EVAL_SEED_BASE + 10**6))
    state = callback.state_dict()
    assert state["seed_base"] == VALIDATION_SEED_BASE

    # A run saved before the validation block kept its best score on the test seeds: a resumed
    # run goes on comparing there; one with no score yet takes the validation block.
    legacy = HuntEvalCallback(HuntConfig.from_scenario("6v3"), eval_freq=10)
    legacy.load_state_dict({"best_score": [0.4, -12.0, 0.0], "last_eval_step": 20})
    assert legacy.seed_base == EVAL_SEED_BASE and legacy.best_score == (0.4, -12.0, 0.0)
    fresh = HuntEvalCallback(HuntConfig.from_scenario("6v3"), eval_freq=10, seed_base=7)
    fresh.load_state_dict({"best_score": None, "last_eval_step": 0})
    assert fresh.seed_base == 7
    fresh.load_state_dict(state)
    assert fresh.seed_base == VALIDATION_SEED_BASE
    with pytest.raises(ValueError, match="seed_base=-1 must be >= 0"):
        HuntEvalCallback(HuntConfig.from_scenario("6v3"), eval_freq=10, seed_base=-1)


def test_a_random_actor_record_depends_on_its_seed_alone():
    """Each episode restarts the random actor's generator: a record is that of its seed, whatever
    was played before it (paired comparisons and re-runs of a subset rely on it)."""
    kw = dict(t_max=30.0)
    alone = evaluate("random", "6v3", seeds=[10001], **kw)["records"][0]
    after = evaluate("random", "6v3", seeds=[10000, 10001], **kw)["records"][1]
    assert alone == after
    policy = RandomPolicy(0)
    first = policy({"self": np.zeros((3, 4))})
    policy.seed(0)
    assert np.array_equal(policy({"self": np.zeros((3, 4))}), first)


@pytest.mark.parametrize("rule", ["guard", "handover"])
def test_a_random_actor_under_a_rule_is_seeded_per_episode_too(rule):
    from usvhunt_sb3.config import HuntConfig
    from usvhunt_sb3.policies.guard import add_separation_guard
    from usvhunt_sb3.policies.handover import add_hunt_handover

    config = HuntConfig.from_scenario("3v1", t_max=20.0)

    def player():
        if rule == "guard":
            return add_separation_guard(RandomPolicy(0), config, 150.0)
        return add_hunt_handover(RandomPolicy(0), config, 2)

    alone = evaluate(player(), config, seeds=[10002])["records"][0]
    after = evaluate(player(), config, seeds=[10000, 10001, 10002])["records"][2]
    assert alone == after


def test_a_sampling_model_is_seeded_per_episode_and_leaves_torch_rng_alone(tiny_model_path):
    kw = dict(deterministic=False, t_max=20.0)
    th.manual_seed(123)
    before = th.random.get_rng_state()
    alone = evaluate(str(tiny_model_path), "6v3", seeds=[10001], **kw)["records"][0]
    assert th.equal(th.random.get_rng_state(), before)  # a training run's stream goes on untouched
    after = evaluate(str(tiny_model_path), "6v3", seeds=[10000, 10001], **kw)["records"][1]
    assert alone == after


def test_a_grid_encoder_in_a_world_of_other_ranges_is_warned_about(tmp_path, tiny_model_path):
    import warnings

    from usvhunt_sb3.extractors import HistogramExtractor
    from usvhunt_sb3.vec_env import make_vec_env

    venv = make_vec_env("3v1", n_envs=1, seed=0)
    hist = DPOMHPPO(
        env=venv,
        n_steps=8,
        batch_size=24,
        device="cpu",
        policy_kwargs={
            "lstm_hidden_size": 8,
            "pre_rnn_arch": [16],
            "features_extractor_class": HistogramExtractor,
            "features_extractor_kwargs": {"n_range": 4, "n_azimuth": 4, "range_cell": 100.0, "conv_channels": ()},
        },
    )
    hist.save(tmp_path / "hist.zip")
    with pytest.warns(
        UserWarning, match=r"\['evaders'\] with its training world's ranges \(evaders: 400 m, the world's 600 m"
    ):
        load_model(tmp_path / "hist.zip", "3v1", d_obs=600.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        load_model(tmp_path / "hist.zip", "3v1")  # its own ranges
        load_model(tiny_model_path, "3v1", d_obs=600.0)  # the FEB reads the scaled rows as they are


def test_load_model_names_a_zip_that_is_no_dpomh_model(tmp_path):
    import zipfile

    from stable_baselines3 import PPO

    from usvhunt_sb3.vec_env import make_vec_env

    PPO("MultiInputPolicy", make_vec_env("3v1", n_envs=1, seed=0), n_steps=8, batch_size=8).save(tmp_path / "ppo.zip")
    with pytest.raises(ValueError, match=r"ppo.zip' holds a MultiInputActorCriticPolicy model, not a recurrent one"):
        load_model(tmp_path / "ppo.zip", "3v1")
    # A recurrent model DPOMHPPO loads, though not on DPOMHPolicy: still accepted.
    lstm = DPOMHPPO("MultiInputLstmPolicy", make_vec_env("3v1", n_envs=1, seed=0), n_steps=8, batch_size=12)
    lstm.save(tmp_path / "lstm.zip")
    assert load_model(tmp_path / "lstm.zip", "3v1").policy.__class__ is lstm.policy.__class__
    with zipfile.ZipFile(tmp_path / "folder.zip", "w") as z:  # e.g. a zipped run folder
        z.writestr("hello.txt", "hi")
    with pytest.raises(ValueError, match=r"folder.zip' is not a model saved by model.save\(\)"):
        load_model(tmp_path / "folder.zip", "3v1")
    with zipfile.ZipFile(tmp_path / "baddata.zip", "w") as z:
        z.writestr("data", "{not json")
    with pytest.raises(ValueError, match=r"baddata.zip' is not a model saved by model.save\(\)"):
        load_model(tmp_path / "baddata.zip", "3v1")
