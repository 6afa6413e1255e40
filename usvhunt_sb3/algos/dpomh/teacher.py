"""Teacher labels for PPO: a rollout buffer that carries a scripted teacher's action per transition.

Used by :class:`~usvhunt_sb3.algos.dpomh.dpomh.DPOMHPPO` with ``bc_coef > 0``: after each rollout
the teacher labels the recorded observations in time order (so a stateful teacher such as the
heuristic, which remembers evaders it saw, sees each slot's history as it happened), and PPO's loss
gains ``bc_coef * ||mean action - teacher action||^2`` on the same minibatches.
"""

from __future__ import annotations

from collections.abc import Callable, Generator
from typing import Any

import numpy as np
from sb3_contrib.common.recurrent.buffers import RecurrentDictRolloutBuffer
from sb3_contrib.common.recurrent.type_aliases import RecurrentDictRolloutBufferSamples

from usvhunt_sb3.contract import is_critic_key

__all__ = ["TEACHER_KEY", "TeacherRolloutBuffer"]

#: Key under which a minibatch's ``observations`` carry the teacher's actions (no encoder reads it).
TEACHER_KEY = "__teacher_action__"


class TeacherRolloutBuffer(RecurrentDictRolloutBuffer):
    """sb3-contrib's recurrent Dict rollout buffer plus a ``(n_steps, n_envs, action_dim)`` array of
    teacher actions, padded like the actions into each minibatch (``observations[TEACHER_KEY]``).

    Arguments are :class:`~sb3_contrib.common.recurrent.buffers.RecurrentDictRolloutBuffer`'s.
    """

    def reset(self) -> None:
        """Clear the buffer (and the teacher labels)."""
        super().reset()
        self.teacher_actions = np.zeros((self.buffer_size, self.n_envs, self.action_dim), dtype=np.float32)
        self.labelled = False

    def label(self, teacher: Callable[..., np.ndarray]) -> None:
        """Fill the teacher actions, stepping through the stored observations in time order.

        :param teacher: batched ``teacher(actor_obs, episode_start=...) -> (n_envs, action_dim)``.
        """
        keys = [k for k in self.observations if not is_critic_key(k)]
        for t in range(self.buffer_size):
            obs = {k: self.observations[k][t] for k in keys}
            self.teacher_actions[t] = teacher(obs, episode_start=self.episode_starts[t] > 0.5)
        self.labelled = True

    def get(self, batch_size: int | None = None) -> Generator[RecurrentDictRolloutBufferSamples, None, None]:
        """Minibatches as the parent's, with the teacher actions among the observations.

        :param batch_size: transitions per minibatch (None: the whole buffer).
        """
        if not self.generator_ready:
            self.teacher_actions = self.swap_and_flatten(self.teacher_actions)
        yield from super().get(batch_size)

    def _get_samples(self, batch_inds: np.ndarray, env_change: np.ndarray, env: Any = None) -> Any:
        samples = super()._get_samples(batch_inds, env_change, env)
        if self.labelled:
            padded = self.pad(self.teacher_actions[batch_inds]).reshape(-1, self.action_dim)
            samples.observations[TEACHER_KEY] = padded
        return samples
