"""Evader strategies (paper 3.3), pluggable by name.

A strategy is a callable ``(view: EvaderView) -> (v_exp, psi_exp)`` over the world state;
the evaders then move with the same kinematics and tracking controller as the USVs.
Register new ones with :func:`register_evader_strategy` and select them with
``HuntConfig(evader_strategy=NAME)``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

__all__ = [
    "EvaderView",
    "EvaderStrategy",
    "apf_strategy",
    "get_evader_strategy",
    "is_batched_strategy",
    "register_evader_strategy",
]


@dataclass(frozen=True)
class EvaderView:
    """What a strategy may read (one world; a batched strategy gets a leading world axis ``W``).

    :param evader_xy: (M, 2) evader positions.
    :param evader_psi: (M,) evader headings.
    :param active_evaders: (M,) bool, not yet captured.
    :param usv_xy: (N, 2) USV positions.
    :param active_usvs: (N,) bool, not failed.
    :param v_max: current evader speed limit (curriculum applied); for a batch of worlds with
        different limits, a ``(W, 1)`` array.
    :param d_threat: threat-detection radius (m).
    """

    evader_xy: np.ndarray
    evader_psi: np.ndarray
    active_evaders: np.ndarray
    usv_xy: np.ndarray
    active_usvs: np.ndarray
    v_max: float
    d_threat: float


EvaderStrategy = Callable[[EvaderView], tuple[np.ndarray, np.ndarray]]


def apf_strategy(view: EvaderView) -> tuple[np.ndarray, np.ndarray]:
    """Artificial potential field: flee the USVs within the threat radius.

    ``u_m = sum_i (p_m - p_i) / ||p_m - p_i||^2`` over active USVs within ``d_threat``;
    with any threat the evader runs at ``v_max`` along ``atan2(u_m)``, with none it keeps
    its heading at half speed. Captured evaders are handled by the environment.

    :param view: the world state.
    :return: ``(v_exp, psi_exp)``, each (M,).
    """
    # Components kept apart: at these sizes (M x N ~ 6 x 12) numpy's per-call overhead, not the
    # arithmetic, is the cost, and einsum's Python wrapper is the dearest call here.
    # Written over leading axes (``...``), so that it also moves a batch of worlds at once.
    rx = view.evader_xy[..., 0:1] - view.usv_xy[..., None, :, 0]
    ry = view.evader_xy[..., 1:2] - view.usv_xy[..., None, :, 1]
    d2 = np.maximum(rx * rx + ry * ry, 1e-6)
    threat = (d2 < view.d_threat**2) & view.active_usvs[..., None, :]
    w = threat / d2
    any_threat = threat.any(axis=-1)
    psi_exp = np.where(any_threat, np.arctan2((w * ry).sum(axis=-1), (w * rx).sum(axis=-1)), view.evader_psi)
    v_exp = np.where(any_threat, view.v_max, 0.5 * view.v_max)
    return v_exp, psi_exp


_REGISTRY: dict[str, EvaderStrategy] = {"apf": apf_strategy}
#: Strategies that take views with leading world axes (see :class:`EvaderView`). A list compared by
#: identity: a strategy need not be hashable (a callable dataclass instance is not).
_BATCHED_STRATEGIES: list[EvaderStrategy] = [apf_strategy]


def is_batched_strategy(strategy: EvaderStrategy) -> bool:
    """Whether ``strategy`` was registered as taking batched views (the built-in ``apf`` does).

    :param strategy: an evader strategy.
    """
    return any(s is strategy for s in _BATCHED_STRATEGIES)


def register_evader_strategy(name: str, strategy: EvaderStrategy, batched: bool | None = None) -> None:
    """Register an evader strategy under ``name``.

    :param name: the name to use in ``HuntConfig.evader_strategy``.
    :param strategy: callable ``(EvaderView) -> (v_exp, psi_exp)``.
    :param batched: True: the strategy also takes views with a leading world axis (``(W, M, 2)``
        positions, ``v_max`` a float or ``(W, 1)``) and returns ``(W, M)`` arrays, so that the VecEnv
        moves all its worlds in one call; False: it is called once per world; None (default): as
        known so far (False for a new callable, True for the built-in ``apf``).
    """
    if not callable(strategy):
        raise TypeError(f"evader strategy {name!r} must be callable, got {type(strategy).__name__}")
    _REGISTRY[name] = strategy
    if batched and not is_batched_strategy(strategy):
        _BATCHED_STRATEGIES.append(strategy)
    elif batched is False:
        _BATCHED_STRATEGIES[:] = [s for s in _BATCHED_STRATEGIES if s is not strategy]


def get_evader_strategy(name: str) -> EvaderStrategy:
    """Look up a registered evader strategy.

    :param name: a registered name.
    :raises ValueError: if unknown (the message lists the registered names).
    """
    try:
        return _REGISTRY[name]
    except KeyError:
        raise ValueError(f"evader_strategy={name!r} is not registered; known: {sorted(_REGISTRY)}") from None
