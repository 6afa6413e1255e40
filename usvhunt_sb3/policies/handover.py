"""A hunt handover: the learned policy searches, the heuristic closes the ring where the fleet is thin.

With 6 of 12 USVs failing the shipped policy loses its last evaders for want of a third hunter
where one is seen: about 1.3 USVs are near such an evader, never the three a ring needs
(docs/results.md, sections 34 and 44), while it searches better than the heuristic (fewer of its
free evaders are lost, 0.38 against 0.76). The handover gives each USV that *sees an evader* and
*fewer than* ``min_friends`` *friends* the heuristic's action for that step, and every other USV
the policy's. With ``min_friends = 11`` at 12v6 a whole fleet that is still gathered keeps the
policy; once USVs fail (or spread), the hunters of an evader in view encircle it by the
heuristic's rule: join groups that still need hunters, spread over the far side, close the ring.

The heuristic runs on every USV at every step, taken or not, so that its evader memory follows the
episode. It reads only the USV's own observation, so the fleet stays decentralised. It is not
learned: a fleet run with it is "policy + handover", and results say so. With the switching guard
and ``min_friends = 11`` the shipped policy completes 0.543 of 600 fresh 12v6 episodes with 6 of 12
USVs failing (0.39 without the handover, the heuristic 0.42), but 0.502 over the 2,600 played since
(0.509 over all 3,200: about half, docs/results.md sections 47-49), and is level on whole fleets, at
24v12 and at 48v24 (section 46).

Usage::

    from usvhunt_sb3.evaluation import evaluate, load_model
    from usvhunt_sb3.policies.guard import add_separation_guard
    from usvhunt_sb3.policies.handover import add_hunt_handover
    from usvhunt_sb3.pretrained import pretrained_path

    model = add_separation_guard(load_model(pretrained_path(), config), config, 150.0, sparse=(50.0, 10.0, 11))
    model = add_hunt_handover(model, config, min_friends=11)
    evaluate(model, config, seeds=range(540000, 540100))

or ``python benchmarks/heuristic_oracle.py --policies pretrained --guard 150 --guard-sparse 50:10:11
--handover 11`` (the guard acts on the policy's actions; the heuristic's rows are its own).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper
from stable_baselines3.common.vec_env.base_vec_env import VecEnvObs, VecEnvStepReturn

from ..config import HuntConfig
from ..contract import actor_view
from .guard import check_min_friends
from .scripted import HeuristicPolicy

__all__ = ["HandoverVecEnv", "add_hunt_handover", "check_min_friends", "handover_label", "handover_rows"]


def handover_rows(obs: Mapping[str, np.ndarray], min_friends: int) -> np.ndarray:
    """The USVs whose action the heuristic gives: those that see an evader and fewer than ``min_friends`` friends.

    :param obs: batch-first observation dict with ``evaders_mask`` and ``friends_mask``.
    :param min_friends: the threshold, an integer >= 1.
    :return: (B,) bool.
    """
    sees, n_friends = _in_view(obs)
    return sees & (n_friends < min_friends)


def _in_view(obs: Mapping[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Whether each USV sees an evader (B,) and how many friends it sees (B,)."""
    return (np.asarray(obs["evaders_mask"]) > 0.5).any(axis=-1), (np.asarray(obs["friends_mask"]) > 0.5).sum(axis=-1)


def handover_label(min_friends: int) -> str:
    """The handover's name in result names: ``handover11``.

    :param min_friends: the threshold.
    """
    return f"handover{min_friends:d}"


class _Handover:
    """The per-step choice between the policy's actions and the heuristic's (shared by both wrappers)."""

    def __init__(self, config: HuntConfig, min_friends: int, heuristic: HeuristicPolicy | None) -> None:
        self.min_friends = check_min_friends(min_friends)
        self.heuristic = HeuristicPolicy(config) if heuristic is None else heuristic
        if not isinstance(self.heuristic, HeuristicPolicy):
            raise TypeError(f"heuristic must be a HeuristicPolicy, got {type(self.heuristic).__name__}")
        #: Active USV-steps and how many of them the heuristic gave (for the share in results).
        self.steps = self.taken = 0

    def choose(
        self, actions: np.ndarray, obs: Mapping[str, np.ndarray], episode_start: np.ndarray | None
    ) -> np.ndarray:
        # The heuristic steps on every row, so that its memory follows the episode either way.
        theirs = self.heuristic(obs, episode_start=episode_start)
        sees, n_friends = _in_view(obs)
        rows = sees & (n_friends < self.min_friends)  # handover_rows, from the masks read once
        # A failed USV's observation is all zeros; an active one at rest still sees its friends.
        active = (np.abs(np.asarray(obs["self"])).sum(axis=-1) > 0) | sees | (n_friends > 0)
        self.steps += int(active.sum())
        self.taken += int((rows & active).sum())
        out = np.asarray(actions, dtype=np.float32).copy()
        out[rows] = theirs[rows]
        return out

    @property
    def share(self) -> float:
        """The share of active USV-steps that took the heuristic's action (0 before any step)."""
        return self.taken / self.steps if self.steps else 0.0


