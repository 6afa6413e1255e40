"""Tests of usvhunt_sb3.callbacks: hunting metrics in TensorBoard and the difficulty curriculum."""

from __future__ import annotations

import glob
from types import SimpleNamespace

import numpy as np
import pytest
from stable_baselines3.common.logger import Logger
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from usvhunt_sb3.algos import DPOMHPPO
from usvhunt_sb3.callbacks import EPISODE_METRICS, CurriculumCallback, HuntMetricsCallback
from usvhunt_sb3.vec_env import make_vec_env

SMALL_POLICY = dict(lstm_hidden_size=16, pre_rnn_arch=[32], features_extractor_kwargs=dict(embed_dim=8))


def _model(t_max: float = 16, n_steps: int = 16, tensorboard_log: str | None = None) -> DPOMHPPO:
    env = make_vec_env("3v2", n_envs=2, seed=0, t_max=t_max)
    return DPOMHPPO(
        "DPOMHPolicy",
        env,
        n_steps=n_steps,
        batch_size=32,
        n_epochs=1,
        seed=0,
        tensorboard_log=tensorboard_log,
        policy_kwargs=SMALL_POLICY,
    )


def _scalars(log_dir) -> dict[str, list[float]]:
    (run,) = glob.glob(f"{log_dir}/DPOMHPPO_*")
    acc = EventAccumulator(run)
    acc.Reload()
    return {tag: [e.value for e in acc.Scalars(tag)] for tag in acc.Tags()["scalars"]}


# ---------------------------------------------------------------------- HuntMetricsCallback
def test_metrics_reach_tensorboard(tmp_path):
    model = _model(tensorboard_log=str(tmp_path))
    # 2 worlds x 3 agents, 16-step rollouts, t_max = 16: each world ends once per rollout.
    model.learn(192, callback=HuntMetricsCallback())
    scalars = _scalars(tmp_path)
    names = [*EPISODE_METRICS.values(), "hunt/episodes", "hunt/fleet_reward", "hunt/difficulty"]
    names += [f"hunt/reward_{t}" for t in ("capture", "guide", "collision", "time")]
    for name in names:
        assert name in scalars, name
    assert scalars["hunt/episodes"] == [2.0, 4.0]  # counted per world, not per agent slot (6 slots)
    assert all(0 < t <= 16 for t in scalars["hunt/completion_time_s"])
    assert scalars["hunt/reward_time"] == pytest.approx([-0.02, -0.02])
    assert scalars["hunt/difficulty"] == [1.0, 1.0]
    assert len(model.ep_info_buffer) == 12  # SB3's own count: every slot is an episode


def _fake_metrics_callback(agents_per_world: int, n_envs: int) -> HuntMetricsCallback:
    callback = HuntMetricsCallback(window=10, agents_per_world=agents_per_world)
    callback.model = SimpleNamespace(logger=Logger(folder=None, output_formats=[]))
    callback._slots = np.arange(0, n_envs, agents_per_world)
    return callback


def _info(fleet: float, guide: float, active: bool = True, **extra) -> dict:
    terms = {"capture": 0.0, "guide": guide, "collision": 0.0, "time": -0.02}
    return {"fleet_reward": fleet, "difficulty": 0.5, "active": active, "reward_terms": terms, **extra}


