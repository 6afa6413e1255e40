"""Tests of the hyperparameter loader (usvhunt_sb3.zoo) and the training entry points (usvhunt_sb3.train)."""

from __future__ import annotations

import json
import textwrap
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch as th
import yaml
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.torch_layers import CombinedExtractor
from torch import nn

from usvhunt_sb3.config import HuntConfig
from usvhunt_sb3.evaluation import VALIDATION_SEED_BASE
from usvhunt_sb3.extractors import FEBExtractor
from usvhunt_sb3.train import (
    ALGOS,
    AlgoSpec,
    TrainingInterrupted,
    find_last_checkpoint,
    main,
    resolve_hyperparams,
    run_dir_for,
    train,
)
from usvhunt_sb3.vec_env import make_vec_env
from usvhunt_sb3.zoo import (
    CONF_DIR,
    HYPERPARAM_KEYS,
    algo_kwargs,
    load_hyperparams,
    merge_hyperparams,
    parse_overrides,
    resolve_name,
)

# Tiny networks and rollouts: 1 world of 6 USVs, 16 steps -> 96 timesteps per rollout.
TINY = {
    "n_envs": 1,
    "n_steps": 16,
    "batch_size": 48,
    "n_epochs": 2,
    "policy_kwargs": {"lstm_hidden_size": 16, "pre_rnn_arch": [32], "features_extractor_kwargs": {"embed_dim": 8}},
}
SHORT = {"t_max": 30.0}


def write(tmp_path: Path, text: str, name: str = "conf.yml") -> Path:
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return path


BASE = """
default:
  n_timesteps: 1000
  n_envs: 2
  n_steps: 32
  batch_size: 64
  gamma: 0.99
  policy_kwargs:
    lstm_hidden_size: 32
    activation_fn: torch.nn.ReLU
  env_kwargs:
    t_max: 100
usv_hunt-6v3:
  n_timesteps: !!float 5e3
  policy_kwargs:
    lstm_hidden_size: 16
"""


# ---------------------------------------------------------------------------------- YAML loading
def test_default_merged_with_env_section(tmp_path):
    hp = load_hyperparams(write(tmp_path, BASE), "usv_hunt-6v3")
    assert hp["n_timesteps"] == 5000 and isinstance(hp["n_timesteps"], int)
    assert hp["n_envs"] == 2 and hp["gamma"] == 0.99
    # mapping-valued keys merge one level deep
    assert hp["policy_kwargs"] == {"lstm_hidden_size": 16, "activation_fn": "torch.nn.ReLU"}
    assert hp["env_kwargs"] == {"t_max": 100}
    # the short scenario name works too
    assert load_hyperparams(write(tmp_path, BASE), "6v3") == hp


@pytest.mark.parametrize("env_id", ["usv_hunt-8v4", "usv_hunt-7v2", "30v15"])
def test_any_scenario_falls_back_to_default(tmp_path, env_id):
    hp = load_hyperparams(write(tmp_path, BASE), env_id)
    assert hp["n_timesteps"] == 1000 and hp["policy_kwargs"]["lstm_hidden_size"] == 32


@pytest.mark.parametrize("scenario", [f"{2 * k}v{k}" for k in range(3, 13)] + ["36v18", "48v24"])
def test_bundled_config_is_valid_for_paper_scenarios(scenario):
    hp = load_hyperparams(None, f"usv_hunt-{scenario}")
    assert hp["policy"] == "DPOMHPolicy" and hp["curriculum"]["schedule"] == "linear"
    kwargs = algo_kwargs(hp)
    assert kwargs["policy_kwargs"]["activation_fn"] is nn.ReLU
    assert kwargs["policy_kwargs"]["features_extractor_class"] is FEBExtractor
    assert callable(kwargs["learning_rate"]) and kwargs["learning_rate"](1.0) == pytest.approx(3e-4)
    assert kwargs["learning_rate"](0.5) == pytest.approx(1.5e-4)
    assert not {"n_timesteps", "n_envs", "env_kwargs", "curriculum"} & set(kwargs)


def test_unknown_keys_are_rejected_with_the_valid_ones(tmp_path):
    path = write(tmp_path, BASE + "  normalize: true\n")
    with pytest.raises(ValueError, match="unknown hyperparameter.*normalize") as err:
        load_hyperparams(path, "6v3")
    assert "n_steps" in str(err.value) and "curriculum" in str(err.value)
    with pytest.raises(ValueError, match="neither 'default' nor an env id"):
        load_hyperparams(write(tmp_path, BASE + "CartPole-v1: {}\n"), "6v3")
    with pytest.raises(ValueError, match="unknown key.*not_a_kwarg.*valid keys"):
        load_hyperparams(write(tmp_path, BASE), "6v3", overrides={"policy_kwargs": {"not_a_kwarg": 1}})
    with pytest.raises(ValueError, match="unknown HuntConfig field"):
        load_hyperparams(write(tmp_path, BASE), "6v3", overrides={"env_kwargs": {"bogus": 1}})
    with pytest.raises(ValueError, match="curriculum: unknown key"):
        load_hyperparams(write(tmp_path, BASE), "6v3", overrides={"curriculum": {"speed": 2}})


@pytest.mark.parametrize(
    ("key", "value", "message"),
    [
        ("n_steps", -16, r"n_steps=-16 is out of range"),
        ("n_steps", 0, r"n_steps=0 is out of range"),
        ("n_envs", 2.5, r"n_envs=2.5 is out of range"),
        ("n_epochs", 0, r"n_epochs=0"),
        ("n_timesteps", "many", r"n_timesteps must be an integer"),
        ("batch_size", 1, r"batch_size=1 is out of range: must be an integer >= 2"),
        ("batch_size", 100, r"batch_size=100 must divide the rollout size .* = 384"),
        ("learning_rate", 0.0, r"learning_rate=0.0 is invalid: allowed a number > 0 or 'lin_"),
        ("learning_rate", -1e-3, r"learning_rate"),
        ("learning_rate", "lin_-3e-4", r"learning_rate"),
        ("learning_rate", "cosine", r"learning_rate"),
        ("clip_range", 0, r"clip_range"),
        ("gamma", 0.0, r"gamma=0.0 is out of range: allowed \(0, 1\]"),
        ("gamma", 1.5, r"gamma=1.5 is out of range"),
        ("gae_lambda", 1.2, r"gae_lambda=1.2 is out of range: allowed \[0, 1\]"),
        ("ent_coef", -0.1, r"ent_coef"),
        ("vf_coef", -1, r"vf_coef"),
        ("max_grad_norm", 0, r"max_grad_norm=0 is out of range"),
        ("target_kl", -0.1, r"target_kl"),
        ("normalize_advantage", "yes", r"normalize_advantage"),
        ("policy", "NoSuchPolicy", r"policy='NoSuchPolicy' is unknown"),
        ("policy_kwargs", "dict(net_arch=[64])", r"policy_kwargs must be a mapping \(rl-zoo3"),
        ("env_kwargs", {"t_max": -5}, r"env_kwargs: t_max=-5"),
        ("env_kwargs", {"n_usvs": 12}, r"env_kwargs n_usvs: set it with the env id"),
        ("curriculum", {"schedule": "cosine"}, r"curriculum: unknown schedule"),
        ("teacher_model", "no/such/model.zip", r"teacher_model='no/such/model.zip' is invalid: allowed null"),
        ("teacher_model", 3, r"teacher_model=3 is invalid"),
        ("teacher_guard", 0, r"teacher_guard=0 is out of range: allowed \(0, inf\)"),
        ("teacher_guard", "far", r"teacher_guard must be a number"),
        ("teacher_handover", 0, r"teacher_handover=0 is out of range: allowed integers >= 1"),
        ("teacher_handover", 11, r"teacher_handover needs teacher_model"),
        ("action_guard", {"separation": -1}, r"action_guard.separation=-1.0 is out of range: allowed \(0, inf\)"),
        ("action_guard", 150, r"action_guard must be a mapping"),
    ],
)
def test_bad_values_name_the_field(tmp_path, key, value, message):
    with pytest.raises(ValueError, match=message):
        load_hyperparams(write(tmp_path, BASE), "6v3", overrides={key: value})


