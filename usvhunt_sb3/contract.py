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


def _is_set_mask(key: str, names: Mapping[str, Any]) -> bool:
    """Whether ``key`` is the mask of a set in ``names`` (``NAME_mask`` next to ``NAME``)."""
    return key.endswith(MASK_SUFFIX) and key[: -len(MASK_SUFFIX)] in names


def _classify(names: Mapping[str, Any]) -> tuple[list[str], list[str]]:
    """Set keys (those with a ``NAME_mask`` beside them) and flat keys of ``names``, unvalidated."""
    keys = [k for k in names if not _is_set_mask(k, names)]
    return [k for k in keys if k + MASK_SUFFIX in names], [k for k in keys if k + MASK_SUFFIX not in names]


def split_keys(observation_space: spaces.Dict) -> tuple[list[str], list[str]]:
    """Split the keys of a Dict space into set keys and flat keys, validating the contract.

    A key ``NAME_mask`` is the mask of the set ``NAME`` when the space has a key ``NAME``; without
    one it is a flat key like any other (e.g. PettingZoo's ``action_mask``).

    :param observation_space: a Dict observation space.
    :return: ``(set_keys, flat_keys)``; the masks of sets appear in neither list.
    :raises ValueError: if a set or its mask has the wrong shape, or a flat key is not a Box.
    """
    if not isinstance(observation_space, spaces.Dict):
        raise TypeError(f"expected a gymnasium.spaces.Dict observation space, got {type(observation_space).__name__}")
    names = observation_space.spaces
    set_keys, flat_keys = _classify(names)
    for key in set_keys:
        space, mask_key = names[key], key + MASK_SUFFIX
        mask_space = names[mask_key]
        if not isinstance(space, spaces.Box) or len(space.shape) != 2:
            raise ValueError(f"set key {key!r} must be a Box of shape (K, F), got {space}")
        if not isinstance(mask_space, spaces.Box) or mask_space.shape != space.shape[:1]:
            raise ValueError(
                f"mask key {mask_key!r} must be a Box of shape ({space.shape[0]},) to match {key!r}, got {mask_space}"
            )
    for key in flat_keys:
        if not isinstance(names[key], spaces.Box):
            raise ValueError(
                f"flat key {key!r} must be a Box, got {type(names[key]).__name__} (exclude_keys=[{key!r}] ignores it)"
            )
    return set_keys, flat_keys


def select_keys(
    observation_space: spaces.Dict,
    exclude_keys: Sequence[str] | str | None = (),
    exclude_critic_keys: bool = False,
) -> tuple[list[str], list[str], list[str]]:
    """Keys an extractor reads after exclusions, validating the names to exclude.

    :param observation_space: a Dict observation space following the contract.
    :param exclude_keys: set or flat keys to ignore (a set's mask goes with it).
    :param exclude_critic_keys: also ignore every critic-only key (the actor's view).
    :return: ``(kept, set_keys, flat_keys)``: the kept keys sorted by name, and all set and
        flat keys of the space.
    :raises ValueError: on an unknown key name in ``exclude_keys``, or if a kept key breaks the
        contract (see :func:`split_keys`).
    """
    if exclude_keys is None:  # a YAML `exclude_keys:` with no value
        exclude_keys = ()
    if isinstance(exclude_keys, str):  # a lone string would otherwise be read as characters
        exclude_keys = (exclude_keys,)
    if not isinstance(observation_space, spaces.Dict):
        raise TypeError(f"expected a gymnasium.spaces.Dict observation space, got {type(observation_space).__name__}")
    names = observation_space.spaces
    set_keys, flat_keys = _classify(names)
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
    # Only what is read must follow the contract: an excluded key may be of any space (e.g. Discrete).
    read = {
        k: v
        for k, v in names.items()
        if k not in excluded and not (_is_set_mask(k, names) and k[: -len(MASK_SUFFIX)] in excluded)
    }
    split_keys(spaces.Dict(read))
    return [k for k in available if k not in excluded], set_keys, flat_keys
