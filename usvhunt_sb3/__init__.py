"""usvhunt_sb3: cooperative multi-target hunting by USV fleets with multi-agent RL (DPOMH-PPO).

The public names are imported lazily, so that ``import usvhunt_sb3.envs`` does not pay for
torch and Stable-Baselines3::

    from usvhunt_sb3 import DPOMHPPO, FEBExtractor, HuntConfig, make_vec_env
"""

from __future__ import annotations

import importlib
from typing import Any

__version__ = "0.1.0"

_LAZY = {
    "HuntConfig": "usvhunt_sb3.config",
    "FEBExtractor": "usvhunt_sb3.extractors",
    "HistogramExtractor": "usvhunt_sb3.extractors",
    "MinimapExtractor": "usvhunt_sb3.extractors",
    "DPOMHPPO": "usvhunt_sb3.algos",
    "DPOMHPolicy": "usvhunt_sb3.algos",
    "make_vec_env": "usvhunt_sb3.vec_env",
    "HeuristicPolicy": "usvhunt_sb3.policies.scripted",
    "RandomPolicy": "usvhunt_sb3.policies.scripted",
    "is_encircled": "usvhunt_sb3.envs.geometry",
}

__all__ = ["__version__", *_LAZY]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'usvhunt_sb3' has no attribute {name!r}")
