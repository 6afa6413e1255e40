"""Pretrained policies shipped with the package.

``dpomh_12v6``: DPOMH-PPO trained on 12v6 (behaviour-cloning warm start from the heuristic, then
PPO, continuations, and means of weights by :mod:`usvhunt_sb3.averaging`: since 2026-12-15 the mean of
two tail averages, A_HS1 and its continuation with the 250 m teacher); how it was
trained and what it scores are in ``docs/results.md`` and in the JSON file next
to the weights. Load it for any fleet size::

    from usvhunt_sb3.evaluation import load_model
    from usvhunt_sb3.pretrained import pretrained_path

    model = load_model(pretrained_path("dpomh_12v6"), "24v12")
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

__all__ = ["PRETRAINED_DIR", "available", "export_policy", "fresh_optimiser", "pretrained_path", "pretrained_info"]

#: Folder of the shipped ``<name>.zip`` weights and ``<name>.json`` reports.
PRETRAINED_DIR = Path(__file__).resolve().parent


def available() -> list[str]:
    """Names of the shipped policies."""
    return sorted(p.stem for p in PRETRAINED_DIR.glob("*.zip"))


def pretrained_path(name: str = "dpomh_12v6") -> Path:
    """Path of a shipped policy's zip (load it with :func:`usvhunt_sb3.evaluation.load_model`).

    :param name: a name from :func:`available`.
    :raises FileNotFoundError: naming the shipped policies, if ``name`` is not one of them.
    """
    path = PRETRAINED_DIR / f"{name}.zip"
    if not path.is_file():
        raise FileNotFoundError(f"no pretrained policy {name!r} in {PRETRAINED_DIR}; shipped: {available()}")
    return path


def pretrained_info(name: str = "dpomh_12v6") -> dict[str, Any]:
    """The training and evaluation record shipped with a policy (``<name>.json``).

    :param name: a name from :func:`available`.
    """
    pretrained_path(name)
    info = PRETRAINED_DIR / f"{name}.json"
    return json.loads(info.read_text()) if info.is_file() else {}


def fresh_optimiser(model: Any) -> None:
    """Give ``model.policy`` a new optimiser of its class, learning rate and settings (for
    DPOMHPPO, Adam's ``eps`` 1e-5 from ``optimizer_kwargs``), without moments.

    :param model: a loaded SB3 model (its ``policy`` has ``optimizer``, ``optimizer_class`` and
        ``optimizer_kwargs``).
    """
    policy = model.policy
    kwargs = dict(getattr(policy, "optimizer_kwargs", None) or {})
    kwargs["lr"] = policy.optimizer.param_groups[0]["lr"]
    policy.optimizer = policy.optimizer_class(policy.parameters(), **kwargs)


def export_policy(source: str | Path, destination: str | Path) -> Path:
    """Write a trained model for shipping: the same policy without the optimiser's state.

    Adam keeps two moments per weight, about twice the size of the weights; a shipped policy
    does not need them (a model that resumes training starts a fresh optimiser). The weights,
    hyperparameters and observation space are kept, so the exported model acts identically.

    :param source: a saved :class:`~usvhunt_sb3.algos.DPOMHPPO` model (zip, ``path`` without
        ``.zip`` or a run directory).
    :param destination: the zip to write.
    :return: the path written.
    :raises FileNotFoundError: if ``source`` is not a saved model.
    """
    from usvhunt_sb3.algos import DPOMHPPO
    from usvhunt_sb3.evaluation import resolve_checkpoint

    model = DPOMHPPO.load(resolve_checkpoint(source), device="cpu")  # its own observation space, as saved
    fresh_optimiser(model)
    destination = Path(destination)
    destination.parent.mkdir(parents=True, exist_ok=True)
    model.save(destination)
    return destination if destination.suffix == ".zip" else destination.with_suffix(destination.suffix + ".zip")
