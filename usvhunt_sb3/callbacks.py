"""Training callbacks: hunting metrics for TensorBoard and the difficulty curriculum.

Both read the per-slot ``infos`` of a VecEnv from :func:`usvhunt_sb3.vec_env.make_vec_env`,
where slot ``i`` is agent ``i % N`` of world copy ``i // N`` and all N slots of a world end
together. Episode-level numbers are therefore counted once per *world* episode, from the
first slot of each world (SB3's own ``ep_info_buffer`` counts every slot as an episode).

Logged names (stable, CleanRL-style):

================================ ==================================================================
``hunt/success_rate``            fraction of the last ``window`` world episodes with every evader captured
``hunt/captures_per_episode``    evaders captured per world episode
``hunt/completion_time_s``       completion time (s), ``t_max`` for an unfinished episode
``hunt/collisions_per_episode``  USV-USV collisions per world episode
``hunt/reward_per_step``         fleet reward per step over the episode
``hunt/episodes``                world episodes finished since training started
``hunt/fleet_reward``            mean fleet reward per world step during the rollout
``hunt/reward_<term>``           mean per-USV reward term (capture, guide, collision, time) of the
                                 active USVs during the rollout
``hunt/difficulty``              curriculum difficulty d
================================ ==================================================================
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

from .vec_env import find_hunt_vec_env

__all__ = ["CurriculumCallback", "HuntMetricsCallback", "EPISODE_METRICS", "SCHEDULES"]

#: Episode-end info key -> logged name.
EPISODE_METRICS: dict[str, str] = {
    "is_success": "hunt/success_rate",
    "captures": "hunt/captures_per_episode",
    "completion_time": "hunt/completion_time_s",
    "collisions_total": "hunt/collisions_per_episode",
    "reward_per_step": "hunt/reward_per_step",
}

#: Curriculum schedules accepted by :class:`CurriculumCallback`.
SCHEDULES = ("linear", "success")


def _check_positive_int(name: str, value: Any, allow_none: bool = False) -> None:
    if value is None and allow_none:
        return
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
        raise ValueError(f"{name} must be an integer >= 1{' or None' if allow_none else ''}, got {value!r}")


def _check_unit(name: str, value: Any, low_open: bool = False) -> float:
    ok = not isinstance(value, bool) and isinstance(value, int | float | np.floating) and math.isfinite(value)
    ok = ok and (0.0 < value <= 1.0 if low_open else 0.0 <= value <= 1.0)
    if not ok:
        raise ValueError(f"{name} must be a number in {'(0, 1]' if low_open else '[0, 1]'}, got {value!r}")
    return float(value)


def _world_slots(callback: BaseCallback, agents_per_world: int | None) -> np.ndarray:
    """First slot of every world of the callback's training env.

    The stride is ``agents_per_world`` if given, else the :class:`~usvhunt_sb3.vec_env.HuntVecEnv`'s,
    else 1 (every slot is its own world, as for a single-agent env).
    """
    n_envs = callback.training_env.num_envs
    stride = agents_per_world
    if stride is None:
        hunt = find_hunt_vec_env(callback.training_env)
        stride = hunt.agents_per_world if hunt is not None else 1
    if n_envs % stride:
        raise ValueError(f"agents_per_world={stride} does not divide the {n_envs} slots of the training env")
    return np.arange(0, n_envs, stride)


class HuntMetricsCallback(BaseCallback):
    """Log hunting metrics to the SB3 logger (and so to TensorBoard) at the end of every rollout.

    Per step it reads one slot per world (fleet reward, difficulty, finished episodes) and the
    reward terms of every slot; everything else happens at rollout end.

    :param window: number of recent world episodes averaged in the episode metrics.
    :param agents_per_world: slots per world; None reads it from the
        :class:`~usvhunt_sb3.vec_env.HuntVecEnv` inside the training env (1 if there is none).
    :param verbose: verbosity level.
    :raises ValueError: if ``window`` or ``agents_per_world`` is not a positive integer.
    """

    def __init__(self, window: int = 100, agents_per_world: int | None = None, verbose: int = 0) -> None:
        super().__init__(verbose)
        _check_positive_int("window", window)
        _check_positive_int("agents_per_world", agents_per_world, allow_none=True)
        self.window = int(window)
        self.agents_per_world = agents_per_world
        self.episodes: dict[str, deque[float]] = {key: deque(maxlen=self.window) for key in EPISODE_METRICS}
        self.n_episodes = 0
        self._slots = np.zeros(0, dtype=np.int64)
        self._reset_step_stats()

    def _init_callback(self) -> None:
        self._slots = _world_slots(self, self.agents_per_world)

    def _reset_step_stats(self) -> None:
        self._n_world_steps = 0
        self._fleet_sum = 0.0
        self._difficulty_sum = 0.0
        self._n_difficulty = 0
        self._term_sums: dict[str, float] = {}
        self._n_term_rows = 0

    def _on_rollout_start(self) -> None:
        self._reset_step_stats()

    def _on_step(self) -> bool:
        infos: list[dict[str, Any]] = self.locals["infos"]
        dones = np.asarray(self.locals["dones"])
        world_infos = [infos[i] for i in self._slots]
        for info in world_infos:
            fleet = info.get("fleet_reward")
            if fleet is not None:
                self._fleet_sum += fleet
                self._n_world_steps += 1
            difficulty = info.get("difficulty")
            if difficulty is not None:
                self._difficulty_sum += difficulty
                self._n_difficulty += 1
        # Reward terms are per USV: average over the active slots.
        rows = [info["reward_terms"] for info in infos if "reward_terms" in info and info.get("active", True)]
        if rows:
            for term in rows[0]:
                self._term_sums[term] = self._term_sums.get(term, 0.0) + sum(row[term] for row in rows)
            self._n_term_rows += len(rows)
        finished = self._slots[dones[self._slots]]
        for i in finished:
            info = infos[i]
            if "is_success" not in info:
                continue
            self.n_episodes += 1
            for key, buffer in self.episodes.items():
                if key in info:
                    buffer.append(float(info[key]))
        return True

    def _on_rollout_end(self) -> None:
        for key, name in EPISODE_METRICS.items():
            if self.episodes[key]:
                self.logger.record(name, float(np.mean(self.episodes[key])))
        self.logger.record("hunt/episodes", self.n_episodes)
        if self._n_world_steps:
            self.logger.record("hunt/fleet_reward", self._fleet_sum / self._n_world_steps)
        if self._n_term_rows:
            for term, total in self._term_sums.items():
                self.logger.record(f"hunt/reward_{term}", total / self._n_term_rows)
        if self._n_difficulty:
            self.logger.record("hunt/difficulty", self._difficulty_sum / self._n_difficulty)


class CurriculumCallback(BaseCallback):
    """Raise the hunting difficulty d in [0, 1] during training (docs/environment.md section 10).

    ``schedule="linear"``: d rises linearly from ``start`` at step 0 to 1 at ``ramp_fraction *
    total_timesteps`` and stays there; it is updated at the start of every rollout.

    ``schedule="success"``: d starts at ``start`` and rises by ``step`` (capped at 1) whenever the
    success rate over the last ``window`` world episodes reaches ``threshold``. Only episodes that
    ran at the current d count (d takes effect at a world's next reset; each episode's info says
    its d), and the window is emptied at every change.

    d is sent to the training env with ``env_method("set_difficulty", d)`` (any VecEnv chain whose
    envs have ``set_difficulty``) and logged as ``hunt/difficulty`` at every rollout end. On a fresh
    start (``num_timesteps == 0``) the env, already reset by SB3 at the config's difficulty, is reset
    again so that the first episodes run at ``start``.

    State: :meth:`state_dict` / :meth:`load_state_dict`; the state is also kept on the model as
    ``model.curriculum_state``, which ``model.save()`` stores, and a callback that was not given a
    state resumes from it, so ``Model.load(...)`` then ``learn(..., reset_num_timesteps=False)`` with
    a new CurriculumCallback continues the curriculum.

    :param schedule: ``"linear"`` or ``"success"``.
    :param start: initial difficulty, in [0, 1].
    :param ramp_fraction: (linear) fraction of the total timesteps over which d reaches 1, in (0, 1].
    :param total_timesteps: (linear) total the ramp refers to; None: the first ``learn()``'s total,
        kept in the state so that resumed runs follow the same ramp.
    :param step: (success) increment of d, in (0, 1].
    :param threshold: (success) success rate that triggers an increment, in [0, 1].
    :param window: (success) number of recent world episodes the rate is computed over (>= 1).
    :param agents_per_world: slots per world; None reads it from the
        :class:`~usvhunt_sb3.vec_env.HuntVecEnv` (1 if there is none).
    :param verbose: 1 prints every change of d.
    :raises ValueError: on an unknown schedule or an argument out of range.
    """

    def __init__(
        self,
        schedule: str = "linear",
        start: float = 0.0,
        ramp_fraction: float = 0.5,
        total_timesteps: int | None = None,
        step: float = 0.1,
        threshold: float = 0.8,
        window: int = 100,
        agents_per_world: int | None = None,
        verbose: int = 0,
    ) -> None:
        super().__init__(verbose)
        if schedule not in SCHEDULES:
            raise ValueError(f"unknown schedule {schedule!r}; allowed values: {list(SCHEDULES)}")
        self.schedule = schedule
        self.start = _check_unit("start", start)
        self.ramp_fraction = _check_unit("ramp_fraction", ramp_fraction, low_open=True)
        _check_positive_int("total_timesteps", total_timesteps, allow_none=True)
        self.total_timesteps = None if total_timesteps is None else int(total_timesteps)
        self.step = _check_unit("step", step, low_open=True)
        self.threshold = _check_unit("threshold", threshold)
        _check_positive_int("window", window)
        self.window = int(window)
        _check_positive_int("agents_per_world", agents_per_world, allow_none=True)
        self.agents_per_world = agents_per_world

        self.difficulty = self.start
        self.n_changes = 0
        self.successes: deque[float] = deque(maxlen=self.window)
        self._skip = np.zeros(0, dtype=bool)  # per world: ignore its current episode
        self._slots = np.zeros(0, dtype=np.int64)
        self._state_loaded = False

    # ------------------------------------------------------------------ schedule
    def linear_difficulty(self, num_timesteps: int) -> float:
        """d of the linear schedule after ``num_timesteps`` steps.

        :param num_timesteps: environment steps so far.
        :return: d in [start, 1].
        :raises RuntimeError: if the total is not known yet.
        """
        if self.total_timesteps is None:
            raise RuntimeError("total_timesteps is unknown: pass it or call learn() with the callback first")
        progress = min(1.0, num_timesteps / (self.ramp_fraction * self.total_timesteps))
        return self.start + (1.0 - self.start) * progress

    def record_episode(self, world: int, is_success: bool, difficulty: float | None = None) -> bool:
        """Count a finished world episode (success schedule) and raise d if the window is good enough.

        :param world: index of the world copy.
        :param is_success: whether every evader was captured.
        :param difficulty: the d the episode ran at (the env's ``infos[i]["difficulty"]``): it counts
            only if that is the current d. None: skip the first episode of each world after a change
            (the one in progress then; right unless a world ends on the step of the change, when its
            next episode has begun at the old d too).
        :return: True if d was raised.
        """
        if difficulty is not None:
            if world < len(self._skip):
                self._skip[world] = False  # the episode's own d decides
            if float(difficulty) != self.difficulty:
                return False  # it ran at an earlier d
        elif world < len(self._skip) and self._skip[world]:
            self._skip[world] = False  # this episode started before the last change of d
            return False
        self.successes.append(float(is_success))
        if (
            self.difficulty < 1.0
            and len(self.successes) == self.window
            and float(np.mean(self.successes)) >= self.threshold
        ):
            self._set(min(1.0, self.difficulty + self.step))
            return True
        return False

    def _set(self, difficulty: float) -> None:
        """Change d, push it to the env and start a fresh success window."""
        difficulty = float(difficulty)
        if difficulty == self.difficulty:
            return
        self.difficulty = difficulty
        self.n_changes += 1
        self.successes.clear()
        self._skip[:] = True
        if self.verbose:
            steps = self.model.num_timesteps if getattr(self, "model", None) is not None else 0
            print(f"CurriculumCallback: difficulty -> {difficulty:.3f} at step {steps}")
        self._apply()

    def _apply(self) -> None:
        if getattr(self, "model", None) is None:  # not attached to a model yet
            return
        try:
            self.training_env.env_method("set_difficulty", self.difficulty)
        except AttributeError as err:
            raise AttributeError(
                "CurriculumCallback needs a training env whose envs have set_difficulty(d) "
                f"(e.g. usvhunt_sb3.vec_env.make_vec_env): {err}"
            ) from err
        self.model.curriculum_state = self.state_dict()

    # ------------------------------------------------------------------ state
    def state_dict(self) -> dict[str, Any]:
        """The curriculum's state (plain Python, JSON friendly).

        :return: schedule, difficulty, start, total_timesteps, n_changes and recent successes.
        """
        return {
            "schedule": self.schedule,
            "difficulty": self.difficulty,
            "start": self.start,
            "total_timesteps": self.total_timesteps,
            "n_changes": self.n_changes,
            "successes": list(self.successes),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore a state from :meth:`state_dict`.

        :param state: the state.
        :raises ValueError: if it belongs to another schedule or holds an invalid difficulty.
        """
        if state.get("schedule") != self.schedule:
            raise ValueError(f"state is for schedule {state.get('schedule')!r}, this callback uses {self.schedule!r}")
        self.difficulty = _check_unit("state['difficulty']", state["difficulty"])
        if self.total_timesteps is None and state.get("total_timesteps") is not None:
            self.total_timesteps = int(state["total_timesteps"])
        self.n_changes = int(state.get("n_changes", 0))
        self.successes = deque((float(s) for s in state.get("successes", [])), maxlen=self.window)
        self._state_loaded = True
        self._apply()

    # ------------------------------------------------------------------ SB3 hooks
    def _init_callback(self) -> None:
        self._slots = _world_slots(self, self.agents_per_world)
        self._skip = np.zeros(len(self._slots), dtype=bool)

    def _on_training_start(self) -> None:
        saved = getattr(self.model, "curriculum_state", None)
        if not self._state_loaded and isinstance(saved, dict) and saved.get("schedule") == self.schedule:
            self.load_state_dict(saved)
        if self.total_timesteps is None:
            # _setup_learn() has already added the previous timesteps when reset_num_timesteps=False.
            self.total_timesteps = int(self.model._total_timesteps)
        if self.schedule == "linear":
            self.difficulty = self.linear_difficulty(self.model.num_timesteps)
        # The episodes in progress run at the difficulty of their reset (``episode_difficulty``; an env
        # without it: its ``difficulty``, which a set_difficulty since the reset may have changed).
        previous = np.full(len(self._slots), np.nan)
        for name in ("episode_difficulty", "difficulty"):
            try:
                previous = np.asarray(self.training_env.get_attr(name, indices=list(self._slots)), dtype=float)
                break
            except AttributeError:
                continue
        self._apply()
        stale = previous != self.difficulty
        if stale.any() and self.model.num_timesteps == 0:
            self._reset_env()  # nothing was collected yet: restart the episodes at the new d
        else:
            self._skip[:] = stale

    def _reset_env(self) -> None:
        model = self.model
        model._last_obs = self.training_env.reset()  # type: ignore[assignment]
        model._last_episode_starts = np.ones((self.training_env.num_envs,), dtype=bool)
        if model._vec_normalize_env is not None:
            model._last_original_obs = model._vec_normalize_env.get_original_obs()

    def _on_rollout_start(self) -> None:
        if self.schedule == "linear":
            self._set(self.linear_difficulty(self.model.num_timesteps))

    def _on_step(self) -> bool:
        if self.schedule != "success":
            return True
        dones = np.asarray(self.locals["dones"])
        finished = np.flatnonzero(dones[self._slots])
        if finished.size:
            infos = self.locals["infos"]
            for world in finished:
                info = infos[self._slots[world]]
                if "is_success" in info:
                    self.record_episode(int(world), bool(info["is_success"]), info.get("difficulty"))
        return True

    def _on_rollout_end(self) -> None:
        self.logger.record("hunt/difficulty", self.difficulty)
        if self.schedule == "success" and self.successes:
            self.logger.record("hunt/curriculum_success_rate", float(np.mean(self.successes)))
        self.model.curriculum_state = self.state_dict()
