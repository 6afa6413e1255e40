"""Versioned entry point of the hunting environment, as in PettingZoo's own envs.

``parallel_env(**kwargs)`` returns the ParallelEnv, ``env(**kwargs)`` its AEC conversion
with PettingZoo's standard wrappers, ``raw_env`` the class. Keyword arguments are those of
:class:`usvhunt_sb3.envs.usv_hunt.USVHuntEnv` (``config``, ``render_mode``, or any
:class:`usvhunt_sb3.config.HuntConfig` field).
"""

from __future__ import annotations

from typing import Any

from pettingzoo.utils import parallel_to_aec, wrappers
from pettingzoo.utils.env import AECEnv

from .usv_hunt import USVHuntEnv

__all__ = ["env", "parallel_env", "raw_env"]

raw_env = USVHuntEnv


def parallel_env(**kwargs: Any) -> USVHuntEnv:
    """The hunting world as a PettingZoo ParallelEnv.

    :param kwargs: ``config``, ``render_mode``, ``evader_strategy`` or HuntConfig fields.
    """
    return USVHuntEnv(**kwargs)


def env(**kwargs: Any) -> AECEnv:
    """The hunting world as a PettingZoo AEC env (with the standard order-enforcing wrappers).

    :param kwargs: as :func:`parallel_env`.
    """
    aec = parallel_to_aec(USVHuntEnv(**kwargs))
    aec = wrappers.OrderEnforcingWrapper(aec)
    return aec
