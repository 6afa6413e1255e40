"""Tests of the kinematics, its limits and the tracking controller, alone and inside the env."""

from __future__ import annotations

import math
from unittest import mock

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from usvhunt_sb3.config import HuntConfig
from usvhunt_sb3.envs import dynamics
from usvhunt_sb3.envs import usv_hunt as usv_hunt_module
from usvhunt_sb3.envs.dynamics import Bodies, Limits, action_to_command, integrate, track
from usvhunt_sb3.envs.usv_hunt import USVHuntEnv

CFG = HuntConfig()
USV = Limits(CFG.usv_v_max, CFG.usv_a_v_max, CFG.usv_omega_max, CFG.usv_a_omega_max)
EVADER = Limits(CFG.evader_v_max, CFG.evader_a_v_max, CFG.evader_omega_max, CFG.evader_a_omega_max)
GAINS = (CFG.k_v, CFG.k_psi, CFG.k_omega)
H = CFG.dt / CFG.substeps
EPS = 1e-9

EXTREMES = [(1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0), (1.0, 1.0), (-1.0, -1.0), (0.0, 0.0), (-1.0, 1e-9)]
wild = st.floats(-3.0, 3.0, allow_nan=False)
any_action = st.one_of(st.sampled_from(EXTREMES), st.tuples(wild, wild))


