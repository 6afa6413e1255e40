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

from .geometry import wrap_angle

__all__ = ["Limits", "Bodies", "track", "integrate", "action_to_command"]


@dataclass(frozen=True)
class Limits:
    """Kinematic limits of one kind of vehicle.

    :param v_max: speed limit (m/s).
    :param a_v_max: acceleration limit (m/s^2).
    :param omega_max: turn-rate limit (rad/s).
    :param a_omega_max: turn-acceleration limit (rad/s^2).
    """

    v_max: float
    a_v_max: float
    omega_max: float
    a_omega_max: float


@dataclass
class Bodies:
    """State of a group of vehicles, batch-first.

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
        return self.v[:, None] * np.stack([np.cos(self.psi), np.sin(self.psi)], axis=1)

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
    a_v = np.clip(k_v * (v_exp - bodies.v), -limits.a_v_max, limits.a_v_max)
    err = wrap_angle(psi_exp - bodies.psi)
    a_omega = np.clip(k_psi * err - k_omega * bodies.omega, -limits.a_omega_max, limits.a_omega_max)
    return a_v, a_omega


def integrate(bodies: Bodies, a_v: np.ndarray, a_omega: np.ndarray, limits: Limits, h: float) -> None:
    """One semi-implicit Euler sub-step, in place, enforcing the limits.

    :param bodies: states, updated in place.
    :param a_v: (K,) accelerations, already within limits.
    :param a_omega: (K,) turn accelerations, already within limits.
    :param limits: kinematic limits.
    :param h: sub-step (s).
    """
    bodies.v = np.clip(bodies.v + a_v * h, 0.0, limits.v_max)
    bodies.omega = np.clip(bodies.omega + a_omega * h, -limits.omega_max, limits.omega_max)
    bodies.psi = wrap_angle(bodies.psi + bodies.omega * h)
    bodies.xy = bodies.xy + h * bodies.v[:, None] * np.stack([np.cos(bodies.psi), np.sin(bodies.psi)], axis=1)