def test_numbers_as_strings_and_lin_schedules(tmp_path):
    hp = load_hyperparams(write(tmp_path, BASE), "6v3", overrides={"n_timesteps": "1e6", "learning_rate": "lin_1e-3"})
    assert hp["n_timesteps"] == 1_000_000
    assert algo_kwargs(hp)["learning_rate"](0.25) == pytest.approx(2.5e-4)


def test_malformed_yaml_names_file_and_line(tmp_path):
    path = write(tmp_path, "default:\n  n_steps: 16\n  policy_kwargs: {a: [1, 2}\n", name="broken.yml")
    with pytest.raises(ValueError, match=r"malformed YAML in broken\.yml at line 3"):
        load_hyperparams(path, "6v3")
    with pytest.raises(ValueError, match="top level must map env ids"):
        load_hyperparams(write(tmp_path, "- 1\n- 2\n"), "6v3")
    with pytest.raises(FileNotFoundError, match="does not exist"):
        load_hyperparams(tmp_path / "missing.yml", "6v3")
    with pytest.raises(ValueError, match=r"empty\.yml is empty: expected a 'default:' section"):
        load_hyperparams(write(tmp_path, "# nothing yet\n", name="empty.yml"), "6v3")
    other = write(tmp_path, "usv_hunt-24v12:\n  n_steps: 16\n", name="other.yml")
    with pytest.raises(ValueError, match=r"no 'default' section and none for 'usv_hunt-6v3'.*\['usv_hunt-24v12'\]"):
        load_hyperparams(other, "6v3")
    assert load_hyperparams(other, "24v12")["n_steps"] == 16


def test_yaml_is_never_executed(tmp_path):
    path = write(tmp_path, "default: !!python/object/apply:os.system ['echo pwned']\n")
    with pytest.raises(ValueError, match="malformed YAML"):
        load_hyperparams(path, "6v3")


def test_dotted_names_resolve_from_the_allow_list_only(tmp_path):
    assert resolve_name("torch.nn.ReLU") is nn.ReLU
    assert resolve_name("nn.Tanh") is nn.Tanh
    assert resolve_name("usvhunt_sb3.extractors.FEBExtractor") is FEBExtractor
    assert resolve_name("stable_baselines3.common.torch_layers.CombinedExtractor") is CombinedExtractor
    assert resolve_name("torch.optim.Adam") is th.optim.Adam
    for bad in ("os.system", "builtins.eval", "subprocess.run", "torch.load", "torch.nnx.Foo", "sys.modules"):
        with pytest.raises(ValueError, match="not importable from the allowed modules"):
            resolve_name(bad)
    with pytest.raises(ValueError, match="private"):
        resolve_name("usvhunt_sb3.zoo._read_yaml")
    with pytest.raises(ValueError, match="is not a dotted name"):
        resolve_name("__import__('os').system")
    with pytest.raises(ValueError, match="does not exist"):
        resolve_name("torch.nn.NoSuchLayer")
    # through a file: rejected at load time, naming policy_kwargs
    path = write(tmp_path, BASE)
    with pytest.raises(ValueError, match="policy_kwargs: 'os.system' is not importable"):
        load_hyperparams(path, "6v3", overrides={"policy_kwargs": {"activation_fn": "os.system"}})
    with pytest.raises(ValueError, match="must name a class"):
        load_hyperparams(path, "6v3", overrides={"policy_kwargs": {"features_extractor_class": "torch.nn.init"}})


def test_parse_overrides_and_merge():
    out = parse_overrides(["n_steps=64", "learning_rate=lin_1e-3", "policy_kwargs.pre_rnn_arch=[64, 64]", "gamma=0.9"])
    assert out == {
        "n_steps": 64,
        "learning_rate": "lin_1e-3",
        "policy_kwargs": {"pre_rnn_arch": [64, 64]},
        "gamma": 0.9,
    }
    with pytest.raises(ValueError, match="key=value"):
        parse_overrides(["n_steps"])
    base = {
        "policy_kwargs": {
            "features_extractor_class": "usvhunt_sb3.extractors.FEBExtractor",
            "features_extractor_kwargs": {"embed_dim": 8},
            "rnn_type": "gru",
        }
    }
    # a new extractor class without kwargs of its own does not inherit the FEB's
    swapped = merge_hyperparams(base, {"policy_kwargs": {"features_extractor_class": CombinedExtractor}})
    assert "features_extractor_kwargs" not in swapped["policy_kwargs"] and swapped["policy_kwargs"]["rnn_type"] == "gru"
    same = merge_hyperparams(base, {"policy_kwargs": {"features_extractor_class": FEBExtractor}})
    assert same["policy_kwargs"]["features_extractor_kwargs"] == {"embed_dim": 8}
    # kwargs for the same class merge over the old ones; a new class's kwargs replace them
    more = merge_hyperparams(base, {"policy_kwargs": {"features_extractor_kwargs": {"dropout": 0.1}}})
    assert more["policy_kwargs"]["features_extractor_kwargs"] == {"embed_dim": 8, "dropout": 0.1}
    other = {"features_extractor_class": CombinedExtractor, "features_extractor_kwargs": {"cnn_output_dim": 4}}
    assert merge_hyperparams(base, {"policy_kwargs": other})["policy_kwargs"]["features_extractor_kwargs"] == {
        "cnn_output_dim": 4
    }
    assert base["policy_kwargs"]["features_extractor_kwargs"] == {"embed_dim": 8}  # inputs untouched
    assert set(HYPERPARAM_KEYS) >= {"n_timesteps", "policy", "n_envs", "policy_kwargs", "env_kwargs", "curriculum"}


def test_registry_layers_policy_kwargs(monkeypatch):
    il = resolve_hyperparams("il", "6v3")
    assert il["policy_kwargs"]["centralised_critic"] is False
    assert resolve_hyperparams("dpomh", "6v3")["policy_kwargs"]["centralised_critic"] is True
    monkeypatch.setitem(
        ALGOS, "combined", AlgoSpec(ALGOS["dpomh"].cls, {"features_extractor_class": CombinedExtractor})
    )
    hp = resolve_hyperparams("combined", "6v3", policy_kwargs={"lstm_hidden_size": 8})
    pk = hp["policy_kwargs"]
    assert pk["features_extractor_class"] == "stable_baselines3.common.torch_layers.CombinedExtractor"
    assert "features_extractor_kwargs" not in pk and pk["lstm_hidden_size"] == 8
    assert algo_kwargs(hp)["policy_kwargs"]["features_extractor_class"] is CombinedExtractor
    with pytest.raises(ValueError, match="unknown algo 'ppo2'"):
        resolve_hyperparams("ppo2", "6v3")
    assert (CONF_DIR / "dpomh.yml").is_file()