@st.composite
def action_sequences(draw, max_len=40):
    """Random, bang-bang (alternating extremes) or mixed sequences of (a_x, a_y)."""
    kind = draw(st.sampled_from(["random", "bang_bang", "mixed"]))
    length = draw(st.integers(1, max_len))
    if kind == "bang_bang":
        a, b = draw(st.sampled_from(EXTREMES)), draw(st.sampled_from(EXTREMES))
        hold = draw(st.integers(1, 4))
        return [a if (k // hold) % 2 == 0 else b for k in range(length)]
    if kind == "random":
        return draw(st.lists(st.tuples(wild, wild), min_size=length, max_size=length))
    return draw(st.lists(any_action, min_size=length, max_size=length))


def body(k=1, v=0.0, psi=0.0, omega=0.0) -> Bodies:
    return Bodies(np.zeros((k, 2)), np.full(k, psi), np.full(k, v), np.full(k, omega))


def assert_substep_within_limits(before: Bodies, after: Bodies, a_v, a_om, lim: Limits, h: float) -> None:
    assert np.all(np.abs(a_v) <= lim.a_v_max + EPS)
    assert np.all(np.abs(a_om) <= lim.a_omega_max + EPS)
    assert np.all(after.v >= 0.0) and np.all(after.v <= lim.v_max + EPS)
    assert np.all(np.abs(after.omega) <= lim.omega_max + EPS)
    assert np.all(np.abs(after.v - before.v) / h <= lim.a_v_max + 1e-6)
    assert np.all(np.abs(after.omega - before.omega) / h <= lim.a_omega_max + 1e-6)
    assert np.all(after.psi > -math.pi) and np.all(after.psi <= math.pi)


# ---------------------------------------------------------------- the unit: track + integrate
@given(action_sequences(max_len=60), st.sampled_from([USV, EVADER]))
@settings(deadline=None, max_examples=60)
def test_limits_hold_under_any_action_sequence(actions, lim):
    b = body(k=1)
    for a in actions:
        a = np.clip(np.asarray([a], dtype=float), -1.0, 1.0)
        v_exp, psi_exp = action_to_command(a, lim.v_max)
        for _ in range(CFG.substeps):
            a_v, a_om = track(b, v_exp, psi_exp, lim, *GAINS)
            before = b.copy()
            integrate(b, a_v, a_om, lim, H)
            assert_substep_within_limits(before, b, a_v, a_om, lim, H)


@given(
    st.floats(0.0, 10.0),
    st.floats(-math.pi, math.pi),
    st.floats(-0.3, 0.3),
    st.floats(-20.0, 20.0),
    st.floats(-10.0, 10.0),
)
@settings(deadline=None, max_examples=60)
def test_track_saturates(v, psi, omega, v_exp, psi_exp):
    a_v, a_om = track(body(v=v, psi=psi, omega=omega), np.array([v_exp]), np.array([psi_exp]), USV, *GAINS)
    assert abs(a_v[0]) <= USV.a_v_max
    assert abs(a_om[0]) <= USV.a_omega_max


@pytest.mark.parametrize("lim", [USV, EVADER], ids=["usv", "evader"])
@pytest.mark.parametrize("step_deg", [90.0, -90.0, 30.0, 170.0])
@pytest.mark.parametrize("v0", [0.0, 1.0])
def test_heading_step_settles_without_large_overshoot(lim, step_deg, v0):
    target = math.radians(step_deg)
    b = body(v=v0 * lim.v_max)
    psis = []
    for _ in range(60 * CFG.substeps):  # 60 s
        a_v, a_om = track(b, np.array([lim.v_max]), np.array([target]), lim, *GAINS)
        integrate(b, a_v, a_om, lim, H)
        psis.append(b.psi[0])
    err = np.degrees(np.asarray(psis) - target) * math.copysign(1.0, target)
    assert err.max() < 10.0  # overshoot past the target
    assert abs(err[-1]) < 0.5  # settled
    assert b.omega[0] == pytest.approx(0.0, abs=1e-3)
    assert b.v[0] == pytest.approx(lim.v_max, abs=1e-3)


@pytest.mark.parametrize("dt,substeps", [(1.0, 4), (2.0, 4), (3.0, 4), (3.9, 4), (0.5, 1)])
def test_heading_step_settles_at_every_accepted_sub_step(dt, substeps):
    # HuntConfig refuses sub-steps at which the loop does not settle; those it accepts must settle.
    cfg = HuntConfig(dt=dt, substeps=substeps)
    h = cfg.dt / cfg.substeps
    for lim in (USV, EVADER):
        b = body(v=lim.v_max)
        errs = []
        for _ in range(int(round(120 / h))):  # 120 s
            a_v, a_om = track(b, np.array([lim.v_max]), np.array([math.pi / 2]), lim, *GAINS)
            integrate(b, a_v, a_om, lim, h)
            errs.append(math.degrees(b.psi[0] - math.pi / 2))
        assert max(abs(e) for e in errs[-int(round(20 / h)) :]) < 0.5  # held over the last 20 s


def test_speed_step_is_monotone_and_reaches_v_exp():
    b = body(v=0.0)
    speeds = []
    for _ in range(40 * CFG.substeps):
        a_v, a_om = track(b, np.array([6.0]), np.array([0.0]), USV, *GAINS)
        integrate(b, a_v, a_om, USV, H)
        speeds.append(b.v[0])
    assert np.all(np.diff(speeds) >= -1e-12)
    assert max(speeds) <= 6.0 + 1e-9
    assert speeds[-1] == pytest.approx(6.0, abs=1e-3)


def test_action_to_command():
    v_exp, psi_exp = action_to_command(np.array([[1.0, 1.0], [0.0, 0.5], [0.0, 0.0], [-1.0, 0.0]]), 10.0)
    assert v_exp == pytest.approx([10.0, 5.0, 0.0, 10.0])
    assert psi_exp[:2] == pytest.approx([math.pi / 4, math.pi / 2])
    assert psi_exp[3] == pytest.approx(math.pi)


def test_straight_line_motion():
    b = Bodies(np.array([[1.0, 2.0]]), np.array([math.pi / 2]), np.array([4.0]), np.zeros(1))
    integrate(b, np.zeros(1), np.zeros(1), USV, 0.5)
    assert b.xy[0] == pytest.approx([1.0, 4.0])
    assert b.v[0] == 4.0 and b.psi[0] == pytest.approx(math.pi / 2)


# ---------------------------------------------------------------- inside the environment
def run_recording_substeps(env: USVHuntEnv, actions_per_step) -> list[tuple]:
    """Step the env while recording every call of ``integrate`` with the states before/after."""
    calls = []

    def recording(bodies, a_v, a_om, limits, h):
        before = bodies.copy()
        dynamics.integrate(bodies, a_v, a_om, limits, h)
        calls.append((before, bodies.copy(), np.array(a_v), np.array(a_om), limits, h))

    with mock.patch.object(usv_hunt_module, "integrate", recording):
        for acts in actions_per_step:
            if not env.agents:
                break
            env.step(acts)
    return calls


@given(action_sequences(max_len=25), st.integers(0, 2**16), st.booleans())
@settings(deadline=None, max_examples=25)
def test_env_respects_limits_for_usvs_and_evaders(actions, seed, failures):
    env = USVHuntEnv(n_usvs=4, n_evaders=2, t_max=30.0, max_failures=3 if failures else 0, failure_interval=3.0)
    env.reset(seed=seed, options={"usv_v": np.full(4, 50.0), "evader_v": np.full(2, 50.0)})  # clipped to v_max
    assert np.all(env.usv.v <= CFG.usv_v_max) and np.all(env.evader.v <= CFG.evader_v_max)
    names = env.possible_agents
    # Agents take turns at the sequence so that neighbours get different commands.
    steps = [{a: actions[(t + i) % len(actions)] for i, a in enumerate(names)} for t in range(len(actions))]
    calls = run_recording_substeps(env, steps)
    assert calls
    for before, after, a_v, a_om, lim, h in calls:
        # USVs and evaders integrate as one batch with per-body limits: rows :N are USVs.
        assert lim is env._limits
        assert np.all(lim.v_max[:4] == CFG.usv_v_max) and np.all(lim.v_max[4:] == CFG.evader_v_max)
        assert np.all(lim.a_omega_max[:4] == CFG.usv_a_omega_max)
        assert np.all(lim.a_omega_max[4:] == CFG.evader_a_omega_max)
        assert_substep_within_limits(before, after, a_v, a_om, lim, h)


def test_failed_usv_coasts_to_rest_within_limits():
    env = USVHuntEnv(n_usvs=3, n_evaders=1, t_max=60.0, max_failures=3, failure_interval=1.0)
    env.reset(seed=3, options={"usv_v": np.full(3, 10.0), "evader_xy": np.array([[5000.0, 0.0]])})
    turn = {a: np.array([0.0, 1.0]) for a in env.possible_agents}
    calls = run_recording_substeps(env, [turn] * 40)
    assert not env.usv_active.any()
    for before, after, a_v, a_om, lim, h in calls:
        assert_substep_within_limits(before, after, a_v, a_om, lim, h)
    assert env.usv.v == pytest.approx(0.0)
    assert env.usv.omega == pytest.approx(0.0)