def test_metrics_dedupe_worlds_and_skip_inactive():
    callback = _fake_metrics_callback(agents_per_world=2, n_envs=4)
    callback._on_rollout_start()
    infos = [_info(1.0, 0.1), _info(1.0, 0.3), _info(3.0, 0.2), _info(3.0, 9.0, active=False)]
    callback.update_locals({"infos": infos, "dones": np.zeros(4, dtype=bool)})
    callback._on_step()
    end0 = dict(is_success=True, captures=2, completion_time=5.0, collisions_total=1, reward_per_step=0.5)
    end1 = dict(is_success=False, captures=1, completion_time=10.0, collisions_total=3, reward_per_step=0.1)
    infos = [_info(1.0, 0.1, **end0), _info(1.0, 0.1, **end0), _info(3.0, 0.1, **end1), _info(3.0, 0.1, **end1)]
    callback.update_locals({"infos": infos, "dones": np.ones(4, dtype=bool)})
    callback._on_step()
    callback._on_rollout_end()
    logged = callback.logger.name_to_value
    assert logged["hunt/episodes"] == 2 and callback.n_episodes == 2
    assert logged["hunt/success_rate"] == 0.5
    assert logged["hunt/captures_per_episode"] == 1.5
    assert logged["hunt/completion_time_s"] == 7.5
    assert logged["hunt/collisions_per_episode"] == 2.0
    assert logged["hunt/reward_per_step"] == pytest.approx(0.3)
    assert logged["hunt/fleet_reward"] == 2.0  # mean over world-steps
    assert logged["hunt/reward_guide"] == pytest.approx((0.1 + 0.3 + 0.2 + 0.4) / 7)  # the inactive slot is left out
    assert logged["hunt/difficulty"] == 0.5


@pytest.mark.parametrize(
    "kwargs, match",
    [(dict(window=0), "window"), (dict(window=2.5), "window"), (dict(agents_per_world=0), "agents_per_world")],
)
def test_metrics_bad_args(kwargs, match):
    with pytest.raises(ValueError, match=match):
        HuntMetricsCallback(**kwargs)


# ---------------------------------------------------------------------- CurriculumCallback
def test_linear_schedule():
    callback = CurriculumCallback("linear", start=0.2, ramp_fraction=0.5, total_timesteps=1000)
    values = [callback.linear_difficulty(t) for t in (0, 250, 500, 900)]
    assert values == pytest.approx([0.2, 0.6, 1.0, 1.0])


def test_success_schedule_window_threshold_and_skip():
    callback = CurriculumCallback("success", start=0.0, step=0.6, threshold=0.75, window=4)
    callback._skip = np.zeros(2, dtype=bool)
    outcomes = [True, False, True]
    assert not any(callback.record_episode(i % 2, s) for i, s in enumerate(outcomes))  # window not full yet
    assert callback.difficulty == 0.0
    assert callback.record_episode(1, True)  # 3/4 >= 0.75
    assert callback.difficulty == pytest.approx(0.6) and len(callback.successes) == 0
    # Each world's episode in progress started at the old d: it is not counted.
    assert not callback.record_episode(0, True) and not callback.record_episode(1, True)
    assert len(callback.successes) == 0
    for _ in range(3):
        callback.record_episode(0, True)
    assert callback.record_episode(1, True)
    assert callback.difficulty == 1.0  # capped
    callback._skip[:] = False
    for _ in range(8):
        callback.record_episode(0, True)
    assert callback.difficulty == 1.0 and callback.n_changes == 2


def test_success_schedule_counts_an_episode_at_the_d_it_ran_at():
    """Worlds that end on the step of a change have begun their next episode at the old d (the
    VecEnv resets inside step()): each episode's own d decides whether it counts."""

    class Env:
        num_envs = 3

        def __init__(self) -> None:
            self.d = 0.0

        def env_method(self, name, d, indices=None):
            self.d = d

        def get_attr(self, name, indices=None):
            return [self.d] * 3

    env = Env()
    callback = CurriculumCallback("success", start=0.0, step=0.1, threshold=0.0, window=1, agents_per_world=1)
    callback.model = SimpleNamespace(num_timesteps=0, _total_timesteps=1000, get_env=lambda: env)
    callback._init_callback()
    callback._on_training_start()
    running = [env.d] * 3  # the d of each world's episode in progress
    raised_at = []
    for step in range(4):  # every world ends on each of these steps (all truncated together)
        ended, running = running, [env.d] * 3  # auto-reset inside step(), at the d in force then
        callback.locals = {
            "dones": np.ones(3, bool),
            "infos": [{"is_success": True, "difficulty": ended[w]} for w in range(3)],
        }
        changes = callback.n_changes
        callback._on_step()
        raised_at += [step] * (callback.n_changes - changes)
    # step 0: world 0's episode (d 0) raises d to 0.1; the others ran at 0 and no longer count, nor
    # do the episodes at 0 that began on that step (step 1); step 2's first episode at 0.1 raises.
    assert raised_at == [0, 2] and callback.difficulty == pytest.approx(0.2)
    # before the callback is attached (no worlds known yet) an episode's d still decides
    detached = CurriculumCallback("success", start=0.0, step=0.5, threshold=0.0, window=1)
    assert not detached.record_episode(0, True, difficulty=0.5) and detached.record_episode(0, True, difficulty=0.0)