@pytest.mark.parametrize(
    ("algo", "expected"),
    [
        ("dpomh_nocmp", {"embed_dim": 32, "use_max": False}),
        ("dpomh_nocap", {"embed_dim": 32, "use_mean": False}),
        ("dpomh_dropout", {"embed_dim": 32, "dropout": 0.1}),
        ("dpomh_half", {"embed_dim": 16}),
        ("dpomh_double", {"embed_dim": 64}),
    ],
)
def test_ablation_variants_change_one_thing_of_dpomh(algo, expected):
    """Table 4's variants: dpomh.yml's settings with one FEB setting changed, and they build."""
    hp = resolve_hyperparams(algo, "3v1", n_timesteps=64, hyperparams={"n_envs": 1, "n_steps": 16, "batch_size": 16})
    base = resolve_hyperparams(
        "dpomh", "3v1", n_timesteps=64, hyperparams={"n_envs": 1, "n_steps": 16, "batch_size": 16}
    )
    assert hp["policy_kwargs"]["features_extractor_kwargs"] == expected
    assert {k: v for k, v in hp["policy_kwargs"].items() if k != "features_extractor_kwargs"} == {
        k: v for k, v in base["policy_kwargs"].items() if k != "features_extractor_kwargs"
    }
    assert {k: v for k, v in hp.items() if k != "policy_kwargs"} == {
        k: v for k, v in base.items() if k != "policy_kwargs"
    }
    model = ALGOS[algo].cls(env=make_vec_env(HuntConfig.from_scenario("3v1"), n_envs=1, seed=0), **algo_kwargs(hp))
    feb = model.policy.pi_features_extractor.extractor  # the actor's FEB
    width = expected["embed_dim"] * (2 - ("use_max" in expected) - ("use_mean" in expected))
    assert all(
        feb.layout[f"{k}.{p}"].stop - feb.layout[f"{k}.{p}"].start == expected["embed_dim"]
        for k in feb.set_keys
        for p in ("max", "mean")
        if f"{k}.{p}" in feb.layout
    )
    assert sum(
        feb.layout[f"{k}.{p}"].stop - feb.layout[f"{k}.{p}"].start
        for k in feb.set_keys
        for p in ("max", "mean")
        if f"{k}.{p}" in feb.layout
    ) == width * len(feb.set_keys)
    assert all(e.dropout.p == expected.get("dropout", 0.0) for e in feb.set_embeddings)


# ---------------------------------------------------------------------------------- training
class StartRecorder(BaseCallback):
    """Records the step counter at training start; optionally raises KeyboardInterrupt at a step."""

    def __init__(self, interrupt_at: int | None = None) -> None:
        super().__init__()
        self.interrupt_at = interrupt_at
        self.start_steps: int | None = None

    def _on_training_start(self) -> None:
        self.start_steps = self.model.num_timesteps

    def _on_step(self) -> bool:
        if self.interrupt_at is not None and self.num_timesteps >= self.interrupt_at:
            raise KeyboardInterrupt
        return True


def tb_tags(run_dir: Path) -> set[str]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    tags: set[str] = set()
    for events in (run_dir / "tb").rglob("events.out.tfevents.*"):
        acc = EventAccumulator(str(events))
        acc.Reload()
        tags |= set(acc.Tags()["scalars"])
    return tags


def test_train_then_resume_continues_the_step_counter(tmp_path):
    common = dict(log_folder=tmp_path, env_kwargs=SHORT, hyperparams=TINY, save_freq=96, verbose=0)
    model, run_dir = train("dpomh", "usv_hunt-6v3", n_timesteps=200, eval_freq=150, eval_episodes=1, **common)
    assert run_dir == run_dir_for(tmp_path, "dpomh", "6v3", 0) == tmp_path / "dpomh" / "usv_hunt-6v3_0"
    first = model.num_timesteps
    assert first == 288  # three rollouts of 96
    for name in ("model.zip", "best_model.zip", "config.yml"):
        assert (run_dir / name).is_file(), name
    assert model.policy.centralised_critic is True
    tags = tb_tags(run_dir)
    assert {"eval/success_rate", "eval/completion_time_s", "eval/reward_per_step", "hunt/difficulty"} <= tags
    zip_path, state = find_last_checkpoint(run_dir)
    assert zip_path.name == "rl_model_288_steps.zip" and state["num_timesteps"] == 288
    assert state["curriculum"]["schedule"] == "linear" and state["evaluation"]["best_score"] is not None
    assert state["evaluation"]["seed_base"] == VALIDATION_SEED_BASE  # not the test seeds 10000+
    first_wall = state["ppo_wall_s"]
    assert first_wall > 0.0
    config = (run_dir / "config.yml").read_text()
    assert "hunt_config:" in config and "t_max: 30.0" in config

    with pytest.raises(FileExistsError, match="--resume"):
        train("dpomh", "usv_hunt-6v3", n_timesteps=200, **common)
    with pytest.raises(ValueError, match=r"\['n_steps'\] differ"):
        train("dpomh", "usv_hunt-6v3", resume=True, **{**common, "hyperparams": {**TINY, "n_steps": 8}})
    with pytest.raises(ValueError, match="eval_seed_base=5: this run's best model was scored on seeds from 500000000"):
        train("dpomh", "usv_hunt-6v3", resume=True, eval_freq=150, eval_seed_base=5, **common)

    recorder = StartRecorder()
    model, _ = train("dpomh", "usv_hunt-6v3", n_timesteps=380, resume=True, callback=recorder, **common)
    assert recorder.start_steps == first  # did not restart from 0
    assert model.num_timesteps == 384 > first
    steps = sorted(int(p.stem.split("_")[2]) for p in (run_dir / "checkpoints").glob("*.zip"))
    assert steps[-1] == 384 and len(steps) <= 3
    # the PPO wall-clock adds up over the sessions of the run
    assert find_last_checkpoint(run_dir)[1]["ppo_wall_s"] > first_wall
    # one TensorBoard run, continued
    assert [p.name for p in (run_dir / "tb").iterdir()] == ["dpomh_1"]


def test_ctrl_c_saves_a_checkpoint_and_resume_finishes(tmp_path):
    common = dict(log_folder=tmp_path, env_kwargs=SHORT, hyperparams=TINY, save_freq=0, verbose=0)
    with pytest.raises(TrainingInterrupted) as stop:
        train("il", "6v3", n_timesteps=250, callback=StartRecorder(interrupt_at=120), **common)
    assert isinstance(stop.value, KeyboardInterrupt)
    # interrupted in the second rollout: saved at the first update's count (96), the weights of it
    assert stop.value.checkpoint.is_file() and stop.value.num_timesteps == 96
    assert not (stop.value.run_dir / "model.zip").exists()
    state = json.loads(stop.value.checkpoint.with_suffix(".json").read_text())
    assert state["num_timesteps"] == stop.value.num_timesteps

    recorder = StartRecorder()
    model, run_dir = train("il", "6v3", n_timesteps=250, resume=True, callback=recorder, **common)
    assert recorder.start_steps == stop.value.num_timesteps
    assert model.num_timesteps >= 250 and (run_dir / "model.zip").is_file()
    assert model.policy.centralised_critic is False


def test_a_rerun_of_a_shorter_budget_saves_the_model_it_returns(tmp_path):
    # 96 steps, then a longer run interrupted at 192, then the 96-step command again: the model it
    # returns (the 192-step checkpoint) is the model.zip that callers evaluate.
    common = dict(log_folder=tmp_path, env_kwargs=SHORT, hyperparams=TINY, save_freq=96, verbose=0)
    _, run_dir = train("il", "6v3", n_timesteps=96, **common)
    with pytest.raises(TrainingInterrupted):
        train("il", "6v3", n_timesteps=400, resume=True, callback=StartRecorder(interrupt_at=200), **common)
    model, _ = train("il", "6v3", n_timesteps=96, resume=True, **common)
    assert model.num_timesteps == 192
    assert json.loads(zipfile.ZipFile(run_dir / "model.zip").read("data"))["num_timesteps"] == 192


