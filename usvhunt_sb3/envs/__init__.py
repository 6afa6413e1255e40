"""Environments: ``usv_hunt_v0`` (PettingZoo), registered as ``"usv_hunt_v0"``."""

from __future__ import annotations

from . import usv_hunt_v0
from .geometry import is_encircled, ring_gaps, wrap_angle
from .usv_hunt import USVHuntEnv

__all__ = ["usv_hunt_v0", "USVHuntEnv", "is_encircled", "ring_gaps", "wrap_angle", "register_envs", "ENV_ID"]


ENV_ID = "usvhunt/usv_hunt_v0"


def register_envs() -> None:
    """Register ``usvhunt/usv_hunt_v0`` (aec and parallel) in PettingZoo's registry; idempotent.

    Use it as ``pettingzoo.make("parallel", "usvhunt/usv_hunt_v0", n_usvs=6, n_evaders=3)``.
    Older PettingZoo releases without a registry are skipped silently.
    """
    try:
        from pettingzoo.env_registry import registration
    except ImportError:
        return
    for kind, entry in (("parallel", "parallel_env"), ("aec", "env")):
        registry = registration.parallel_registry if kind == "parallel" else registration.aec_registry
        if ENV_ID not in registry:
            registration.register(kind, ENV_ID, entry_point=f"usvhunt_sb3.envs.usv_hunt_v0:{entry}")


register_envs()
