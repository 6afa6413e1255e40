"""The training VecEnv: the hunting world through SuperSuit, with the fixes the stack needs.

:func:`make_vec_env` builds the stack prescribed by the architecture::

    USVHuntEnv (one world, N agents)
      -> supersuit.pettingzoo_env_to_vec_env_v1      (MarkovVectorEnv: one slot per agent)
      -> supersuit.concat_vec_envs_v1(num_cpus=0)    (ConcatVecEnv of n_envs world copies,
                                                      SB3VecEnvWrapper on top)
      -> HuntVecEnv                                  (this module: the fixes below)
      -> stable_baselines3 VecMonitor                (episode stats and hunting metrics)

giving ``n_envs * N`` slots; slot ``i`` is agent ``i % N`` of world copy ``i // N``.

:class:`HuntVecEnv` is a thin :class:`~stable_baselines3.common.vec_env.VecEnvWrapper` over
SuperSuit's ``SB3VecEnvWrapper``; it changes nothing on the step path except the dtype of
``dones``. What it fixes (SuperSuit 3.11, stable-baselines3 2.x):

- ``seed()``: SuperSuit's ``ConcatVecEnv`` has none, so ``PPO(seed=...)`` raises. Here
  ``seed(s)`` stores ``s`` and the next ``reset()`` calls ``ConcatVecEnv.reset(seed=s)``,
  which seeds world copy ``k`` with ``s + k`` (SB3's "one seed per env, incremented"
  semantics, per world rather than per slot: the slots of a world share its RNG).
  ``set_options()`` goes the same way (SB3VecEnvWrapper forwards it to the missing method too).
- ``get_attr`` / ``set_attr`` / ``env_method`` / ``env_is_wrapped``: missing from
  ``ConcatVecEnv``. They act on the raw :class:`USVHuntEnv` copies (kept in
  :attr:`HuntVecEnv.hunt_envs`); slot indices map to their world, and a method is called
  once per world, not once per slot (``env_method("set_difficulty", d)`` or
  :meth:`HuntVecEnv.set_difficulty` reach every world exactly once).
- ``dones``: SuperSuit returns a uint8 array; SB3 expects booleans.

Faster, same results: the world copies step together (:class:`StackedConcatVecEnv`,
:func:`~usvhunt_sb3.envs.usv_hunt.step_worlds`) and hand over stacked observation batches
(:class:`StackedMarkovVectorEnv`), instead of SuperSuit's per-copy, per-agent loops.

Verified, not changed: ``SB3VecEnvWrapper`` merges terminated and truncated into ``dones``;
the environment itself puts ``TimeLimit.truncated`` in every agent's info, and
``MarkovVectorEnv`` adds ``terminal_observation`` to every slot's info at the world's end,
so RecurrentPPO's time-limit bootstrapping works. ``ProcConcatVec`` (``num_cpus >= 2``)
returns malformed reset infos, hence ``num_cpus=0``. At a world's last step SuperSuit merges
the *reset* infos over the final ones (a failed USV's last ``active`` would read True); here
the final step's infos win.

With ``seed=None`` no seed is set: SuperSuit's copies are rebuilt by ``EzPickle`` and each
draws fresh OS entropy, so the worlds still differ (but runs are not reproducible).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper, VecMonitor
from stable_baselines3.common.vec_env.base_vec_env import VecEnvIndices, VecEnvObs, VecEnvStepReturn
from supersuit.vector.concat_vec_env import ConcatVecEnv
from supersuit.vector.markov_vector_wrapper import MarkovVectorEnv
from supersuit.vector.sb3_vector_wrapper import SB3VecEnvWrapper
from supersuit.vector.vector_constructors import vec_env_args

from .config import HuntConfig
from .envs.usv_hunt import StepResult, USVHuntEnv, step_worlds

__all__ = ["HUNT_INFO_KEYWORDS", "HuntVecEnv", "make_vec_env", "find_hunt_vec_env"]

#: Episode-end info keys copied into ``info["episode"]`` by VecMonitor (so ``model.ep_info_buffer`` has them).
HUNT_INFO_KEYWORDS: tuple[str, ...] = (
    "is_success",
    "completion_time",
    "captures",
    "collisions_total",
    "reward_per_step",
)


class StackedMarkovVectorEnv(MarkovVectorEnv):
    """SuperSuit's ``MarkovVectorEnv`` (what ``pettingzoo_env_to_vec_env_v1`` returns), taking
    the world's stacked observation batch instead of re-stacking it agent by agent.

    ``MarkovVectorEnv.concat_obs`` rebuilds the batch with gymnasium's recursive ``concatenate``
    into a fresh buffer every step (about 100 us at 12v6, a tenth of a world step). The hunting
    env keeps the batch it split into per-agent views (``last_observation_batch``); when the
    observations handed over are exactly those, a copy of the batch is the same result. Any
    other observations (another env, a wrapper in between) take SuperSuit's path.

    :param par_env: a PettingZoo ParallelEnv.
    :param black_death: as in SuperSuit.
    """

    def step(self, actions: np.ndarray) -> tuple[Any, np.ndarray, np.ndarray, np.ndarray, list[dict]]:
        """SuperSuit's step, through the world's batched :meth:`~USVHuntEnv.step_batch` when it has one.

        The per-agent dicts of the PettingZoo API (actions in, observations, rewards and flags out)
        cost about a fifth of a 12v6 world step; the batched call skips them and returns what
        ``MarkovVectorEnv.step`` would, with one difference: at an episode end the final step's
        infos win over the reset's (SuperSuit merges the reset infos over them, so a failed USV's
        ``active`` read True in its last info).

        :param actions: (N, 2) actions of the slots.
        :return: ``(observations, rewards, terminations, truncations, infos)`` as in SuperSuit.
        """
        env = self.batch_world()
        if env is None:
            return super().step(actions)
        return self.finish_step(env.step_batch(np.asarray(actions).reshape(len(env.possible_agents), -1)))

    def batch_world(self) -> USVHuntEnv | None:
        """The raw world when this env can take the batched path (no wrapper, all agents alive), else None."""
        env = self.par_env.unwrapped
        if not isinstance(env, USVHuntEnv) or env is not self.par_env or env.agents != env.possible_agents:
            return None
        return env

    def finish_step(
        self, result: StepResult, copy: bool = True
    ) -> tuple[Any, np.ndarray, np.ndarray, np.ndarray, list[dict]]:
        """SuperSuit's step return from a :meth:`~USVHuntEnv.step_batch` result (resetting at an episode end).

        :param result: ``(batch, rewards, terminated, truncated, infos)`` of the world's step.
        :param copy: copy the observation batch (the world keeps it as ``last_observation_batch``);
            False where the caller does not hand the batch on as it is (:class:`StackedConcatVecEnv`
            returns its stacked arrays, which only the worlds' read-only ``last_observation_batch``
            shares; its ``concat_obs`` shortcut never matches them, ``last[0]`` being None).
        """
        batch, rewards, done, truncated, infos = result
        n = len(infos)
        if done or truncated:
            for i, info in enumerate(infos):
                info["terminal_observation"] = {k: v[i] for k, v in batch.items()}
            observations, reset_infos = self.reset()
            infos = [{**reset, **info} for info, reset in zip(infos, reset_infos, strict=True)]
        else:
            observations = {key: value.copy() for key, value in batch.items()} if copy else batch
        return (
            observations,
            rewards.astype(np.float32),
            np.full(n, done, dtype=np.uint8),
            np.full(n, truncated, dtype=np.uint8),
            infos,
        )

    def concat_obs(self, obs_dict: dict[str, Any]) -> Any:
        """Stack per-agent observations in ``possible_agents`` order.

        :param obs_dict: ``{agent: observation}``.
        """
        last = getattr(self.par_env.unwrapped, "last_observation_batch", None)
        if last is not None and last[0] is obs_dict:
            return {key: value.copy() for key, value in last[1].items()}
        return super().concat_obs(obs_dict)


class StackedConcatVecEnv(ConcatVecEnv):
    """SuperSuit's ``ConcatVecEnv`` (what ``concat_vec_envs_v1(num_cpus=0)`` builds), stepping its
    hunting worlds together and joining Dict observations key by key.

    ``step`` hands every world copy to :func:`~usvhunt_sb3.envs.usv_hunt.step_worlds`, which shares
    the numpy calls of the step between the copies (physics, geometry, rewards, observations) with
    bit-identical results; other sub-envs take SuperSuit's path.

    ``ConcatVecEnv.concat_obs`` splits every world's batch into one dict per slot with
    gymnasium's ``iterate`` and stacks them all again (about 170 us per 12v6 world step); the
    worlds' batches are already arrays of shape ``(slots, ...)`` per key, so one
    ``np.concatenate`` per key gives the same result.

    :param vec_env_fns: constructors of the per-world vector envs.
    :param obs_space: unused (as in SuperSuit).
    :param act_space: unused (as in SuperSuit).
    """

    def step(self, actions: np.ndarray) -> tuple[Any, np.ndarray, np.ndarray, np.ndarray, list[dict]]:
        """SuperSuit's step, with the worlds' physics in one batch (:func:`~usvhunt_sb3.envs.usv_hunt.step_worlds`).

        ``ConcatVecEnv.step`` steps the world copies one after another and splits the actions slot by
        slot; here every world's actions are one slice of the array and the worlds move together.
        Any other sub-env (a wrapper in between, a finished world) takes SuperSuit's path.

        :param actions: (slots, 2) actions.
        :return: ``(observations, rewards, terminations, truncations, infos)`` as in SuperSuit.
        """
        worlds = [venv.batch_world() if isinstance(venv, StackedMarkovVectorEnv) else None for venv in self.vec_envs]
        if any(w is None for w in worlds) or not isinstance(actions, np.ndarray):
            return super().step(actions)
        # As SuperSuit's path, actions take the action space's dtype (float32) first.
        actions = np.asarray(actions, dtype=self.action_space.dtype)
        # The copies have the same slot count (ConcatVecEnv of one constructor): one slice per world.
        stacked, results = step_worlds(worlds, list(actions.reshape(len(worlds), -1, *actions.shape[1:])))
        # The stacked (W, N, ...) batches are the slots' observations already (fresh arrays every step,
        # shared only with each world's read-only last_observation_batch).
        observations = {k: stacked[k].reshape(-1, *stacked[k].shape[2:]) for k in self.observation_space.spaces}
        ended = [w for w, r in enumerate(results) if r[2] or r[3]]
        if ended:  # the terminal observations are views of the batch: reset observations go into a copy
            observations = {k: v.copy() for k, v in observations.items()}
        data = [venv.finish_step(r, copy=False) for venv, r in zip(self.vec_envs, results, strict=True)]
        for w in ended:
            n = len(worlds[w].possible_agents)
            for key, value in observations.items():
                value[w * n : (w + 1) * n] = data[w][0][key]
        return (
            observations,
            np.concatenate([d[1] for d in data]),
            np.concatenate([d[2] for d in data]),
            np.concatenate([d[3] for d in data]),
            [info for d in data for info in d[4]],
        )

    def concat_obs(self, observations: list[Any]) -> Any:
        """Join the worlds' observation batches.

        :param observations: one batch per world.
        """
        if isinstance(self.observation_space, gym.spaces.Dict):
            return {key: np.concatenate([obs[key] for obs in observations]) for key in self.observation_space.spaces}
        return super().concat_obs(observations)


class HuntVecEnv(VecEnvWrapper):
    """Thin wrapper over SuperSuit's SB3 VecEnv of hunting worlds: seeding and env access.

    :param venv: SuperSuit's ``SB3VecEnvWrapper`` (over a ``ConcatVecEnv``) whose world copies
        are ``hunt_envs``, in slot order.
    :param hunt_envs: the raw :class:`USVHuntEnv` of each world copy, in slot order.
    :raises ValueError: if the slot count is not ``len(hunt_envs) * N``.
    """

    def __init__(self, venv: VecEnv, hunt_envs: Sequence[USVHuntEnv]) -> None:
        if not hunt_envs:
            raise ValueError("hunt_envs must hold at least one USVHuntEnv")
        # Set before VecEnvWrapper.__init__: VecEnv.__init__ already calls get_attr("render_mode").
        self.hunt_envs: list[USVHuntEnv] = list(hunt_envs)
        self.n_worlds = len(self.hunt_envs)
        self.agents_per_world = len(self.hunt_envs[0].possible_agents)
        if venv.num_envs != self.n_worlds * self.agents_per_world:
            raise ValueError(
                f"venv has {venv.num_envs} slots, expected n_worlds * agents_per_world = "
                f"{self.n_worlds} * {self.agents_per_world}"
            )
        super().__init__(venv)
        #: First slot of every world copy (slot ``k * N``): one slot per world, to count world episodes.
        self.world_slots = np.arange(0, self.num_envs, self.agents_per_world)
        self._pending_seed: int | None = None
        self._pending_options: dict[str, Any] | None = None

    # ------------------------------------------------------------------ seeding and reset
    def seed(self, seed: int | None = None) -> list[int | None]:
        """Seed the world copies at the next :meth:`reset`: copy ``k`` gets ``seed + k``.

        :param seed: base seed; ``None`` draws one at random (as SB3's ``VecEnv.seed``).
        :return: the seed of each slot's world, one entry per slot.
        """
        if seed is None:
            # Legacy global RNG on purpose: as SB3, so that set_random_seed() makes it reproducible.
            seed = int(np.random.randint(0, np.iinfo(np.uint32).max, dtype=np.uint32))  # noqa: NPY002
        self._pending_seed = int(seed)
        return [self._pending_seed + w for w in self._worlds_of(range(self.num_envs))]

    def set_options(self, options: list[dict] | dict | None = None) -> None:
        """Reset options for the next :meth:`reset` (e.g. ``{"difficulty": 0.5}``), the same for every world.

        :param options: a dict, or one dict per slot (they must all be equal: SuperSuit's
            ``ConcatVecEnv`` passes one set of options to every copy).
        :raises ValueError: if the per-slot options differ.
        """
        if isinstance(options, list | tuple):
            if any(o != options[0] for o in options):
                raise ValueError("per-slot reset options must all be equal (every world copy gets the same)")
            options = options[0] if options else None
        self._pending_options = dict(options) if options else None

    def reset(self) -> VecEnvObs:
        """Reset every world copy (with the pending seed and options, if any).

        :return: the stacked observations of all slots.
        """
        seed, self._pending_seed = self._pending_seed, None
        options, self._pending_options = self._pending_options, None
        if seed is None and options is None:
            obs = self.venv.reset()
            self.reset_infos = list(self.venv.reset_infos)
        else:
            # SB3VecEnvWrapper.reset(seed) would call the missing ConcatVecEnv.seed(); call the
            # ConcatVecEnv directly, which resets copy k with seed + k.
            obs, infos = self.venv.venv.reset(seed=seed, options=options)
            self.venv.reset_infos = self.reset_infos = list(infos)
        return obs

    def step_wait(self) -> VecEnvStepReturn:
        """Finish the step: SuperSuit's result with boolean ``dones``.

        :return: ``(observations, rewards, dones, infos)``.
        """
        obs, rewards, dones, infos = self.venv.step_wait()
        return obs, rewards, np.asarray(dones, dtype=bool), infos

    # ------------------------------------------------------------------ env access
    def _worlds_of(self, indices: VecEnvIndices) -> list[int]:
        """World copy of each slot index."""
        out = []
        for i in self._get_indices(indices):
            if not -self.num_envs <= i < self.num_envs:
                raise IndexError(f"slot index {i} out of range for {self.num_envs} slots")
            out.append((i % self.num_envs) // self.agents_per_world)
        return out

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        """Attribute of the raw world behind each slot.

        :param attr_name: attribute name.
        :param indices: slot indices (default: all).
        :return: one value per slot.
        """
        return [getattr(self.hunt_envs[w], attr_name) for w in self._worlds_of(indices)]

    def has_attr(self, attr_name: str) -> bool:
        """Whether every raw world has the attribute (SuperSuit's VecEnv has no ``has_attr``).

        :param attr_name: attribute name.
        :return: True if all world copies have it.
        """
        return all(hasattr(env, attr_name) for env in self.hunt_envs)

    def get_images(self) -> Sequence[np.ndarray | None]:
        """One ``rgb_array`` frame per slot: the frame of the slot's world (SuperSuit has no ``get_images``).

        :return: per slot, its world's :meth:`USVHuntEnv.render` (``None`` unless ``render_mode="rgb_array"``).
        """
        frames = [env.render() if env.render_mode == "rgb_array" else None for env in self.hunt_envs]
        return [frames[w] for w in self._worlds_of(None)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        """Set an attribute on the raw world of each slot (once per world).

        :param attr_name: attribute name.
        :param value: new value.
        :param indices: slot indices (default: all).
        """
        for w in dict.fromkeys(self._worlds_of(indices)):
            setattr(self.hunt_envs[w], attr_name, value)

    def env_method(
        self, method_name: str, *method_args: Any, indices: VecEnvIndices = None, **method_kwargs: Any
    ) -> list[Any]:
        """Call a method of the raw worlds, once per world copy that the slots cover.

        :param method_name: method name.
        :param method_args: positional arguments.
        :param indices: slot indices (default: all).
        :param method_kwargs: keyword arguments.
        :return: one result per slot (slots of one world share its result).
        """
        worlds = self._worlds_of(indices)
        results = {
            w: getattr(self.hunt_envs[w], method_name)(*method_args, **method_kwargs) for w in dict.fromkeys(worlds)
        }
        return [results[w] for w in worlds]

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None) -> list[bool]:
        """The worlds are PettingZoo envs, never wrapped in a gymnasium wrapper.

        :param wrapper_class: wrapper class to test for.
        :param indices: slot indices (default: all).
        :return: False for every slot.
        """
        return [False for _ in self._get_indices(indices)]

    def set_difficulty(self, difficulty: float) -> None:
        """Set the curriculum difficulty of every world (takes effect at each world's next reset).

        :param difficulty: d in [0, 1].
        :raises ValueError: if ``difficulty`` is out of range.
        """
        for env in self.hunt_envs:
            env.set_difficulty(difficulty)


def find_hunt_vec_env(venv: VecEnv) -> HuntVecEnv | None:
    """The :class:`HuntVecEnv` inside a chain of VecEnv wrappers, if any.

    :param venv: a VecEnv, possibly wrapped (VecMonitor, VecNormalize, ...).
    :return: the HuntVecEnv, or None.
    """
    while venv is not None:
        if isinstance(venv, HuntVecEnv):
            return venv
        venv = getattr(venv, "venv", None) if isinstance(venv, VecEnvWrapper) else None
    return None


def make_vec_env(
    config: HuntConfig | str | None = None,
    n_envs: int = 1,
    seed: int | None = 0,
    monitor: bool = True,
    **overrides: Any,
) -> VecEnv:
    """SB3 VecEnv of ``n_envs`` hunting worlds, one slot per USV (``n_envs * N`` slots).

    :param config: a :class:`HuntConfig`, a scenario name such as ``"12v6"``, or None (defaults).
    :param n_envs: number of world copies (>= 1).
    :param seed: base seed, copy ``k`` is seeded with ``seed + k`` at the first reset; None: unseeded.
        A model's own ``seed`` (``PPO(..., seed=s)``) re-seeds it the same way.
    :param monitor: wrap in :class:`~stable_baselines3.common.vec_env.VecMonitor` recording
        :data:`HUNT_INFO_KEYWORDS` (so ``model.ep_info_buffer`` holds them; every slot counts
        as its own episode there).
    :param overrides: HuntConfig fields applied on top of ``config``.
    :return: the VecEnv (a VecMonitor over a :class:`HuntVecEnv` when ``monitor``).
    :raises ValueError: on ``n_envs < 1``, a negative seed, or a bad config/override.
    :raises TypeError: if ``config`` is of another type.
    """
    if isinstance(n_envs, bool) or not isinstance(n_envs, int | np.integer) or n_envs < 1:
        raise ValueError(f"n_envs must be an integer >= 1 (the number of world copies), got {n_envs!r}")
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0):
        raise ValueError(f"seed must be a non-negative integer or None, got {seed!r}")
    cfg = _resolve_config(config, overrides)

    template = USVHuntEnv(cfg)
    # = ss.concat_vec_envs_v1(markov, n_envs, num_cpus=0, base_class="stable_baselines3"): SuperSuit
    # copies the template n_envs times (cloudpickle, i.e. EzPickle's re-construction); our two
    # subclasses only take the observation stacking from arrays that are already stacked.
    markov = StackedMarkovVectorEnv(template)
    venv = SB3VecEnvWrapper(StackedConcatVecEnv(*vec_env_args(markov, int(n_envs))))
    template.close()
    hunt_envs = [markov.par_env for markov in venv.venv.vec_envs]
    vec: VecEnv = HuntVecEnv(venv, hunt_envs)
    if seed is not None:
        vec.seed(int(seed))
    if monitor:
        vec = VecMonitor(vec, info_keywords=HUNT_INFO_KEYWORDS)
    return vec


def _resolve_config(config: HuntConfig | str | None, overrides: dict[str, Any]) -> HuntConfig:
    if config is None:
        return HuntConfig.from_dict(overrides)
    if isinstance(config, str):
        return HuntConfig.from_scenario(config, **overrides)
    if isinstance(config, HuntConfig):
        return config.replace(**overrides) if overrides else config
    raise TypeError(f"config must be a HuntConfig, a scenario name like '12v6' or None, got {type(config).__name__}")