class StopAt(BaseCallback):
    """Stops training (returns False) once the step counter reaches ``at``."""

    def __init__(self, at: int) -> None:
        super().__init__()
        self.at = at

    def _on_step(self) -> bool:
        return self.num_timesteps < self.at


def test_a_callback_that_stops_a_rollout_checkpoints_the_last_update(tmp_path):
    common = dict(log_folder=tmp_path, env_kwargs=SHORT, hyperparams=TINY, save_freq=0, verbose=0)
    model, run_dir = train("il", "6v3", n_timesteps=250, callback=StopAt(120), **common)
    zip_path, state = find_last_checkpoint(run_dir)
    # stopped in the second rollout: its transitions were never trained on
    assert state["num_timesteps"] == 96 == model.num_timesteps and zip_path.name == "rl_model_96_steps.zip"


class WeightsAtStart(BaseCallback):
    """Copies the policy's tensors when training starts."""

    def _on_training_start(self) -> None:
        self.weights = {k: v.detach().clone() for k, v in self.model.policy.state_dict().items()}

    def _on_step(self) -> bool:
        return True


def test_init_from_starts_a_new_run_from_saved_weights(tmp_path):
    common = dict(env_kwargs=SHORT, hyperparams=TINY, verbose=0)
    source, source_dir = train("dpomh", "6v3", n_timesteps=96, log_folder=tmp_path / "a", **common)
    source.save(tmp_path / "source.zip")
    expected = source.policy.state_dict()
    # Fine-tuning with failures on, from the saved model (a pretrain section would be skipped).
    start = WeightsAtStart()
    hp = {**TINY, "pretrain": {"steps": 4, "dagger_rounds": 0, "epochs": 1}}
    model, run_dir = train(
        "dpomh", "6v3", n_timesteps=96, log_folder=tmp_path / "b", callback=start, init_from=tmp_path / "source.zip",
        env_kwargs={**SHORT, "max_failures": 2}, hyperparams=hp, verbose=0,
    )  # fmt: skip
    assert set(start.weights) == set(expected)
    assert all(th.equal(start.weights[k], expected[k]) for k in expected)
    assert not (run_dir / "pretrained.zip").exists() and model.num_timesteps == 96
    record = yaml.safe_load((run_dir / "config.yml").read_text())
    assert record["init_from"] == str(tmp_path / "source.zip") and record["hunt_config"]["max_failures"] == 2

    # Stopped before its first checkpoint, --resume starts again from the recorded weights.
    def no_checkpoint() -> None:
        for stale in [*(run_dir / "checkpoints").glob("*"), run_dir / "model.zip"]:
            stale.unlink()

    no_checkpoint()
    again = WeightsAtStart()
    train("dpomh", "6v3", n_timesteps=96, log_folder=tmp_path / "b", callback=again, resume=True,
          env_kwargs={**SHORT, "max_failures": 2}, hyperparams=hp, verbose=0)  # fmt: skip
    assert all(th.equal(again.weights[k], expected[k]) for k in expected)
    # A resume from a checkpoint keeps the record of where the weights started.
    train("dpomh", "6v3", n_timesteps=192, log_folder=tmp_path / "b", resume=True,
          env_kwargs={**SHORT, "max_failures": 2}, hyperparams=hp, verbose=0)  # fmt: skip
    assert yaml.safe_load((run_dir / "config.yml").read_text())["init_from"] == str(tmp_path / "source.zip")
    no_checkpoint()
    with pytest.raises(ValueError, match="started from --init-from"):
        train("dpomh", "6v3", n_timesteps=96, log_folder=tmp_path / "b", resume=True, init_from=source_dir,
              env_kwargs={**SHORT, "max_failures": 2}, hyperparams=hp, verbose=0)  # fmt: skip

    wider = {**TINY, "policy_kwargs": {**TINY["policy_kwargs"], "lstm_hidden_size": 24}}
    with pytest.raises(ValueError, match="init_from: the network of .* does not fit"):
        train("dpomh", "6v3", n_timesteps=96, log_folder=tmp_path / "c", init_from=tmp_path / "source.zip",
              env_kwargs=SHORT, hyperparams=wider, verbose=0)  # fmt: skip
    with pytest.raises(FileNotFoundError, match="checkpoint not found"):
        train("dpomh", "6v3", n_timesteps=96, log_folder=tmp_path / "d", init_from=tmp_path / "nope.zip", **common)
    # The refused run wrote nothing: the corrected command starts the run (not "already holds a run").
    assert not (tmp_path / "c" / "dpomh" / "usv_hunt-6v3_0").exists()
    train("dpomh", "6v3", n_timesteps=96, log_folder=tmp_path / "c", init_from=tmp_path / "source.zip", **common)


@pytest.mark.parametrize(
    "policy_kwargs, match",
    [
        ({"lstm_hidden_size": 0}, "lstm_hidden_size"),
        ({"features_extractor_kwargs": {"embed_dims": 8}}, "does not build .*embed_dims"),
    ],
)
def test_a_model_that_does_not_build_leaves_no_run(tmp_path, policy_kwargs, match):
    common = dict(n_timesteps=96, log_folder=tmp_path, env_kwargs=SHORT, verbose=0)
    with pytest.raises(ValueError, match=match):
        hp = {**TINY, "policy_kwargs": {**TINY["policy_kwargs"], **policy_kwargs}}
        train("dpomh", "6v3", hyperparams=hp, **common)
    assert not (tmp_path / "dpomh" / "usv_hunt-6v3_0").exists()
    with pytest.raises(ValueError, match="evader_strategy"):
        train("dpomh", "6v3", hyperparams=TINY, **{**common, "env_kwargs": {**SHORT, "evader_strategy": "foo"}})
    assert not (tmp_path / "dpomh" / "usv_hunt-6v3_0").exists()


