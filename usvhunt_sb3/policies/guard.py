"""A separation guard: a hand-written safety filter on top of any policy's actions.

The learned policies collide about twenty times as often as the heuristic that taught them
(docs/results.md, sections 28 and 29): the collision-risk term of the reward only acts within a
few tens of metres, where a USV at 10 m/s that turns at 0.3 rad/s can no longer get clear. With
R = 150 m the shipped policy collides 0.005 times per 12v6 episode instead of 1.21 (the heuristic:
0.06), as often successful and 7 s sooner, over 600 fresh episodes; but with 6 of 12 USVs failing
it completes 0.33 of the episodes instead of 0.49 (section 29). The
guard adds to each USV's action the heuristic's separation push (:func:`separation_push`): away
from every friend it observes closer than ``separation``, linearly stronger towards contact. It
reads only the USV's own observation (friends within ``d_comm``), so the guarded policy stays
decentralised. It is not learned: a fleet run with it is "policy + guard", and results say so.

With a look-ahead ``horizon`` T > 0 each friend counts at the closest it would come within T s at
its present relative velocity (:func:`predicted_separation_push`): a friend on a collision course
pushes early, one that keeps its distance only if already within R. R = 50 m with T = 10 s removes
most collisions too (0.00-0.05 per episode) and keeps the broken fleet's completions (0.49 with
6 of 12 failing on 10000+, where 150 m gives 0.33), but is 11 s slower than 150 m on a whole fleet
(docs/results.md, section 30). ``sparse = (R, T, K)`` gives a USV that sees fewer than K friends
the guard of R m with a T s look-ahead instead: ``(50, 10, 11)`` under a 150 m guard (12v6) is level
with the 150 m guard on whole fleets and with the look-ahead guard with 6 of 12 failing, +0.08
success over the 150 m guard there (section 32).

Usage::

    from usvhunt_sb3.evaluation import evaluate, load_model
    from usvhunt_sb3.policies.guard import add_separation_guard
    from usvhunt_sb3.pretrained import pretrained_path

    model = add_separation_guard(load_model(pretrained_path(), config), config, separation=150.0)
    evaluate(model, config, seeds=range(10000, 10100))

or ``python benchmarks/heuristic_oracle.py --policies pretrained --guard 150`` (``--guard 50
--guard-horizon 10`` for the look-ahead guard; ``benchmarks/compare.py --guard R`` guards every
trained method of a comparison).

**In the loop.** :class:`ActionGuardVecEnv` guards every action a VecEnv steps with, so that PPO
trains on the guarded fleet's episodes (the ``action_guard`` hyperparameter of
:mod:`usvhunt_sb3.zoo`). The guard is a deterministic function of the USV's observation and its
action, so to the policy it is part of the world's dynamics: the action PPO samples, and its
log-probability, stay the policy's own, and the training stays on-policy. A policy trained so
should be evaluated with the same guard (its run's ``config.yml`` records it).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper
from stable_baselines3.common.vec_env.base_vec_env import VecEnvObs, VecEnvStepReturn

from ..config import HuntConfig
from .scripted import separation_push

__all__ = [
    "ActionGuardVecEnv",
    "add_separation_guard",
    "apply_push",
    "check_action_guard",
    "check_guard_options",
    "check_horizon",
    "check_min_friends",
    "check_sparse",
    "check_separation",
    "guard_actions",
    "guard_label",
    "parse_sparse_guard",
    "predicted_separation_push",
]


def check_separation(separation: float, name: str = "separation") -> float:
    """``separation`` as a float if it is a positive finite distance.

    :param separation: the guard's distance (m).
    :param name: the field named in the error.
    :raises ValueError: otherwise, naming ``name`` and the allowed range.
    """
    if not (np.isfinite(separation) and separation > 0):
        raise ValueError(f"{name}={separation} is out of range: allowed (0, inf) metres")
    return float(separation)


def check_horizon(horizon: float, name: str = "horizon") -> float:
    """``horizon`` as a float if it is a finite time >= 0.

    :param horizon: the guard's look-ahead (s).
    :param name: the field named in the error.
    :raises ValueError: otherwise, naming ``name`` and the allowed range.
    """
    if not (np.isfinite(horizon) and horizon >= 0):
        raise ValueError(f"{name}={horizon} is out of range: allowed [0, inf) seconds")
    return float(horizon)


def check_min_friends(min_friends: Any, name: str = "min_friends") -> int:
    """``min_friends`` as an int if it is a whole number >= 1 (a threshold of friends in view:
    the sparse guard's, the hunt handover's).

    :param min_friends: the threshold.
    :param name: the field named in the error.
    :raises ValueError: otherwise, naming ``name`` and the allowed range.
    """
    try:
        whole = not isinstance(min_friends, bool) and int(min_friends) == min_friends
    except (TypeError, ValueError, OverflowError):  # NaN, inf, a string
        whole = False
    if not whole or min_friends < 1:
        raise ValueError(f"{name}={min_friends!r} is out of range: allowed integers >= 1")
    return int(min_friends)


#: A second guard for USVs that see few friends: (separation m, horizon s, min_friends). A USV that
#: observes fewer than ``min_friends`` friends is guarded by it instead of the first.
SparseGuard = tuple[float, float, int]


def check_sparse(sparse: SparseGuard | None, name: str = "sparse") -> SparseGuard | None:
    """``sparse`` as ``(float, float, int)`` if each of its parts is in range, or None.

    :param sparse: ``(separation, horizon, min_friends)`` or None.
    :param name: the field named in the errors.
    :raises ValueError: on a part out of range (``min_friends`` must be an integer >= 1), naming it.
    """
    if sparse is None:
        return None
    try:
        parts = len(sparse)
    except TypeError:  # a number, not a triple
        parts = -1
    if parts != 3:
        raise ValueError(f"{name}={sparse!r} must be (separation, horizon, min_friends)")
    separation, horizon, min_friends = sparse
    min_friends = check_min_friends(min_friends, f"{name} min_friends")
    separation = check_separation(separation, f"{name} separation")
    return separation, check_horizon(horizon, f"{name} horizon"), min_friends


def parse_sparse_guard(text: str) -> SparseGuard:
    """``--guard-sparse R:T:K`` as ``(R, T, K)``; the ranges are checked by :func:`check_sparse`.

    :param text: three numbers separated by colons, e.g. ``50:10:8``.
    :raises argparse.ArgumentTypeError: on another form (argparse reports it as a usage error).
    """
    import argparse

    parts = text.split(":")
    try:
        if len(parts) != 3:
            raise ValueError
        return float(parts[0]), float(parts[1]), int(parts[2])
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not R:T:K (metres, seconds, friends), e.g. 50:10:8") from None


def guard_label(separation: float, horizon: float = 0.0, sparse: SparseGuard | None = None) -> str:
    """The guard's name in result names and file names: ``guard150``, ``guard50h10``,
    ``guard150_below8_guard50h10`` (with a ``sparse`` guard for USVs that see fewer than 8 friends).

    :param separation: the guard's distance (m).
    :param horizon: its look-ahead (s); 0 adds nothing.
    :param sparse: the guard of USVs that see few friends, or None.
    """
    label = f"guard{separation:g}" + (f"h{horizon:g}" if horizon else "")
    if sparse is not None:
        label += f"_below{sparse[2]}_" + guard_label(sparse[0], sparse[1])
    return label


def check_guard_options(separation: float | None, horizon: float = 0.0, sparse: SparseGuard | None = None) -> None:
    """Check a command line's ``--guard R``, ``--guard-horizon T`` and ``--guard-sparse R:T:K``.

    :param separation: ``--guard`` (m), or None for no guard.
    :param horizon: ``--guard-horizon`` (s).
    :param sparse: ``--guard-sparse`` as a tuple, or None.
    :raises ValueError: naming the option and its allowed range, or a horizon or a sparse guard
        without a guard.
    """
    if separation is None:
        if horizon:
            raise ValueError(f"--guard-horizon={horizon} needs a guard: give --guard R as well")
        if sparse is not None:
            raise ValueError("--guard-sparse needs a guard: give --guard R as well")
        return
    check_separation(separation, "--guard")
    check_horizon(horizon, "--guard-horizon")
    check_sparse(sparse, "--guard-sparse")


def predicted_separation_push(
    obs: Mapping[str, np.ndarray], config: HuntConfig, separation: float, horizon: float
) -> np.ndarray:
    """The separation push of the friends' *predicted* distances: each friend counts at the closest
    it would come within ``horizon`` seconds at the present relative velocity.

    A friend that keeps its distance (a ring moving together) pushes as in :func:`separation_push`;
    one on a collision course pushes before it is close. The push points away from the friend's
    present position, with the strength of :func:`separation_push` at the predicted distance.
    ``horizon`` 0 is :func:`separation_push` itself.

    :param obs: batch-first observation dict with the keys ``friends`` and ``friends_mask`` (the
        friends' columns 1-2 relative position / d_comm, 4-5 velocity difference / (2 v_max)).
    :param config: the world's parameters.
    :param separation: the distance (m) below which friends repel, > 0.
    :param horizon: look-ahead (s), >= 0.
    :return: (B, 2) push vectors in the USVs' own frame, in units of v_max.
    """
    if horizon == 0.0:
        return separation_push(obs, config, separation)
    fr, fr_mask = obs["friends"], obs["friends_mask"] > 0.5
    rel = fr[..., 1:3].astype(np.float64) * config.d_comm  # friend minus self (m)
    dist = np.maximum(fr[..., 0].astype(np.float64) * config.d_comm, 1e-3)
    vel = fr[..., 4:6].astype(np.float64) * (2.0 * config.usv_v_max)  # friend's velocity minus own (m/s)
    speed2 = (vel * vel).sum(-1)
    t_close = np.clip(-(rel * vel).sum(-1) / np.maximum(speed2, 1e-9), 0.0, horizon)
    closest = np.hypot(*np.moveaxis(rel + vel * t_close[..., None], -1, 0))
    push = np.clip((separation - closest) / separation, 0.0, 1.0) * fr_mask
    return -(push[..., None] * rel / dist[..., None]).sum(1)


def guard_actions(
    actions: np.ndarray,
    obs: Mapping[str, np.ndarray],
    config: HuntConfig,
    separation: float,
    horizon: float = 0.0,
    sparse: SparseGuard | None = None,
) -> np.ndarray:
    """``actions`` plus the separation push, the result kept in the unit disc.

    A row that no friend pushes (none within ``separation`` now or, with ``horizon`` > 0, at its
    closest within ``horizon`` s) is returned unchanged (bit for bit); the others as in
    :func:`apply_push`. With ``sparse = (R, T, K)`` a USV that observes fewer than K friends is
    pushed by the guard of R m and T s instead (its push alone decides whether the row changes).

    :param actions: (B, 2) actions, desired velocities over v_max.
    :param obs: the batch-first observations the actions answer (keys ``friends``, ``friends_mask``).
    :param config: the world's parameters.
    :param separation: distance (m) below which friends repel, > 0.
    :param horizon: look-ahead (s) of the friends' distances (:func:`predicted_separation_push`);
        0 (the default): their present distances (:func:`separation_push`).
    :param sparse: ``(separation, horizon, min_friends)`` of the guard of USVs that see fewer than
        ``min_friends`` friends, or None (one guard for all).
    :return: (B, 2) float32 actions.
    :raises ValueError: on a ``separation`` that is not a positive finite number, a negative
        ``horizon``, or a ``sparse`` part out of range.
    """
    check_separation(separation)
    check_horizon(horizon)
    sparse = check_sparse(sparse)
    push = predicted_separation_push(obs, config, separation, horizon)
    if sparse is not None:
        few = (obs["friends_mask"] > 0.5).sum(-1) < sparse[2]
        if few.any():
            push = np.where(few[:, None], predicted_separation_push(obs, config, sparse[0], sparse[1]), push)
    return apply_push(actions, push)


def apply_push(actions: np.ndarray, push: np.ndarray) -> np.ndarray:
    """``actions`` plus a separation ``push``, the result kept in the unit disc (the core of
    :func:`guard_actions`, for guards that compute their push another way).

    A row whose push is zero is returned unchanged (bit for bit); another is first scaled to the
    speed the world would command (norm at most 1), pushed, then scaled back into the unit disc if
    the push took it out.

    :param actions: (B, 2) actions, desired velocities over v_max.
    :param push: (B, 2) push vectors in units of v_max, e.g. from :func:`predicted_separation_push`.
    :return: (B, 2) float32 actions.
    """
    actions = np.asarray(actions, dtype=np.float32)
    pushed = np.any(push != 0.0, axis=1)
    if not pushed.any():
        return actions
    a = actions[pushed].astype(np.float64)
    a /= np.maximum(np.hypot(a[:, 0], a[:, 1]), 1.0)[:, None]
    a += push[pushed]
    a /= np.maximum(np.hypot(a[:, 0], a[:, 1]), 1.0)[:, None]
    out = actions.copy()
    out[pushed] = a
    return out


def add_separation_guard(
    policy: Any, config: HuntConfig, separation: float, horizon: float = 0.0, sparse: SparseGuard | None = None
) -> Any:
    """Guard a policy: an SB3 model (its ``predict`` is wrapped, in place) or a batched callable.

    :param policy: an SB3 model whose ``predict(obs, ...)`` takes batch-first Dict observations,
        or a callable ``obs -> (B, 2) actions`` such as :class:`HeuristicPolicy`.
    :param config: the world's parameters.
    :param separation: distance (m) below which friends repel, > 0 (the heuristic's is 250).
    :param horizon: look-ahead (s) of the friends' distances, >= 0 (0: their present distances).
    :param sparse: ``(separation, horizon, min_friends)``: the guard of USVs that see fewer than
        ``min_friends`` friends (:func:`guard_actions`), or None.
    :return: the model (changed in place), or a new callable for a callable.
    :raises ValueError: on a ``separation``, ``horizon`` or ``sparse`` out of range.
    :raises TypeError: on a policy that is neither.
    """
    check_separation(separation)
    check_horizon(horizon)
    sparse = check_sparse(sparse)
    if hasattr(policy, "predict"):
        original = policy.predict

        def predict(obs: Mapping[str, np.ndarray], *args: Any, **kwargs: Any) -> tuple[np.ndarray, Any]:
            actions, state = original(obs, *args, **kwargs)
            return guard_actions(actions, obs, config, separation, horizon, sparse), state

        policy.predict = predict
        return policy
    if callable(policy):
        return _GuardedCallable(policy, config, separation, horizon, sparse)
    raise TypeError(f"policy must be an SB3 model or a callable obs -> actions, got {type(policy).__name__}")


class _GuardedCallable:
    """A batched callable policy with the guard on its actions (keeps ``reset`` working)."""

    def __init__(
        self,
        policy: Callable[..., np.ndarray],
        config: HuntConfig,
        separation: float,
        horizon: float = 0.0,
        sparse: SparseGuard | None = None,
    ) -> None:
        self.policy, self.config, self.separation, self.horizon = policy, config, separation, horizon
        self.sparse = sparse

    def reset(self, *args: Any, **kwargs: Any) -> None:
        if hasattr(self.policy, "reset"):
            self.policy.reset(*args, **kwargs)

    def seed(self, seed: Any = None) -> None:
        """Seed the wrapped policy, if it draws (evaluate seeds a random actor per episode)."""
        if callable(getattr(self.policy, "seed", None)):
            self.policy.seed(seed)

    def __call__(self, obs: Mapping[str, np.ndarray], *args: Any, **kwargs: Any) -> np.ndarray:
        actions = self.policy(obs, *args, **kwargs)
        return guard_actions(actions, obs, self.config, self.separation, self.horizon, self.sparse)


#: The keys of an ``action_guard`` section (``separation`` is required; ``horizon`` defaults to 0, ``sparse`` to null).
ACTION_GUARD_KEYS = ("separation", "horizon", "sparse")


def check_action_guard(section: Mapping[str, Any] | None, name: str = "action_guard") -> dict[str, Any] | None:
    """An ``action_guard`` section, checked and completed: ``{"separation": R, "horizon": T,
    "sparse": [R2, T2, K] or None}``, or None for no guard.

    :param section: a mapping with ``separation`` (m, > 0) and optionally ``horizon`` (s, >= 0; 0 by
        default) and ``sparse`` (``[R, T, K]`` or null), as the arguments of :func:`guard_actions`.
    :param name: the section's name in the errors.
    :raises ValueError: on an unknown key, a missing ``separation`` or a value out of range, naming
        the field and its allowed range.
    """
    if section is None:
        return None
    if not isinstance(section, Mapping):
        raise ValueError(f"{name} must be a mapping with the keys {list(ACTION_GUARD_KEYS)} or null, got {section!r}")
    unknown = sorted(set(section) - set(ACTION_GUARD_KEYS))
    if unknown:
        raise ValueError(f"{name}: unknown key(s) {unknown}; valid keys: {list(ACTION_GUARD_KEYS)}")
    if section.get("separation") is None:
        raise ValueError(f"{name}.separation is required: the guard's distance (m), allowed (0, inf)")

    def number(key: str, value: Any) -> float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ValueError(f"{name}.{key} must be a number, got {value!r}")
        return float(value)

    separation = check_separation(number("separation", section["separation"]), f"{name}.separation")
    horizon = check_horizon(number("horizon", section.get("horizon", 0.0)), f"{name}.horizon")
    sparse = section.get("sparse")
    if sparse is not None:
        if isinstance(sparse, str) or not isinstance(sparse, list | tuple):
            raise ValueError(f"{name}.sparse must be [separation, horizon, min_friends] or null, got {sparse!r}")
        sparse = list(check_sparse(tuple(sparse), f"{name}.sparse"))
    return {"separation": separation, "horizon": horizon, "sparse": sparse}


class ActionGuardVecEnv(VecEnvWrapper):
    """The separation guard in the loop: each step's actions are guarded (:func:`guard_actions`)
    with the observations they answer, the last ones this VecEnv returned.

    :param venv: a VecEnv of hunting worlds whose observations have ``friends`` and ``friends_mask``
        (e.g. :func:`~usvhunt_sb3.vec_env.make_vec_env`).
    :param config: the worlds' parameters.
    :param separation: the guard's distance (m), > 0.
    :param horizon: its look-ahead (s), >= 0.
    :param sparse: ``(separation, horizon, min_friends)`` of the guard of USVs that see fewer than
        ``min_friends`` friends, or None.
    :raises ValueError: on a value out of range.
    """

    def __init__(
        self,
        venv: VecEnv,
        config: HuntConfig,
        separation: float,
        horizon: float = 0.0,
        sparse: SparseGuard | None = None,
    ) -> None:
        super().__init__(venv)
        self.config = config
        self.separation = check_separation(separation)
        self.horizon = check_horizon(horizon)
        self.sparse = check_sparse(None if sparse is None else tuple(sparse))
        self._obs: Any = None

    def reset(self) -> VecEnvObs:
        """Reset the worlds and keep their observations for the first step's guard."""
        self._obs = self.venv.reset()
        return self._obs

    def step_async(self, actions: np.ndarray) -> None:
        """Step with the guarded ``actions``.

        :param actions: (num_envs, 2) actions answering the last observations.
        :raises RuntimeError: before the first :meth:`reset`.
        """
        if self._obs is None:
            raise RuntimeError("ActionGuardVecEnv: reset() must come before the first step")
        self.venv.step_async(guard_actions(actions, self._obs, self.config, self.separation, self.horizon, self.sparse))

    def step_wait(self) -> VecEnvStepReturn:
        """Finish the step and keep its observations (those of the next episode where one ended)."""
        obs, rewards, dones, infos = self.venv.step_wait()
        self._obs = obs
        return obs, rewards, dones, infos