def test_state_round_trip_and_errors():
    callback = CurriculumCallback("success", start=0.3, window=5)
    callback.successes.extend([1.0, 0.0])
    state = callback.state_dict()
    assert state == {
        "schedule": "success",
        "difficulty": 0.3,
        "start": 0.3,
        "total_timesteps": None,
        "n_changes": 0,
        "successes": [1.0, 0.0],
    }
    other = CurriculumCallback("success", window=5)
    other.load_state_dict({**state, "difficulty": 0.7})
    assert other.difficulty == 0.7 and list(other.successes) == [1.0, 0.0]
    with pytest.raises(ValueError, match="schedule"):
        CurriculumCallback("linear").load_state_dict(state)
    with pytest.raises(ValueError, match="difficulty"):
        other.load_state_dict({**state, "difficulty": 2.0})


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(schedule="cosine"), "schedule"),
        (dict(start=1.5), "start"),
        (dict(start=float("nan")), "start"),
        (dict(ramp_fraction=0.0), "ramp_fraction"),
        (dict(step=0.0), "step"),
        (dict(threshold=-0.1), "threshold"),
        (dict(window=0), "window"),
        (dict(total_timesteps=0), "total_timesteps"),
        (dict(agents_per_world=-2), "agents_per_world"),
    ],
)
def test_curriculum_bad_args(kwargs, match):
    with pytest.raises(ValueError, match=match):
        CurriculumCallback(**kwargs)


def test_linear_curriculum_in_training_save_and_resume(tmp_path):
    model = _model(t_max=40, n_steps=8)
    callback = CurriculumCallback("linear", start=0.0, ramp_fraction=0.5)
    model.learn(192, callback=callback)  # 4 rollouts of 48 steps; d = 0, 0.5, 1, 1 at their starts
    env = model.get_env()
    assert callback.total_timesteps == 192 and callback.difficulty == 1.0
    assert [e.difficulty for e in env.hunt_envs] == [1.0, 1.0]
    assert model.curriculum_state == callback.state_dict()
    # The first episodes were restarted at d = start (the env's config says 1).
    cfg = env.hunt_envs[0].config
    assert all(float(e.trajectory[0]["d_cap"]) == cfg.effective_d_cap(0.0) for e in env.hunt_envs)

    model.save(tmp_path / "model.zip")
    loaded = DPOMHPPO.load(tmp_path / "model.zip", env=make_vec_env("3v2", n_envs=2, seed=1, t_max=40))
    assert loaded.curriculum_state == callback.state_dict()
    resumed = CurriculumCallback("linear", start=0.0, ramp_fraction=0.5)
    loaded.learn(48, callback=resumed, reset_num_timesteps=False)
    assert resumed.total_timesteps == 192  # the ramp of the first run is kept
    assert resumed.difficulty == 1.0 and loaded.get_env().get_attr("difficulty") == [1.0] * 6


def test_success_curriculum_raises_difficulty_in_training():
    model = _model(t_max=4, n_steps=8)
    # threshold 0: every full window raises d; with 2 worlds and 4-step episodes that happens often.
    callback = CurriculumCallback("success", start=0.0, step=0.25, threshold=0.0, window=2)
    model.learn(96, callback=callback)
    assert callback.n_changes >= 2
    assert [e.difficulty for e in model.get_env().hunt_envs] == [callback.difficulty] * 2