def test_cli_names_a_bad_device(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--env", "3v1", "-n", "96", "-f", str(tmp_path), "--device", "foo"])
    assert exc.value.code == 2 and "--device: 'foo' is not a torch device" in capsys.readouterr().err
    assert not any(tmp_path.iterdir())


def _saved_source(tmp_path):
    """A tiny trained 6v3 model, saved as ``tmp_path / "source.zip"``."""
    source, _ = train("dpomh", "6v3", n_timesteps=96, log_folder=tmp_path / "a", env_kwargs=SHORT, hyperparams=TINY,
                      verbose=0)  # fmt: skip
    source.save(tmp_path / "source.zip")
    return source


class ActionsAtStart(BaseCallback):
    """The new policy's and a source policy's deterministic actions on the first observation."""

    def __init__(self, source) -> None:
        super().__init__()
        self.source = source

    def _on_training_start(self) -> None:
        obs, starts = self.model._last_obs, np.ones(self.training_env.num_envs, dtype=bool)
        self.actions, _ = self.model.policy.predict(obs, None, starts, deterministic=True)
        self.expected, _ = self.source.policy.predict(obs, None, starts, deterministic=True)

    def _on_step(self) -> bool:
        return True


def test_dagger_towards_a_saved_model_that_hands_over(tmp_path):
    source = _saved_source(tmp_path)
    dagger = {"teacher": "bc_teacher", "steps": 0, "dagger_rounds": 1, "dagger_steps": 8, "epochs": 1, "on_init": True}
    hp = {**TINY, "teacher_model": str(tmp_path / "source.zip"), "teacher_handover": 3, "pretrain": dagger}
    start = WeightsAtStart()
    model, run_dir = train("dpomh", "6v3", n_timesteps=96, log_folder=tmp_path / "b", init_from=tmp_path / "source.zip",
                           callback=start, env_kwargs=SHORT, hyperparams=hp, verbose=0)  # fmt: skip
    report = json.loads((run_dir / "pretrain.json").read_text())
    assert report["teacher"] == "bc_teacher" and report["bc_teacher"]["handover"] == 3
    assert report["bc_teacher"]["model"] == str(tmp_path / "source.zip") and len(report["bc_teacher"]["sha256"]) == 64
    assert report["env_steps"] == 8 * 6 and len(report["fits"]) == 1
    # The DAgger fit moved the loaded weights before PPO started.
    expected = source.policy.state_dict()
    assert any(not th.equal(start.weights[k], expected[k]) for k in expected)
    assert yaml.safe_load((run_dir / "config.yml").read_text())["bc_teacher"]["handover"] == 3
    no_model = {**TINY, "pretrain": dagger}
    with pytest.raises(ValueError, match="pretrain.teacher='bc_teacher' needs teacher_model"):
        train("dpomh", "6v3", n_timesteps=96, log_folder=tmp_path / "c", init_from=tmp_path / "source.zip",
              env_kwargs=SHORT, hyperparams=no_model, verbose=0)  # fmt: skip


def test_init_from_widens_a_policy_without_counts_to_one_with_them(tmp_path):
    source = _saved_source(tmp_path)
    feb = {**TINY["policy_kwargs"]["features_extractor_kwargs"], "use_count": True, "count_scale": 5.0}
    hp = {**TINY, "policy_kwargs": {**TINY["policy_kwargs"], "features_extractor_kwargs": feb}}
    start = ActionsAtStart(source)
    model, _ = train("dpomh", "6v3", n_timesteps=96, log_folder=tmp_path / "b", init_from=tmp_path / "source.zip",
                     callback=start, env_kwargs=SHORT, hyperparams=hp, verbose=0)  # fmt: skip
    # The count columns start at zero, so the widened policy acts exactly as the saved one.
    np.testing.assert_allclose(start.actions, start.expected, atol=1e-6)
    for role in ("pi", "vf"):
        encoder = getattr(model.policy, f"{role}_features_extractor")
        layout = encoder.extractor.layout
        counts = [cols.start for part, cols in layout.items() if part.endswith(".count")]
        assert counts and "friends.count" in layout
        saved = getattr(source.policy, f"{role}_features_extractor").pre_rnn[0].weight
        assert encoder.pre_rnn[0].weight.shape[1] == saved.shape[1] + len(counts)
    # Nothing else is widened: another width still fails by name.
    wider = {**hp, "policy_kwargs": {**hp["policy_kwargs"], "pre_rnn_arch": [40]}}
    with pytest.raises(ValueError, match="init_from: the network of .* does not fit"):
        train("dpomh", "6v3", n_timesteps=96, log_folder=tmp_path / "c", init_from=tmp_path / "source.zip",
              env_kwargs=SHORT, hyperparams=wider, verbose=0)  # fmt: skip


def test_a_saved_model_with_the_guard_teaches_the_bc_term(tmp_path):
    from usvhunt_sb3.algos.dpomh.teacher import ModelTeacher

    _saved_source(tmp_path)
    hp = {**TINY, "bc_coef": 1.0, "teacher_model": str(tmp_path / "source.zip"), "teacher_guard": 100.0}
    model, run_dir = train("dpomh", "6v3", n_timesteps=96, log_folder=tmp_path / "b", init_from=tmp_path / "source.zip",
                           env_kwargs=SHORT, hyperparams=hp, verbose=0)  # fmt: skip
    assert isinstance(model.teacher, ModelTeacher) and model.teacher.guard == 100.0
    assert model.rollout_buffer.labelled
    record = yaml.safe_load((run_dir / "config.yml").read_text())
    assert record["bc_teacher"]["model"] == str(tmp_path / "source.zip") and record["bc_teacher"]["guard"] == 100.0
    assert len(record["bc_teacher"]["sha256"]) == 64


def test_a_saved_model_handing_over_to_the_heuristic_teaches_the_bc_term(tmp_path):
    from usvhunt_sb3.algos.dpomh.teacher import ModelTeacher
    from usvhunt_sb3.policies import HeuristicPolicy

    _saved_source(tmp_path)
    hp = {**TINY, "bc_coef": 1.0, "teacher_model": str(tmp_path / "source.zip"), "teacher_handover": 3,
          "teacher_kwargs": {"gain": 0.1}}  # fmt: skip
    model, run_dir = train("dpomh", "6v3", n_timesteps=96, log_folder=tmp_path / "b", init_from=tmp_path / "source.zip",
                           env_kwargs=SHORT, hyperparams=hp, verbose=0)  # fmt: skip
    teacher = model.teacher
    assert isinstance(teacher.policy, ModelTeacher) and teacher.handover.min_friends == 3
    assert isinstance(teacher.handover.heuristic, HeuristicPolicy) and teacher.handover.heuristic.params["gain"] == 0.1
    assert model.rollout_buffer.labelled and teacher.handover.steps > 0
    record = yaml.safe_load((run_dir / "config.yml").read_text())
    assert record["bc_teacher"]["handover"] == 3 and record["hyperparams"]["teacher_handover"] == 3


def test_action_guard_puts_the_guard_in_the_training_loop(tmp_path):
    guard = {"separation": 150, "sparse": [50, 10, 4]}
    common = dict(log_folder=tmp_path, env_kwargs=SHORT, hyperparams={**TINY, "action_guard": guard}, verbose=0)
    model, run_dir = train("dpomh", "6v3", n_timesteps=96, **common)
    wrapper = _guard_of(model.get_env())
    assert (wrapper.separation, wrapper.horizon, wrapper.sparse) == (150.0, 0.0, (50.0, 10.0, 4))
    record = yaml.safe_load((run_dir / "config.yml").read_text())
    assert record["hyperparams"]["action_guard"] == {"separation": 150.0, "horizon": 0.0, "sparse": [50.0, 10.0, 4]}
    # Resumed, the run keeps its guard; without the section, no guard.
    model, _ = train("dpomh", "6v3", n_timesteps=192, resume=True, **common)
    assert _guard_of(model.get_env()).separation == 150.0
    model, _ = train("dpomh", "6v3", n_timesteps=96, log_folder=tmp_path / "plain", env_kwargs=SHORT, hyperparams=TINY,
                     verbose=0)  # fmt: skip
    assert _guard_of(model.get_env()) is None
    # The warm start plays the guarded worlds too (it resets them before its first step).
    hp = {**TINY, "action_guard": guard, "pretrain": {"steps": 4, "dagger_rounds": 1, "dagger_steps": 4, "epochs": 1}}
    model, run_dir = train("dpomh", "6v3", n_timesteps=96, log_folder=tmp_path / "warm", env_kwargs=SHORT,
                           hyperparams=hp, verbose=0)  # fmt: skip
    assert (run_dir / "pretrain.json").is_file() and _guard_of(model.get_env()) is not None


def test_the_handover_in_the_loop(tmp_path):
    from usvhunt_sb3.policies.guard import ActionGuardVecEnv
    from usvhunt_sb3.policies.handover import HandoverVecEnv

    guard = {"separation": 150.0}
    hp = {**TINY, "action_handover": 5, "action_guard": guard}
    model, run_dir = train("dpomh", "6v3", n_timesteps=96, log_folder=tmp_path / "a", env_kwargs=SHORT,
                           hyperparams=hp, verbose=0)  # fmt: skip
    outer = _guard_of(model.get_env())
    # The guard outside (on the policy's actions), the handover inside it.
    assert isinstance(outer, ActionGuardVecEnv) and isinstance(outer.venv, HandoverVecEnv)
    assert outer.venv.handover.min_friends == 5 and outer.venv.handover.steps > 0
    assert yaml.safe_load((run_dir / "config.yml").read_text())["hyperparams"]["action_handover"] == 5
    for bad in (0, 2.5, "11"):
        with pytest.raises(ValueError, match=r"action_handover=.* is out of range: allowed integers >= 1"):
            train("dpomh", "6v3", n_timesteps=96, log_folder=tmp_path / "b", env_kwargs=SHORT,
                  hyperparams={**TINY, "action_handover": bad}, verbose=0)  # fmt: skip


def _guard_of(venv):
    from usvhunt_sb3.policies.guard import ActionGuardVecEnv

    while venv is not None and not isinstance(venv, ActionGuardVecEnv):
        venv = getattr(venv, "venv", None)
    return venv


def test_init_from_with_on_init_fine_tunes_by_dagger(tmp_path):
    """``pretrain.on_init``: the warm start runs on the loaded weights (here DAgger only, steps 0)."""
    common = dict(env_kwargs=SHORT, verbose=0)
    source, _ = train("dpomh", "6v3", n_timesteps=96, log_folder=tmp_path / "a", hyperparams=TINY, **common)
    source.save(tmp_path / "source.zip")
    expected = source.policy.state_dict()
    start = WeightsAtStart()
    hp = {**TINY, "pretrain": {"steps": 0, "dagger_rounds": 1, "dagger_steps": 4, "epochs": 1, "on_init": True}}
    model, run_dir = train(
        "dpomh", "6v3", n_timesteps=96, log_folder=tmp_path / "b", callback=start, init_from=tmp_path / "source.zip",
        hyperparams=hp, **common,
    )  # fmt: skip
    report = json.loads((run_dir / "pretrain.json").read_text())
    assert report["env_steps"] == 4 * 6 and len(report["fits"]) == 1 and report["on_init"] is True
    # PPO started from the fine-tuned weights, not the loaded ones (and not a fresh clone's).
    changed = [k for k in expected if not th.equal(start.weights[k], expected[k])]
    assert changed and any("features_extractor" in k for k in changed)


def test_cli(tmp_path, capsys):
    argv = [
        "--algo", "dpomh", "--env", "usv_hunt-3v1", "-n", "40", "--seed", "3", "--log-folder", str(tmp_path),
        "--no-progress", "--verbose", "0", "--num-threads", "1", "--env-kwargs", "t_max=20",
        "--hyperparams", "n_envs=1", "n_steps=8", "batch_size=12", "n_epochs=1",
        "policy_kwargs.lstm_hidden_size=8", "policy_kwargs.pre_rnn_arch=[16]",
    ]  # fmt: skip
    assert main(argv) == 0
    run_dir = tmp_path / "dpomh" / "usv_hunt-3v1_3"
    assert (run_dir / "model.zip").is_file()
    assert "python -m usvhunt_sb3.train --algo dpomh" in (run_dir / "config.yml").read_text()
    assert main([*argv, "--resume", "-n", "60"]) == 0
    assert "48 timesteps" in capsys.readouterr().out
    # errors are reported without a traceback
    assert main(["--env", "usv_hunt-3v1", "--log-folder", str(tmp_path), "--hyperparams", "gamma=2"]) == 2
    assert "gamma=2" in capsys.readouterr().err


@pytest.mark.parametrize(
    "flags, message",
    [
        (["--eval-freq", "-1"], "--eval-freq must be an integer >= 0, got -1"),
        (["--eval-episodes", "0"], "--eval-episodes must be an integer >= 1, got 0"),
        (["-n", "0"], "-n/--n-timesteps must be an integer >= 1, got 0"),
        (["--save-freq", "0"], "--save-freq must be an integer >= 1, got 0"),
        (["--seed", "-1"], "--seed must be an integer >= 0, got -1"),
        (["--num-threads", "0"], "--num-threads must be -1 (torch's own) or an integer >= 1, got 0"),
        pytest.param(
            ["--device", "cuda"],
            "--device cuda: no CUDA device is available here",
            marks=pytest.mark.skipif(th.cuda.is_available(), reason="the refusal is for machines without CUDA"),
        ),
    ],
)
def test_cli_refuses_out_of_range_flags(tmp_path, capsys, flags, message):
    with pytest.raises(SystemExit) as exc:
        main(["--env", "usv_hunt-3v1", "--log-folder", str(tmp_path), *flags])
    assert exc.value.code == 2
    assert message in capsys.readouterr().err
    assert not any(tmp_path.iterdir())  # refused before any run directory is made


def test_sigterm_checkpoints_and_exits_130(tmp_path):
    """A scheduler's SIGTERM is handled like Ctrl-C: checkpoint, exit status 130, resumable."""
    import signal
    import subprocess
    import sys
    import time

    cmd = [
        sys.executable, "-m", "usvhunt_sb3.train", "--algo", "dpomh", "--env", "usv_hunt-3v1",
        "-n", "1000000", "-f", str(tmp_path), "--no-progress", "--verbose", "0",
        "--env-kwargs", "t_max=30",
        "--hyperparams", "n_envs=1", "n_steps=16", "batch_size=48", "n_epochs=1",
        "policy_kwargs.lstm_hidden_size=16",
    ]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    run_dir = tmp_path / "dpomh" / "usv_hunt-3v1_0"
    deadline = time.monotonic() + 120
    while not (run_dir / "tb").exists() and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.2)
    time.sleep(1.0)  # inside learn()
    proc.send_signal(signal.SIGTERM)
    out, _ = proc.communicate(timeout=120)
    assert proc.returncode == 130, out
    assert list((run_dir / "checkpoints").glob("rl_model_*_steps.zip")), out


