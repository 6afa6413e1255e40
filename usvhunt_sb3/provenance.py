"""Where a result came from: the command line, versions and machine, recorded next to it."""

from __future__ import annotations

import platform
import shlex
import sys
import time
from importlib import metadata
from typing import Any

import usvhunt_sb3

_PACKAGES = ("numpy", "torch", "stable-baselines3", "sb3-contrib", "supersuit", "pettingzoo", "gymnasium")


def run_metadata(argv: list[str] | None = None) -> dict[str, Any]:
    """Command line, package versions, machine and time of this run (for results JSON).

    :param argv: the command line to record (default: ``sys.argv``).
    :return: a JSON-serialisable dict with ``command``, ``package_version``, ``versions``,
        ``machine``, ``torch_threads`` and ``time``.
    """
    import torch

    versions = {"python": platform.python_version()}
    for name in _PACKAGES:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = "not installed"
    args = sys.argv if argv is None else argv
    return {
        "command": " ".join(shlex.quote(a) for a in [sys.executable, *args]),
        "package_version": usvhunt_sb3.__version__,
        "versions": versions,
        "machine": platform.machine(),
        "torch_threads": torch.get_num_threads(),
        "time": time.strftime("%Y-%m-%dT%H:%M:%S"),
    }
