"""Where a result came from: the command line, versions and machine, recorded next to it."""

from __future__ import annotations

import platform
import shlex
import subprocess
import sys
import time
from importlib import metadata
from pathlib import Path
from typing import Any

import usvhunt_sb3

_PACKAGES = ("numpy", "torch", "stable-baselines3", "sb3-contrib", "supersuit", "pettingzoo", "gymnasium")


def _git(root: Path, *args: str) -> str:
    return subprocess.run(
        ["git", "-C", str(root), *args], capture_output=True, text=True, timeout=5, check=True
    ).stdout.strip()


def git_commit() -> str | None:
    """The commit of the checkout the package was imported from, suffixed ``-dirty`` when its
    tracked files have local changes or the package and benchmark folders hold untracked files
    (a new script that the commit does not contain).

    :return: the commit id, or None when the package is not the top of a git checkout (a copy, or an
        install inside another repository, whose commit would not be the package's).
    """
    root = Path(__file__).resolve().parent.parent
    try:
        if Path(_git(root, "rev-parse", "--show-toplevel")).resolve() != root:
            return None
        commit = _git(root, "rev-parse", "HEAD")
        dirty = _git(root, "status", "--porcelain", "--untracked-files=no")
        dirty += _git(root, "status", "--porcelain", "--untracked-files=all", "--", "usvhunt_sb3", "benchmarks")
    except (OSError, subprocess.SubprocessError):
        return None
    return commit + ("-dirty" if dirty else "")


def run_metadata(argv: list[str] | None = None) -> dict[str, Any]:
    """Command line, package versions, machine and time of this run (for results JSON).

    :param argv: the command line to record (default: ``sys.argv``).
    :return: a JSON-serialisable dict with ``command``, ``cwd`` (where it ran), ``package_path``
        (the tree it imported: a worktree's script still imports an editable install's package
        unless PYTHONPATH says otherwise), ``package_version``, ``versions``, ``machine``,
        ``git_commit`` (of that tree), ``torch_threads`` and ``time``.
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
        "cwd": str(Path.cwd()),
        "package_path": str(Path(usvhunt_sb3.__file__).resolve().parent),
        "package_version": usvhunt_sb3.__version__,
        "versions": versions,
        "machine": platform.machine(),
        "git_commit": git_commit(),
        "torch_threads": torch.get_num_threads(),
        "time": time.strftime("%Y-%m-%dT%H:%M:%S"),
    }


def write_results(path: str | Path, **payload: Any) -> Path:
    """Write a results JSON: :func:`run_metadata` merged with ``payload``; creates the folder.

    :param path: output file.
    :param payload: the result fields (``records``, ratios, ...).
    :return: the path written.
    """
    import json

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({**run_metadata(), **payload}, indent=2))
    print(f"wrote {path}")
    return path


def read_records(paths: list[str | Path]) -> list[dict[str, Any]]:
    """The ``records`` of results JSON files written by :func:`write_results`, concatenated.

    :param paths: the files, in order.
    :return: every file's records, in file order.
    :raises FileNotFoundError: if a file does not exist.
    :raises ValueError: naming the file, if it is not JSON or has no ``records``.
    """
    import json

    records: list[dict[str, Any]] = []
    for name in paths:
        path = Path(name)
        if not path.is_file():
            raise FileNotFoundError(f"{str(name)!r}: no such file")
        try:
            records += json.loads(path.read_text())["records"]
        except (json.JSONDecodeError, KeyError, TypeError) as err:
            raise ValueError(f"{str(name)!r}: not a results JSON with 'records' ({err!r})") from err
    return records