def test_resume_accepts_a_config_written_before_a_key_gained_a_default(tmp_path):
    """A run saved by a version without a newer sub-key (filled with its default) still resumes."""
    hp = {**TINY, "pretrain": {"steps": 8, "dagger_rounds": 0, "epochs": 1}, "curriculum": None}
    common = dict(log_folder=tmp_path, env_kwargs=SHORT, hyperparams=hp, save_freq=96, verbose=0)
    model, run_dir = train("dpomh", "usv_hunt-6v3", n_timesteps=96, **common)
    config = yaml.safe_load((run_dir / "config.yml").read_text())
    del config["hyperparams"]["pretrain"]["dagger_log_std"]  # as written before the key existed
    (run_dir / "config.yml").write_text(yaml.safe_dump(config, sort_keys=False))
    model, _ = train("dpomh", "usv_hunt-6v3", n_timesteps=192, resume=True, **common)
    assert model.num_timesteps == 192


def test_relational_extension_swaps_only_the_extractor():
    from usvhunt_sb3.extractors import RelationalFEBExtractor

    small = {"n_envs": 1, "n_steps": 16, "batch_size": 16}
    hp = resolve_hyperparams("dpomh_relational", "3v1", n_timesteps=64, hyperparams=small)
    base = resolve_hyperparams("dpomh", "3v1", n_timesteps=64, hyperparams=small)
    assert hp["policy_kwargs"]["features_extractor_kwargs"] == {"embed_dim": 32}
    pk, base_pk = hp["policy_kwargs"], base["policy_kwargs"]
    changed = {k for k in set(pk) | set(base_pk) if pk.get(k) != base_pk.get(k)}
    assert changed == {"features_extractor_class"}
    # Dropout given on the command line merges over the algo's kwargs (same class).
    hp = resolve_hyperparams(
        "dpomh_relational",
        "3v1",
        hyperparams={**small, "policy_kwargs": {"features_extractor_kwargs": {"dropout": 0.1}}},
    )
    assert hp["policy_kwargs"]["features_extractor_kwargs"] == {"embed_dim": 32, "dropout": 0.1}
    model = ALGOS["dpomh_relational"].cls(
        env=make_vec_env(HuntConfig.from_scenario("3v1"), n_envs=1), **algo_kwargs(hp)
    )
    assert isinstance(model.policy.pi_features_extractor.extractor, RelationalFEBExtractor)


