"""Tests of the capture criterion (``is_encircled``, ``ring_gaps``) and angle wrapping."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from usvhunt_sb3.envs.geometry import is_encircled, ring_gaps, wrap_angle

D_CAP = 150.0
PI = math.pi
TWO_PI = 2 * math.pi
FAST = settings(deadline=None, max_examples=60)

coord = st.floats(-400.0, 400.0, allow_nan=False)
point = st.tuples(coord, coord)
angle = st.floats(-PI, PI, allow_nan=False)


def ring(azimuths_deg, radius=100.0, centre=(0.0, 0.0)) -> np.ndarray:
    az = np.radians(np.asarray(azimuths_deg, dtype=float))
    return np.asarray(centre) + radius * np.stack([np.cos(az), np.sin(az)], axis=1)


def rotate(xy: np.ndarray, theta: float) -> np.ndarray:
    c, s = math.cos(theta), math.sin(theta)
    return xy @ np.array([[c, s], [-s, c]])


# ---------------------------------------------------------------- wrap_angle
@given(st.floats(-1e4, 1e4, allow_nan=False))
@FAST
def test_wrap_angle_range_and_equivalence(a):
    w = float(wrap_angle(a))
    assert -PI < w <= PI
    k = (a - w) / TWO_PI
    assert abs(k - round(k)) < 1e-6


def test_wrap_angle_boundaries():
    assert wrap_angle(PI) == pytest.approx(PI)
    assert wrap_angle(-PI) == pytest.approx(PI)
    assert wrap_angle(3 * PI / 2) == pytest.approx(-PI / 2)
    assert np.allclose(wrap_angle(np.array([0.0, TWO_PI, -TWO_PI])), 0.0)


# ---------------------------------------------------------------- is_encircled
@given(point, point, angle)
@FAST
def test_two_usvs_never_capture_at_alpha_pi(p1, p2, _):
    assert not is_encircled(np.zeros(2), np.array([p1, p2]), D_CAP, PI)


@given(st.floats(1.0, D_CAP - 1.0), angle, point)
@FAST
def test_three_evenly_spaced_within_d_cap_capture(radius, phase, centre):
    usvs = ring(np.degrees(phase) + np.array([0.0, 120.0, 240.0]), radius, centre)
    assert is_encircled(np.asarray(centre), usvs, D_CAP, PI)


def test_one_usv_outside_d_cap_does_not_count():
    usvs = ring([0, 120, 240], radius=100.0)
    usvs[1] *= 1.6  # 160 m > d_cap
    assert not is_encircled(np.zeros(2), usvs, D_CAP, PI)
    # Exactly at d_cap is outside (strict inequality).
    usvs[1] = usvs[1] / np.linalg.norm(usvs[1]) * D_CAP
    assert not is_encircled(np.zeros(2), usvs, D_CAP, PI)
    # A fourth, far-away USV does not help either.
    assert not is_encircled(np.zeros(2), np.vstack([usvs, [[0.0, 1000.0]]]), D_CAP, PI)


def test_gap_just_above_alpha_cap_fails_and_below_passes():
    assert not is_encircled(np.zeros(2), ring([0, 90, 179]), D_CAP, PI)  # gaps 90, 89, 181
    assert is_encircled(np.zeros(2), ring([0, 90, 181]), D_CAP, PI)  # gaps 90, 91, 179


def test_many_usvs_bunched_on_one_side_do_not_capture():
    assert not is_encircled(np.zeros(2), ring(np.linspace(-80, 80, 10)), D_CAP, PI)


def test_alpha_cap_two_pi_two_usvs():
    assert is_encircled(np.zeros(2), ring([0, 180]), D_CAP, TWO_PI)
    assert is_encircled(np.zeros(2), ring([0, 10]), D_CAP, TWO_PI)
    assert not is_encircled(np.zeros(2), ring([0]), D_CAP, TWO_PI)  # one is never enough
    assert not is_encircled(np.zeros(2), ring([0, 180]), D_CAP, PI)


def test_no_usvs_is_not_encircled():
    assert not is_encircled(np.zeros(2), np.zeros((0, 2)), D_CAP, PI)


@pytest.mark.parametrize(
    ("d_cap", "alpha_cap", "field"),
    [
        (0.0, PI, "d_cap"),
        (-1.0, PI, "d_cap"),
        (float("nan"), PI, "d_cap"),
        (D_CAP, 0.0, "alpha_cap"),
        (D_CAP, -1.0, "alpha_cap"),
        (D_CAP, TWO_PI + 1e-6, "alpha_cap"),
        (D_CAP, float("nan"), "alpha_cap"),
    ],
)
def test_is_encircled_rejects_bad_parameters(d_cap, alpha_cap, field):
    with pytest.raises(ValueError, match=field):
        is_encircled(np.zeros(2), ring([0, 120, 240]), d_cap, alpha_cap)


@given(st.lists(point, min_size=0, max_size=8), angle, point)
@FAST
def test_rotation_and_translation_invariance(usvs, theta, shift):
    usvs = np.asarray(usvs, dtype=float).reshape(-1, 2)
    target = np.array([10.0, -20.0])
    rg = ring_gaps(target, usvs, D_CAP, PI)
    dist = np.hypot(*(usvs - target).T)
    assume(np.all(np.abs(dist - D_CAP) > 1e-6))  # no USV on the boundary
    valid = rg.gaps[0][~np.isnan(rg.gaps[0])]
    assume(valid.size == 0 or np.all(np.abs(valid - PI) > 1e-6))  # no gap on the threshold
    expected = is_encircled(target, usvs, D_CAP, PI)
    moved_usvs = rotate(usvs - target, theta) + target + np.asarray(shift)
    moved_target = target + np.asarray(shift)
    assert is_encircled(moved_target, moved_usvs, D_CAP, PI) == expected


# ---------------------------------------------------------------- ring_gaps
@given(st.lists(point, min_size=1, max_size=10))
@FAST
def test_gaps_sum_to_two_pi_and_neighbour_gaps_are_consistent(usvs):
    usvs = np.asarray(usvs, dtype=float)
    rg = ring_gaps(np.zeros((1, 2)), usvs, D_CAP, PI)
    count = int(rg.count[0])
    assert count == int((np.hypot(*usvs.T) < D_CAP).sum())
    gaps = rg.gaps[0]
    assert np.all(np.isnan(gaps[count:]))
    if count == 0:
        assert not rg.encircled[0]
        return
    assert np.all(gaps[:count] >= -1e-12)
    assert gaps[:count].sum() == pytest.approx(TWO_PI)
    member = rg.member[0]
    # Every gap is the ccw gap of exactly one member and the cw gap of exactly one member.
    assert np.sort(rg.gap_ccw[0][member]) == pytest.approx(np.sort(gaps[:count]))
    assert np.sort(rg.gap_cw[0][member]) == pytest.approx(np.sort(gaps[:count]))
    assert np.all(np.isnan(rg.gap_ccw[0][~member]))
    shares = (rg.gap_ccw[0][member] + rg.gap_cw[0][member]) / 2
    assert shares.sum() == pytest.approx(TWO_PI)
    assert rg.gap_std[0] == pytest.approx(np.std(gaps[:count]) if count >= 2 else 0.0, abs=1e-9)


def test_ring_gaps_neighbours_of_a_known_ring():
    usvs = ring([0, 90, 200])  # gaps 90, 110, 160 degrees
    rg = ring_gaps(np.zeros((1, 2)), usvs, D_CAP, PI)
    assert np.degrees(rg.gap_ccw[0]) == pytest.approx([90, 110, 160])
    assert np.degrees(rg.gap_cw[0]) == pytest.approx([160, 90, 110])
    assert rg.encircled[0]
    assert rg.gap_std[0] == pytest.approx(np.std(np.radians([90, 110, 160])))


def test_lone_member_has_two_pi_on_both_sides():
    rg = ring_gaps(np.zeros((1, 2)), ring([45]), D_CAP, PI)
    assert rg.gap_ccw[0, 0] == pytest.approx(TWO_PI)
    assert rg.gap_cw[0, 0] == pytest.approx(TWO_PI)
    assert rg.gap_std[0] == 0.0


def test_ring_gaps_eligible_excludes_usvs_and_targets():
    usvs = ring([0, 120, 240])
    targets = np.zeros((2, 2))
    assert ring_gaps(targets, usvs, D_CAP, PI).encircled.tolist() == [True, True]
    rg = ring_gaps(targets, usvs, D_CAP, PI, eligible=np.array([True, False, True]))
    assert rg.encircled.tolist() == [False, False]
    assert rg.count.tolist() == [2, 2]
    per_target = np.array([[True, True, True], [False, False, False]])
    rg = ring_gaps(targets, usvs, D_CAP, PI, eligible=per_target)
    assert rg.encircled.tolist() == [True, False]
    assert rg.count.tolist() == [3, 0]
