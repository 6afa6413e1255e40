"""Teacher labels for PPO: a rollout buffer that carries a teacher's action per transition.

Used by :class:`~usvhunt_sb3.algos.dpomh.dpomh.DPOMHPPO` with ``bc_coef > 0``: after each rollout
the teacher labels the recorded observations in time order (so a stateful teacher such as the
heuristic, which remembers evaders it saw, or a recurrent :class:`ModelTeacher`, sees each slot's
history as it happened), and PPO's loss gains ``bc_coef * ||mean action - teacher action||^2`` on
the same minibatches.
"""

from __future__ import annotations

from collections.abc import Callable, Generator
from typing import Any

import numpy as np
from sb3_contrib.common.recurrent.buffers import RecurrentDictRolloutBuffer
from sb3_contrib.common.recurrent.type_aliases import RecurrentDictRolloutBufferSamples

from usvhunt_sb3.contract import is_critic_key
from usvhunt_sb3.envs.usv_hunt import observed_active
from usvhunt_sb3.policies.guard import check_separation, guard_actions

__all__ = ["TEACHER_ACTIVE_KEY", "TEACHER_KEY", "ModelTeacher", "TeacherRolloutBuffer"]

#: Key under which a minibatch's ``observations`` carry the teacher's actions (no encoder reads it).
TEACHER_KEY = "__teacher_action__"
#: Key of the rows whose USV was active (1) or failed (0): a failed USV's action is ignored, so its
#: teacher label is no signal (the heuristic would still chase its remembered evaders there).
TEACHER_ACTIVE_KEY = "__teacher_active__"


class TeacherRolloutBuffer(RecurrentDictRolloutBuffer):
    """sb3-contrib's recurrent Dict rollout buffer plus a ``(n_steps, n_envs, action_dim)`` array of
    teacher actions, padded like the actions into each minibatch (``observations[TEACHER_KEY]``),
    and whether each row's USV was active (``observations[TEACHER_ACTIVE_KEY]``, from
    :func:`~usvhunt_sb3.envs.usv_hunt.observed_active`; after :meth:`mark_active` or :meth:`label`, when
    some row is of a failed USV).

    Arguments are :class:`~sb3_contrib.common.recurrent.buffers.RecurrentDictRolloutBuffer`'s.
    """

    def reset(self) -> None:
        """Clear the buffer (and the teacher labels)."""
        super().reset()
        self.teacher_actions = np.zeros((self.buffer_size, self.n_envs, self.action_dim), dtype=np.float32)
        self.teacher_active = np.ones((self.buffer_size, self.n_envs), dtype=np.float32)
        self.labelled = False
        #: :meth:`mark_active` (or :meth:`label`) found failed USVs' rows in this rollout; the
        #: minibatches then carry ``TEACHER_ACTIVE_KEY``.
        self.active_known = False

    def mark_active(self) -> bool:
        """Fill whether each row's USV was active (without labels), for losses that skip failed USVs.

        :return: whether some row is of a failed USV.
        """
        self.teacher_active[:] = observed_active(self.observations, batch_ndim=2)  # (n_steps, n_envs)
        # Only then do minibatches carry the flags: without a failed row they would change nothing.
        self.active_known = bool((self.teacher_active < 0.5).any())
        return self.active_known

    def label(self, teacher: Callable[..., np.ndarray]) -> None:
        """Fill the teacher actions, stepping through the stored observations in time order.

        :param teacher: batched ``teacher(actor_obs, episode_start=...) -> (n_envs, action_dim)``.
        """
        keys = [k for k in self.observations if not is_critic_key(k)]
        for t in range(self.buffer_size):
            obs = {k: self.observations[k][t] for k in keys}
            self.teacher_actions[t] = teacher(obs, episode_start=self.episode_starts[t] > 0.5)
        self.mark_active()
        self.labelled = True

    def get(self, batch_size: int | None = None) -> Generator[RecurrentDictRolloutBufferSamples, None, None]:
        """Minibatches as the parent's, with the teacher actions among the observations.

        :param batch_size: transitions per minibatch (None: the whole buffer).
        """
        if not self.generator_ready:
            self.teacher_actions = self.swap_and_flatten(self.teacher_actions)
            self.teacher_active = self.swap_and_flatten(self.teacher_active)
        yield from super().get(batch_size)

    def _get_samples(self, batch_inds: np.ndarray, env_change: np.ndarray, env: Any = None) -> Any:
        samples = super()._get_samples(batch_inds, env_change, env)
        if self.labelled:
            padded = self.pad(self.teacher_actions[batch_inds]).reshape(-1, self.action_dim)
            samples.observations[TEACHER_KEY] = padded
        if self.active_known:
            samples.observations[TEACHER_ACTIVE_KEY] = self.pad_and_flatten(self.teacher_active[batch_inds])
        return samples


class ModelTeacher:
    """A saved policy as a batched teacher: its deterministic actions, optionally with the guard.

    With ``guard`` this is the guarded policy of :mod:`usvhunt_sb3.policies.guard` as a teacher: the
    teacher's actions are the model's own wherever no friend is within ``guard`` metres, so a student
    that starts from the same weights is taught only to keep apart (and held near its start).

    :param model: an SB3 model with ``predict`` (a recurrent one keeps its state across calls and
        resets it where ``episode_start``); it plays in evaluation mode (no dropout).
    :param config: the world's parameters (for the guard).
    :param guard: distance (m) of the separation guard on its actions; None: no guard.
    """

    def __init__(self, model: Any, config: Any, guard: float | None = None) -> None:
        self.model, self.config = model, config
        self.guard = None if guard is None else check_separation(guard, "guard")
        self._state: Any = None

    def reset(self, mask: np.ndarray | None = None) -> None:
        """Forget the recurrent state (every slot's: ``mask`` is ignored, the next call starts afresh)."""
        self._state = None

    def __call__(self, obs: dict[str, np.ndarray], episode_start: np.ndarray | None = None) -> np.ndarray:
        """Actions for a batch of actor observations (critic keys, which the actor never reads, are zeros).

        :param obs: batch-first actor observations.
        :param episode_start: (B,) bool, rows whose episode starts with this observation.
        :return: (B, action_dim) float32 actions.
        """
        b = len(next(iter(obs.values())))
        # Only the keys the model observes: a student's world may have more (e.g. the evader memory).
        full: dict[str, np.ndarray] = {}
        for key, space in self.model.observation_space.spaces.items():
            if key in obs:
                full[key] = obs[key]
            elif is_critic_key(key):
                full[key] = np.zeros((b, *space.shape), dtype=space.dtype)
            else:
                raise KeyError(f"the teacher model observes {key!r}, which the observations lack")
        starts = np.zeros(b, dtype=bool) if episode_start is None else np.asarray(episode_start, dtype=bool)
        if self._state is None:
            starts = np.ones(b, dtype=bool)
        actions, self._state = self.model.predict(full, state=self._state, episode_start=starts, deterministic=True)
        actions = np.asarray(actions, dtype=np.float32)
        if self.guard is not None:
            actions = guard_actions(actions, obs, self.config, self.guard)
        return actions
