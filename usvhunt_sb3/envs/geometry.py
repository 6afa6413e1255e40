"""Pure, vectorised geometry of the hunting task: angle wrapping and the encirclement test.

Everything here is a function of positions only, batch-first numpy, no Python loops over
entities, so the environment, the scripted policies and the tests share one implementation.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

__all__ = ["wrap_angle", "wrap_angle_fast", "RingGaps", "ring_gaps", "ring_gaps_from_offsets", "is_encircled"]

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
    rel = usv_xy[None, :, :] - target_xy[:, None, :]
    return ring_gaps_from_offsets(rel, np.hypot(rel[..., 0], rel[..., 1]), d_cap, alpha_cap, eligible)


def ring_gaps_from_offsets(
    rel: np.ndarray,
    dist: np.ndarray,
    d_cap: float,
    alpha_cap: float,
    eligible: np.ndarray | None = None,
) -> RingGaps:
    """:func:`ring_gaps` from precomputed offsets (the environment has them already).

    :param rel: (M, N, 2) position of USV j relative to target m.
    :param dist: (M, N) the norms of ``rel``.
    :param d_cap: hunting radius (m), or an (M, 1) array of one radius per target (rows are
        independent: the environment stacks the targets of several worlds).
    :param alpha_cap: valid encirclement angle (rad).
    :param eligible: optional (N,) or (M, N) bool mask of USVs that may count.
    """
    m, n = dist.shape
    azimuth = np.arctan2(rel[..., 1], rel[..., 0])
    member = dist < d_cap
    if eligible is not None:
        member &= np.asarray(eligible, dtype=bool)
    count = member.sum(axis=1)
    rows = np.arange(m)[:, None]
    cols = np.arange(n)[None, :]

    # Members first, by azimuth; the gap after sorted position k runs to k + 1, the last one
    # wrapping to the first + 2 pi.
    if n == 0:  # no USV at all: nothing is encircled
        empty = np.zeros((m, 0))
        return RingGaps(member, count, empty, empty, empty, azimuth, np.zeros(m, dtype=bool), np.zeros(m))
    order = np.argsort(np.where(member, azimuth, np.inf), axis=1, kind="stable")
    az_sorted = azimuth[rows, order]
    valid = cols < count[:, None]
    last = np.maximum(count - 1, 0)
    nxt = np.empty_like(az_sorted)
    nxt[:, :-1] = az_sorted[:, 1:]
    nxt[np.arange(m), last] = az_sorted[:, 0] + TWO_PI
    safe_gaps = np.where(valid, nxt - az_sorted, 0.0)
    gaps = np.where(valid, safe_gaps, np.nan)

    # Position of each USV in its target's sorted order, to read its two neighbouring gaps.
    pos = np.empty_like(order)
    pos[rows, order] = cols
    prev = np.where(pos == 0, last[:, None], pos - 1)
    gap_ccw = np.where(member, safe_gaps[rows, pos], np.nan)
    gap_cw = np.where(member, safe_gaps[rows, prev], np.nan)

    max_gap = np.where(valid, safe_gaps, -np.inf).max(axis=1, initial=-np.inf)
    encircled = (count >= 2) & (max_gap < alpha_cap)
    denom = np.maximum(count, 1)
    mean = safe_gaps.sum(axis=1) / denom
    var = (np.where(valid, safe_gaps - mean[:, None], 0.0) ** 2).sum(axis=1) / denom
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
