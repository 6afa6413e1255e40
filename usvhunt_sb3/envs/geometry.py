"""Pure, vectorised geometry of the hunting task: angle wrapping and the encirclement test.

Everything here is a function of positions only, batch-first numpy, no Python loops over
entities, so the environment, the scripted policies and the tests share one implementation.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

__all__ = ["wrap_angle", "wrap_angle_fast", "RingGaps", "ring_gaps", "is_encircled"]

TWO_PI = 2.0 * np.pi


def wrap_angle(angle: np.ndarray | float) -> np.ndarray:
    """Wrap angles to (-pi, pi].

    :param angle: angle(s) in radians.
    :return: the wrapped angle(s), same shape.
    """
    a = np.asarray(angle, dtype=np.float64)
    wrapped = np.pi - np.mod(np.pi - a, TWO_PI)
    # np.mod can round up to exactly 2 pi (e.g. just above pi), which would give -pi.
    wrapped = np.where(wrapped <= -np.pi, np.pi, wrapped)
    # Angles already in range come back bit-for-bit (exact placement, replays).
    return np.where((a > -np.pi) & (a <= np.pi), a, wrapped)[()]


def wrap_angle_fast(angle: np.ndarray) -> np.ndarray:
    """Wrap angles to [-pi, pi] in one ufunc (hot paths, where the value at exactly +-pi and
    bit-exact pass-through of in-range angles do not matter; use :func:`wrap_angle` otherwise).

    :param angle: angle(s) in radians.
    """
    return np.pi - np.mod(np.pi - angle, TWO_PI)


class RingGaps(NamedTuple):
    """Encirclement geometry of M targets by N USVs (see :func:`ring_gaps`).

    :param member: (M, N) bool, USV j is within d_cap of target m (and eligible).
    :param count: (M,) int, number of members.
    :param gaps: (M, N) float, the sorted gaps between neighbouring azimuths; entries past
        ``count`` are NaN. One member gives the single gap 2 pi.
    :param gap_ccw: (M, N) float, for a member j, the gap to its counter-clockwise neighbour
        (NaN for non-members). Both sides are 2 pi for a lone member.
    :param gap_cw: (M, N) float, the gap to its clockwise neighbour.
    :param azimuth: (M, N) float, azimuth of USV j seen from target m.
    :param encircled: (M,) bool, at least two members and every gap < alpha_cap.
    :param gap_std: (M,) float, population std of the gaps of members (0 when < 2 members).
    """

    member: np.ndarray
    count: np.ndarray
    gaps: np.ndarray
    gap_ccw: np.ndarray
    gap_cw: np.ndarray
    azimuth: np.ndarray
    encircled: np.ndarray
    gap_std: np.ndarray


def ring_gaps(
    target_xy: np.ndarray,
    usv_xy: np.ndarray,
    d_cap: float,
    alpha_cap: float,
    eligible: np.ndarray | None = None,
) -> RingGaps:
    """Encirclement angles of every target by the USVs within ``d_cap`` (paper 3.1).

    For target m, S_m holds the eligible USVs at distance < d_cap. Their azimuths around m
    are sorted; the encirclement angles are the gaps between neighbours, the last one
    wrapping around. m is encircled iff |S_m| >= 2 and every gap < alpha_cap.

    :param target_xy: (M, 2) target positions.
    :param usv_xy: (N, 2) USV positions.
    :param d_cap: hunting radius (m), > 0.
    :param alpha_cap: valid encirclement angle (rad), in (0, 2 pi].
    :param eligible: optional (N,) or (M, N) bool; False excludes a USV (failed, or a
        target already captured).
    :return: a :class:`RingGaps`.
    """
    target_xy = np.asarray(target_xy, dtype=np.float64).reshape(-1, 2)
    usv_xy = np.asarray(usv_xy, dtype=np.float64).reshape(-1, 2)
    m, n = target_xy.shape[0], usv_xy.shape[0]
    rel = usv_xy[None, :, :] - target_xy[:, None, :]
    dist = np.hypot(rel[..., 0], rel[..., 1])
    azimuth = np.arctan2(rel[..., 1], rel[..., 0])
    member = dist < d_cap
    if eligible is not None:
        member &= np.broadcast_to(np.asarray(eligible, dtype=bool), (m, n))
    count = member.sum(axis=1)

    key = np.where(member, azimuth, np.inf)
    order = np.argsort(key, axis=1, kind="stable")
    az_sorted = np.take_along_axis(key, order, axis=1)
    cols = np.arange(n)[None, :]
    valid = cols < count[:, None]
    last = np.maximum(count - 1, 0)
    nxt = np.where(cols + 1 < count[:, None], np.roll(az_sorted, -1, axis=1), az_sorted[:, :1] + TWO_PI)
    with np.errstate(invalid="ignore"):
        gaps = np.where(valid, nxt - az_sorted, np.nan)

    # Position of each USV in its target's sorted order, to read its two neighbouring gaps.
    pos = np.empty_like(order)
    np.put_along_axis(pos, order, np.broadcast_to(cols, (m, n)).copy(), axis=1)
    prev = np.where(pos == 0, last[:, None], pos - 1)
    safe_gaps = np.nan_to_num(gaps, nan=0.0)
    gap_ccw = np.where(member, np.take_along_axis(safe_gaps, np.minimum(pos, n - 1), axis=1), np.nan)
    gap_cw = np.where(member, np.take_along_axis(safe_gaps, prev, axis=1), np.nan)

    max_gap = np.where(valid, gaps, -np.inf).max(axis=1, initial=-np.inf)
    encircled = (count >= 2) & (max_gap < alpha_cap)
    mean = np.where(count > 0, np.nansum(gaps, axis=1) / np.maximum(count, 1), 0.0)
    var = np.nansum(np.where(valid, (safe_gaps - mean[:, None]) ** 2, 0.0), axis=1) / np.maximum(count, 1)
    gap_std = np.where(count >= 2, np.sqrt(var), 0.0)
    return RingGaps(member, count, gaps, gap_ccw, gap_cw, azimuth, encircled, gap_std)


def is_encircled(target_xy: np.ndarray, usv_xy: np.ndarray, d_cap: float, alpha_cap: float) -> bool:
    """Capture criterion of the paper: is the target surrounded by the USVs within ``d_cap``?

    Let S be the USVs at distance < ``d_cap`` of the target. Sort their azimuths around the
    target; the encirclement angles are the gaps between neighbouring azimuths, the last one
    wrapping around. The target is encircled iff |S| >= 2 and every gap < ``alpha_cap``.
    With ``alpha_cap = pi`` that needs at least three USVs.

    >>> import numpy as np
    >>> ring = [[100, 0], [-50, 86.6], [-50, -86.6]]
    >>> is_encircled(np.zeros(2), np.array(ring), d_cap=150.0, alpha_cap=np.pi)
    True

    :param target_xy: (2,) position of the target.
    :param usv_xy: (N, 2) positions of the USVs (any N >= 0).
    :param d_cap: hunting radius (m), > 0.
    :param alpha_cap: valid encirclement angle (rad), in (0, 2 pi].
    :return: whether the target is encircled.
    """
    if not d_cap > 0:
        raise ValueError(f"d_cap={d_cap!r} is out of range: must be > 0")
    if not 0 < alpha_cap <= TWO_PI:
        raise ValueError(f"alpha_cap={alpha_cap!r} is out of range: allowed (0, 2*pi]")
    usv_xy = np.asarray(usv_xy, dtype=np.float64).reshape(-1, 2)
    if usv_xy.shape[0] == 0:
        return False
    return bool(ring_gaps(np.asarray(target_xy).reshape(1, 2), usv_xy, d_cap, alpha_cap).encircled[0])