class _HandoverCallable:
    """A batched callable policy with the handover on its actions (keeps ``reset`` working)."""

    def __init__(self, policy: Callable[..., np.ndarray], handover: _Handover) -> None:
        self.policy, self.handover = policy, handover

    def reset(self, *args: Any, **kwargs: Any) -> None:
        if hasattr(self.policy, "reset"):
            self.policy.reset(*args, **kwargs)
        self.handover.heuristic.reset()

    def seed(self, seed: Any = None) -> None:
        """Seed the wrapped policy, if it draws (evaluate seeds a random actor per episode)."""
        if callable(getattr(self.policy, "seed", None)):
            self.policy.seed(seed)

    def __call__(self, obs: Mapping[str, np.ndarray], *args: Any, **kwargs: Any) -> np.ndarray:
        return self.handover.choose(self.policy(obs, *args, **kwargs), obs, kwargs.get("episode_start"))


def add_hunt_handover(
    policy: Any, config: HuntConfig, min_friends: int = 11, heuristic: HeuristicPolicy | None = None
) -> Any:
    """Hand the hunt to the heuristic for USVs that see an evader and fewer than ``min_friends`` friends.

    Apply it after :func:`~usvhunt_sb3.policies.guard.add_separation_guard`: the guard then acts on
    the policy's actions only, and the heuristic's rows keep their own separation.

    :param policy: an SB3 model whose ``predict(obs, ..., episode_start=...)`` takes batch-first
        Dict observations (wrapped in place), or a batched callable ``obs -> (B, 2) actions``.
    :param config: the world's parameters.
    :param min_friends: a USV that observes fewer friends than this (and an evader) takes the
        heuristic's action; an integer >= 1. 11 at 12v6: every USV but the gathered whole fleet's.
    :param heuristic: the heuristic to hand over to (default: ``HeuristicPolicy(config)``).
    :return: the model (changed in place; ``policy.handover.share`` counts the heuristic's share of
        active USV-steps), or a new callable with the same ``handover`` attribute.
    :raises ValueError: on a ``min_friends`` out of range.
    :raises TypeError: on a policy that is neither, or a heuristic that is not a HeuristicPolicy.
    """
    handover = _Handover(config, min_friends, heuristic)
    if hasattr(policy, "predict"):
        original = policy.predict

        def predict(obs: Mapping[str, np.ndarray], *args: Any, **kwargs: Any) -> tuple[np.ndarray, Any]:
            actions, state = original(obs, *args, **kwargs)
            start = kwargs.get("episode_start")
            if start is None:  # SB3's predict takes state and episode_start by position too
                start = args[1] if len(args) > 1 else None
            return handover.choose(actions, obs, start), state

        policy.predict = predict
        policy.handover = handover
        return policy
    if callable(policy):
        wrapped = _HandoverCallable(policy, handover)
        wrapped.handover = handover
        return wrapped
    raise TypeError(f"policy must be an SB3 model or a callable obs -> actions, got {type(policy).__name__}")


class HandoverVecEnv(VecEnvWrapper):
    """The hunt handover in the loop: each step, the rows of :func:`handover_rows` step with the
    heuristic's action instead of the one given.

    PPO keeps the policy's own sampled actions and their log-probabilities, so training stays
    on-policy: on a handed-over row the world ignores that row's action, which then only adds noise
    to the gradient. The policy learns the rest of the hunt (search, approach, the gathered whole
    fleet) around the heuristic's rings, as it will be run with ``--handover K``. The heuristic reads
    each row's own observation (the critic's ``global_*`` keys are withheld) and steps on every row
    at every step, as in :func:`add_hunt_handover`.

    :param venv: a VecEnv of hunting worlds whose observations have ``evaders_mask``,
        ``friends_mask`` and ``self`` (e.g. :func:`~usvhunt_sb3.vec_env.make_vec_env`).
    :param config: the worlds' parameters.
    :param min_friends: the threshold K, an integer >= 1.
    :param heuristic: the heuristic handed over to (default: ``HeuristicPolicy(config)``).
    :raises ValueError: on a ``min_friends`` out of range.
    """

    def __init__(
        self, venv: VecEnv, config: HuntConfig, min_friends: int, heuristic: HeuristicPolicy | None = None
    ) -> None:
        super().__init__(venv)
        self.handover = _Handover(config, min_friends, heuristic)
        self._obs: dict[str, np.ndarray] | None = None
        self._starts = np.ones(self.num_envs, dtype=bool)

    def reset(self) -> VecEnvObs:
        """Reset the worlds (and the heuristic's memory) and keep their observations for the first step."""
        obs = self.venv.reset()
        self._obs = actor_view(obs)
        self._starts = np.ones(self.num_envs, dtype=bool)
        self.handover.heuristic.reset()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        """Step with ``actions``, the heuristic's on the handed-over rows.

        :param actions: (num_envs, 2) actions answering the last observations.
        :raises RuntimeError: before the first :meth:`reset`.
        """
        if self._obs is None:
            raise RuntimeError("HandoverVecEnv: reset() must come before the first step")
        self.venv.step_async(self.handover.choose(actions, self._obs, self._starts))

    def step_wait(self) -> VecEnvStepReturn:
        """Finish the step; where an episode ended the next observation starts a new one."""
        obs, rewards, dones, infos = self.venv.step_wait()
        self._obs = actor_view(obs)
        self._starts = np.asarray(dones, dtype=bool).copy()
        return obs, rewards, dones, infos
