"""Second-order kinematics, its limits, and the saturated PD tracking controller (paper 3.2, 4.3).

Both USVs and evaders follow::

    x' = v cos(psi)   y' = v sin(psi)   psi' = omega   v' = a_v   omega' = a_omega
    0 <= v <= v_max,  |omega| <= omega_max,  |a_v| <= a_v_max,  |a_omega| <= a_omega_max

The policy never sees accelerations: it asks for an expected speed and heading, and
:func:`track` turns that into saturated accelerations.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .geometry import wrap_angle_fast

__all__ = ["Limits", "Bodies", "track", "integrate", "action_to_command"]


@dataclass(frozen=True)
class Limits:
    """Kinematic limits of one kind of vehicle.

    Fields may be floats or per-body arrays (one row per body of a mixed batch).

    :param v_max: speed limit (m/s).
    :param a_v_max: acceleration limit (m/s^2).
    :param omega_max: turn-rate limit (rad/s).
    :param a_omega_max: turn-acceleration limit (rad/s^2).
    """

    v_max: float | np.ndarray
    a_v_max: float | np.ndarray
    omega_max: float | np.ndarray
    a_omega_max: float | np.ndarray


@dataclass
class Bodies:
    """State of a group of vehicles, batch-first (:func:`track` and :func:`integrate` also take
    leading axes, e.g. ``(W, K)`` for W worlds).

    :param xy: (K, 2) positions (m).
    :param psi: (K,) headings (rad), in (-pi, pi].
    :param v: (K,) speeds (m/s).
    :param omega: (K,) turn rates (rad/s).
    """

    xy: np.ndarray
    psi: np.ndarray
    v: np.ndarray
    omega: np.ndarray

    @property
    def velocity(self) -> np.ndarray:
        """(K, 2) world-frame velocity vectors."""
        out = np.empty((self.v.shape[0], 2))
        np.multiply(self.v, np.cos(self.psi), out=out[:, 0])
        np.multiply(self.v, np.sin(self.psi), out=out[:, 1])
        return out

    def copy(self) -> Bodies:
        """Deep copy."""
        return Bodies(self.xy.copy(), self.psi.copy(), self.v.copy(), self.omega.copy())


def action_to_command(action: np.ndarray, v_max: float) -> tuple[np.ndarray, np.ndarray]:
    """Map policy actions a = (a_x, a_y) in [-1, 1]^2 to expected speed and heading.

    ``v_exp = v_max * min(1, ||a||)`` and ``psi_exp = atan2(a_y, a_x)``.

    :param action: (K, 2) actions, already clipped to [-1, 1].
    :param v_max: speed limit of the vehicles (m/s).
    :return: ``(v_exp, psi_exp)``, each (K,).
    """
    norm = np.hypot(action[:, 0], action[:, 1])
    return v_max * np.minimum(1.0, norm), np.arctan2(action[:, 1], action[:, 0])


def track(
    bodies: Bodies,
    v_exp: np.ndarray,
    psi_exp: np.ndarray,
    limits: Limits,
    k_v: float,
    k_psi: float,
    k_omega: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Saturated PD law from expected speed/heading to accelerations.

    ``a_v = clip(k_v (v_exp - v))`` and ``a_omega = clip(k_psi wrap(psi_exp - psi) - k_omega omega)``.

    :param bodies: current states.
    :param v_exp: (K,) expected speeds.
    :param psi_exp: (K,) expected headings.
    :param limits: kinematic limits.
    :param k_v: speed gain.
    :param k_psi: heading gain.
    :param k_omega: turn-rate damping.
    :return: ``(a_v, a_omega)``, each (K,), within the limits.
    """
    a_v = np.minimum(np.maximum(k_v * (v_exp - bodies.v), -limits.a_v_max), limits.a_v_max)
    err = wrap_angle_fast(psi_exp - bodies.psi)
    a_omega = k_psi * err - k_omega * bodies.omega
    a_omega = np.minimum(np.maximum(a_omega, -limits.a_omega_max), limits.a_omega_max)
    return a_v, a_omega


def integrate(bodies: Bodies, a_v: np.ndarray, a_omega: np.ndarray, limits: Limits, h: float) -> None:
    """One semi-implicit Euler sub-step, in place, enforcing the limits.

    :param bodies: states, updated in place.
    :param a_v: (K,) accelerations, already within limits.
    :param a_omega: (K,) turn accelerations, already within limits.
    :param limits: kinematic limits.
    :param h: sub-step (s).
    """
    bodies.v = np.minimum(np.maximum(bodies.v + a_v * h, 0.0), limits.v_max)
    bodies.omega = np.minimum(np.maximum(bodies.omega + a_omega * h, -limits.omega_max), limits.omega_max)
    psi = bodies.psi + bodies.omega * h
    # |omega h| is far below pi, so one conditional shift keeps psi in (-pi, pi] exactly.
    out = (psi > np.pi) | (psi <= -np.pi)
    if out.any():  # rare: skip the two selects on most sub-steps
        psi = np.where(psi > np.pi, psi - 2 * np.pi, np.where(psi <= -np.pi, psi + 2 * np.pi, psi))
    bodies.psi = psi
    step = h * bodies.v
    xy = bodies.xy.copy()  # a new array, as before: callers may hold the old one
    xy[..., 0] += step * np.cos(bodies.psi)
    xy[..., 1] += step * np.sin(bodies.psi)
    bodies.xy = xy