def test_help_shows_the_run_directory_layout(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    out = capsys.readouterr().out
    for name in ("config.yml", "checkpoints/rl_model_<n>_steps.*", "best_model.zip", "pretrain_state/", "tb/"):
        assert f"  {name}" in out, name
    assert "``" not in out and "=====" not in out


def test_evaluations_during_training_play_the_runs_guard(tmp_path, monkeypatch):
    import copy

    import usvhunt_sb3.evaluation as evaluation
    from usvhunt_sb3.policies.guard import add_separation_guard

    played = []
    real = evaluation.evaluate

    def spy(policy, config=None, **kw):
        result = real(policy, config, **kw)
        played.append((policy, config, kw["seeds"], result))
        return result

    monkeypatch.setattr(evaluation, "evaluate", spy)
    hp = {**TINY, "curriculum": None, "action_guard": {"separation": 600.0}}
    model, _ = train(
        "dpomh",
        "6v3",
        n_timesteps=96,
        log_folder=tmp_path,
        eval_freq=96,
        eval_episodes=2,
        env_kwargs=SHORT,
        hyperparams=hp,
        verbose=0,
    )
    policy, config, seeds, result = played[-1]
    assert policy is not model and type(model).predict is model.predict.__func__  # the trained model is bare
    records = lambda r: [(e["reward_per_step"], e["captures"], e["collisions"]) for e in r["records"]]  # noqa: E731
    guarded = real(add_separation_guard(copy.copy(model), config, 600.0), config, seeds=seeds)
    assert records(result) == records(guarded)


class _InterruptAtRollout(BaseCallback):
    """Ctrl-C at the start of the rollout that begins at ``at`` timesteps (after its checkpoint)."""

    def __init__(self, at: int) -> None:
        super().__init__()
        self.at = at

    def _on_rollout_start(self) -> None:
        if self.num_timesteps == self.at:
            raise KeyboardInterrupt

    def _on_step(self) -> bool:
        return True


def _evaluated_at(monkeypatch) -> list[int]:
    import usvhunt_sb3.evaluation as evaluation

    steps: list[int] = []
    real = evaluation.HuntEvalCallback.run_evaluation

    def run(self):
        steps.append(int(self.num_timesteps))
        return real(self)

    monkeypatch.setattr(evaluation.HuntEvalCallback, "run_evaluation", run)
    return steps


def test_a_resumed_run_evaluates_where_an_uninterrupted_one_does(tmp_path, monkeypatch):
    steps = _evaluated_at(monkeypatch)
    common = dict(env_kwargs=SHORT, hyperparams=TINY, save_freq=96, verbose=0, eval_freq=150, eval_episodes=1)
    train("il", "6v3", n_timesteps=700, log_folder=tmp_path / "a", **common)
    whole = list(steps)
    steps.clear()
    # Interrupted after the checkpoint at 480: the evaluation of 576 is not skipped on resume.
    with pytest.raises(TrainingInterrupted):
        train("il", "6v3", n_timesteps=700, log_folder=tmp_path / "b", callback=_InterruptAtRollout(480), **common)
    train("il", "6v3", n_timesteps=700, log_folder=tmp_path / "b", resume=True, **common)
    assert whole == [192, 384, 576, 768] and steps == whole


def test_a_final_evaluation_cut_short_is_played_on_resume(tmp_path, monkeypatch):
    import usvhunt_sb3.evaluation as evaluation

    steps = _evaluated_at(monkeypatch)
    counted = evaluation.HuntEvalCallback.run_evaluation

    def cut(self):
        if self.num_timesteps == 480 and not steps:
            steps.append(-1)
            raise KeyboardInterrupt  # Ctrl-C while the final evaluation plays
        return counted(self)

    monkeypatch.setattr(evaluation.HuntEvalCallback, "run_evaluation", cut)
    common = dict(env_kwargs=SHORT, hyperparams=TINY, save_freq=96, verbose=0, eval_freq=1000, eval_episodes=1)
    with pytest.raises(TrainingInterrupted):
        train("il", "6v3", n_timesteps=400, log_folder=tmp_path, **common)
    assert not (run_dir_for(tmp_path, "il", "6v3", 0) / "best_model.zip").exists()
    train("il", "6v3", n_timesteps=400, log_folder=tmp_path, resume=True, **common)
    assert steps == [-1, 480] and (run_dir_for(tmp_path, "il", "6v3", 0) / "best_model.zip").is_file()


def test_resume_keeps_the_evaluation_episodes_and_refuses_others(tmp_path):
    common = dict(env_kwargs=SHORT, hyperparams=TINY, save_freq=96, verbose=0, eval_freq=96)
    train("il", "6v3", n_timesteps=96, log_folder=tmp_path, eval_episodes=2, **common)
    with pytest.raises(ValueError, match="eval_episodes=3: this run's best model was scored on 2 episodes"):
        train("il", "6v3", n_timesteps=192, log_folder=tmp_path, resume=True, eval_episodes=3, **common)
    train("il", "6v3", n_timesteps=192, log_folder=tmp_path, resume=True, **common)  # keeps its 2
    _, state = find_last_checkpoint(run_dir_for(tmp_path, "il", "6v3", 0))
    assert state["evaluation"]["episodes"] == 2


def test_ctrl_c_in_the_first_epoch_of_an_update_keeps_the_rollouts_count(tmp_path):
    class InterruptInUpdate(BaseCallback):
        """Ctrl-C at the first optimiser step of the second update (its first epoch)."""

        def _on_training_start(self) -> None:
            optimizer, calls = self.model.policy.optimizer, []
            step = optimizer.step

            def interrupted(*args, **kwargs):
                calls.append(1)
                if len(calls) == 5:  # 2 minibatches x 2 epochs per update: the 5th is update 2's first
                    raise KeyboardInterrupt
                return step(*args, **kwargs)

            optimizer.step = interrupted

        def _on_step(self) -> bool:
            return True

    common = dict(env_kwargs=SHORT, hyperparams=TINY, save_freq=0, verbose=0)
    with pytest.raises(TrainingInterrupted) as stop:
        train("il", "6v3", n_timesteps=400, log_folder=tmp_path, callback=InterruptInUpdate(), **common)
    # The update had begun (its weights are partly updated): the count is the rollout's end, as in
    # a later epoch, not the rollout's start (which would train that rollout again on top).
    assert stop.value.num_timesteps == 192


def test_resume_refuses_another_conf_or_init_from(tmp_path):
    conf = write(tmp_path, BASE)
    other = write(tmp_path, BASE, name="other.yml")
    common = dict(env_kwargs=SHORT, save_freq=96, verbose=0, log_folder=tmp_path / "runs")
    _, run_dir = train("il", "6v3", n_timesteps=96, conf=conf, **common)
    with pytest.raises(ValueError, match=r"--resume: the run was configured from .*conf.yml, not .*other.yml"):
        train("il", "6v3", n_timesteps=192, conf=other, resume=True, **common)
    with pytest.raises(ValueError, match="--resume: the run started from its own weights"):
        train("il", "6v3", n_timesteps=192, init_from=run_dir / "model.zip", resume=True, **common)
    train("il", "6v3", n_timesteps=192, conf=conf, resume=True, **common)  # the same file: accepted
    assert yaml.safe_load((run_dir / "config.yml").read_text())["conf"] == str(conf)


@pytest.mark.parametrize(
    ("text", "where"),
    [
        ("usv_hunt-6v3:\n  n_steps: 16\n  learning_rate: lin_1e-3\nusv_hunt-6v3:\n  n_steps: 32\n", "line 4"),
        ("default:\n  n_steps: 16\n  n_steps: 32\n", "line 3"),
        ("a: &a\n  n_steps: 16\nb: &b\n  gamma: 0.9\ndefault:\n  <<: *a\n  <<: *b\n", "line 7"),
    ],
)
def test_a_key_given_twice_in_yaml_is_refused(tmp_path, text, where):
    # safe_load kept the last copy and dropped the first (here its learning_rate) without a word.
    with pytest.raises(ValueError, match=f"malformed YAML in twice.yml at {where}.*appears twice"):
        load_hyperparams(write(tmp_path, text, name="twice.yml"), "usv_hunt-6v3")


def test_a_yaml_merge_key_may_be_overridden(tmp_path):
    text = "default: &base\n  n_steps: 16\n  gamma: 0.9\nusv_hunt-6v3:\n  <<: *base\n  n_steps: 32\n"
    hp = load_hyperparams(write(tmp_path, text, name="merge.yml"), "usv_hunt-6v3")
    assert hp["n_steps"] == 32 and hp["gamma"] == 0.9


def test_resume_refuses_a_grid_run_saved_without_the_worlds_ranges(tmp_path):
    # A hist run at d_obs 600 from before the ranges were passed: resuming it would keep the rows misplaced.
    tiny = {**TINY, "policy_kwargs": {"lstm_hidden_size": 16, "pre_rnn_arch": [32]}}
    kw = dict(env_kwargs={**SHORT, "d_obs": 600.0}, hyperparams=tiny, save_freq=96, verbose=0, log_folder=tmp_path)
    _, run_dir = train("hist", "6v3", n_timesteps=96, **kw)
    config = yaml.safe_load((run_dir / "config.yml").read_text())
    assert config["hyperparams"]["policy_kwargs"]["features_extractor_kwargs"]["sets"]["evaders"] == [1, 2, 600.0]
    del config["hyperparams"]["policy_kwargs"]["features_extractor_kwargs"]["sets"]
    (run_dir / "config.yml").write_text(yaml.safe_dump(config, sort_keys=False))
    with pytest.raises(ValueError, match=r"--resume: \['policy_kwargs'\] differ"):
        train("hist", "6v3", n_timesteps=192, resume=True, **kw)


def test_a_nested_anchor_that_overrides_a_merged_key_loads():
    # The anchor sits deeper than its use: SafeLoader merges it in place before building it.
    import yaml

    from usvhunt_sb3.zoo import _UniqueKeyLoader

    text = (
        "base: &base\n  n_steps: 16\n  gamma: 0.9\n"
        "default:\n  extra: &pol\n    <<: *base\n    gamma: 0.99\n"
        "sec:\n  <<: *pol\n"
    )
    assert yaml.load(text, Loader=_UniqueKeyLoader) == yaml.safe_load(text)


def test_exponent_numbers_are_numbers_on_the_command_line_and_in_yaml(tmp_path):
    # YAML 1.1 (PyYAML) reads 1e6 as a string; `--env-kwargs d_obs=1e6` then failed as "not a number".
    out = parse_overrides(["d_obs=1e6", "policy_kwargs.features_extractor_kwargs.dropout=1e-1", "lr=lin_1e-3"])
    assert out == {"d_obs": 1e6, "policy_kwargs": {"features_extractor_kwargs": {"dropout": 0.1}}, "lr": "lin_1e-3"}
    assert parse_overrides(["n=10", "x=-2E+3"]) == {"n": 10, "x": -2000.0}
    hp = load_hyperparams(write(tmp_path, "default:\n  n_timesteps: 2e3\n  learning_rate: 1e-4\n"), "usv_hunt-6v3")
    assert hp["n_timesteps"] == 2000 and hp["learning_rate"] == 1e-4


def test_a_yaml_file_that_is_not_text_is_named(tmp_path):
    path = tmp_path / "binary.yml"
    path.write_bytes(b"\xff\xfe\x00default")
    with pytest.raises(ValueError, match=r"binary.yml is not a text \(UTF-8\) YAML file"):
        load_hyperparams(path, "usv_hunt-6v3")


def test_cli_names_a_log_folder_that_is_a_file(tmp_path, capsys):
    (tmp_path / "f").write_text("x")
    hp = ["--hyperparams", "n_envs=1", "n_steps=16", "batch_size=48", "policy_kwargs.lstm_hidden_size=16"]
    assert main(["--env", "3v1", "-n", "48", "-f", str(tmp_path / "f"), "--no-progress", *hp]) == 2
    assert "error: [Errno 20] Not a directory" in capsys.readouterr().err
    assert main(["--env", "3v1", "-n", "48", "-f", str(tmp_path / "d"), "--no-progress", "--verbose", "0", *hp]) == 0


def test_train_finds_a_bundled_recipe_by_name(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # no zoo_configs/ here
    common = dict(env_kwargs=SHORT, hyperparams=TINY, verbose=0, n_timesteps=96, log_folder="logs")
    _, run_dir = train("dpomh", "6v3", conf="dpomh", **common)
    assert yaml.safe_load((run_dir / "config.yml").read_text())["conf"] == str(CONF_DIR / "dpomh.yml")


def test_recorded_conf_and_init_from_are_absolute_so_a_resume_may_run_elsewhere(tmp_path, monkeypatch):
    common = dict(env_kwargs=SHORT, hyperparams=TINY, verbose=0, n_timesteps=96, save_freq=96)
    source, _ = train("dpomh", "6v3", log_folder=tmp_path / "a", **common)
    source.save(tmp_path / "source.zip")
    (tmp_path / "work").mkdir()
    monkeypatch.chdir(tmp_path / "work")
    _, run_dir = train("dpomh", "6v3", log_folder="logs", init_from="../source.zip", **common)
    record = yaml.safe_load((run_dir / "config.yml").read_text())
    assert record["init_from"] == str(tmp_path / "work" / ".." / "source.zip")
    monkeypatch.chdir(tmp_path)  # the same files by other relative names: accepted
    train("dpomh", "6v3", log_folder="work/logs", init_from="source.zip", resume=True, **{**common, "n_timesteps": 192})


def test_an_installed_package_finds_the_recipes_under_its_prefix(tmp_path):
    from usvhunt_sb3.zoo import _conf_dir

    installed = tmp_path / "prefix" / "share" / "usvhunt_sb3" / "zoo_configs"
    installed.mkdir(parents=True)
    missing = tmp_path / "site-packages" / "zoo_configs"  # a wheel's package has no checkout beside it
    assert _conf_dir(missing, [str(tmp_path / "other"), str(tmp_path / "prefix")]) == installed
    assert _conf_dir(missing, [str(tmp_path / "other")]) == missing  # the error then names this path
    assert _conf_dir() == CONF_DIR and (CONF_DIR / "dpomh_tuned.yml").is_file()  # the checkout's


def test_conf_names_a_bundled_recipe(tmp_path, monkeypatch):
    from usvhunt_sb3.zoo import resolve_conf_path

    monkeypatch.chdir(tmp_path)  # outside the checkout, as an installed package runs
    for name in ("dpomh_tuned", "dpomh_tuned.yml", "zoo_configs/dpomh_tuned.yml"):
        assert resolve_conf_path(name) == CONF_DIR / "dpomh_tuned.yml"
    (tmp_path / "mine.yml").write_text("default:\n  n_steps: 16\n")
    assert resolve_conf_path("mine.yml") == Path("mine.yml")  # a file of the user's wins
    assert resolve_conf_path("nope.yml") == Path("nope.yml")  # the reader names what is missing
