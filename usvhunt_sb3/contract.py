"""The observation contract shared by the environment, the extractors and the trainer.

A Dict observation holds *sets* and *flat* keys:

- a set is a key ``NAME`` with a ``Box(shape=(K, F))`` and a companion key
  ``NAME_mask`` with a ``Box(shape=(K,), low=0, high=1)``; rows whose mask is 0 are
  padding and must not influence any output;
- any other key is a flat vector that extractors pass through.

Keys that start with :data:`CRITIC_KEY_PREFIX` hold the centralised (global) state.
They exist for the critic during training only and never reach the actor.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from gymnasium import spaces

MASK_SUFFIX = "_mask"
CRITIC_KEY_PREFIX = "global_"


def is_critic_key(key: str) -> bool:
    """Whether ``key`` (a set, its mask, or a flat key) is critic-only.

    :param key: an observation key.
    :return: True for keys reserved for the centralised critic.
    """
    return key.startswith(CRITIC_KEY_PREFIX)


def actor_view(obs: Mapping[str, Any]) -> dict[str, Any]:
    """The keys of an observation dict that a decentralised actor may read (no critic-only key).

    :param obs: an observation dict (batched or not).
    :return: a new dict without the keys for which :func:`is_critic_key` holds.
    """
    return {k: v for k, v in obs.items() if not is_critic_key(k)}


def split_keys(observation_space: spaces.Dict) -> tuple[list[str], list[str]]:
    """Split the keys of a Dict space into set keys and flat keys, validating the contract.

    :param observation_space: a Dict observation space.
    :return: ``(set_keys, flat_keys)``; mask keys appear in neither list.
    :raises ValueError: if a mask has no set, a set has no matching mask, or shapes disagree.
    """
    if not isinstance(observation_space, spaces.Dict):
        raise TypeError(f"expected a gymnasium.spaces.Dict observation space, got {type(observation_space).__name__}")
    keys = list(observation_space.spaces.keys())
    set_keys: list[str] = []
    flat_keys: list[str] = []
    for key in keys:
        if key.endswith(MASK_SUFFIX):
            base = key[: -len(MASK_SUFFIX)]
            if base not in observation_space.spaces:
                raise ValueError(f"mask key {key!r} has no set key {base!r} in the observation space")
            continue
        space = observation_space.spaces[key]
        mask_key = key + MASK_SUFFIX
        if mask_key in observation_space.spaces:
            mask_space = observation_space.spaces[mask_key]
            if not isinstance(space, spaces.Box) or len(space.shape) != 2:
                raise ValueError(f"set key {key!r} must be a Box of shape (K, F), got {space}")
            if not isinstance(mask_space, spaces.Box) or mask_space.shape != space.shape[:1]:
                raise ValueError(
                    f"mask key {mask_key!r} must be a Box of shape ({space.shape[0]},) "
                    f"to match {key!r}, got {mask_space}"
                )
            set_keys.append(key)
        else:
            if not isinstance(space, spaces.Box):
                raise ValueError(f"flat key {key!r} must be a Box, got {type(space).__name__}")
            flat_keys.append(key)
    return set_keys, flat_keys


def select_keys(
    observation_space: spaces.Dict,
    exclude_keys: Sequence[str] | str = (),
    exclude_critic_keys: bool = False,
) -> tuple[list[str], list[str], list[str]]:
    """Keys an extractor reads after exclusions, validating the names to exclude.

    :param observation_space: a Dict observation space following the contract.
    :param exclude_keys: set or flat keys to ignore (a set's mask goes with it).
    :param exclude_critic_keys: also ignore every critic-only key (the actor's view).
    :return: ``(kept, set_keys, flat_keys)``: the kept keys sorted by name, and all set and
        flat keys of the space.
    :raises ValueError: on an unknown key name in ``exclude_keys``.
    """
    if isinstance(exclude_keys, str):  # a lone string would otherwise be read as characters
        exclude_keys = (exclude_keys,)
    set_keys, flat_keys = split_keys(observation_space)
    available = sorted(set_keys + flat_keys)
    unknown = sorted(set(exclude_keys) - set(available))
    if unknown:
        raise ValueError(
            f"unknown exclude_keys {unknown}; available keys: {available} "
            f"(exclude a set by its name, its {MASK_SUFFIX!r} key goes with it)"
        )
    excluded = set(exclude_keys)
    if exclude_critic_keys:
        excluded |= {k for k in available if is_critic_key(k)}
    return [k for k in available if k not in excluded], set_keys, flat_keys
