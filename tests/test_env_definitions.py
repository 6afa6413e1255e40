"""Observation features, reward terms, the critic's USV rows and the evaders' APF checked against
their definitions in docs/environment.md on hand-built layouts (a mutation review found them unguarded)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from usvhunt_sb3.envs.evaders import EvaderView, apf_strategy
from usvhunt_sb3.envs.usv_hunt import EVADER_FEATURES, FRIEND_FEATURES, GLOBAL_USV_FEATURES, USVHuntEnv

FAR = 1.0e5


def make(n=3, m=1, **kw):
    kw.setdefault("t_max", 30.0)
    return USVHuntEnv(n_usvs=n, n_evaders=m, **kw)


def ring(az_deg, radius=100.0, centre=(0.0, 0.0)):
    az = np.radians(np.asarray(az_deg, dtype=float))
    return np.asarray(centre) + radius * np.stack([np.cos(az), np.sin(az)], axis=1)


def zeros(env):
    return {a: np.zeros(2, np.float32) for a in env.agents}


def test_collision_risk_ignores_failed_neighbours():
    env = make(3, 1)
    cfg = env.config
    env.reset(
        seed=0,
        options={"usv_xy": np.array([[0.0, 0.0], [30.0, 0.0], [0.0, 200.0]]), "evader_xy": np.array([[FAR, FAR]])},
    )
    env.usv_active[1] = False  # white-box, as test_failed_usv_does_not_count_for_capture
    _, _, _, _, infos = env.step(zeros(env))
    d = float(np.hypot(*(env.usv.xy[0] - env.usv.xy[2])))
    assert infos["usv_0"]["reward_terms"]["collision"] == pytest.approx(-cfg.r_crash * math.exp(-cfg.k3 * d))


def test_guidance_targets_the_nearest_uncaptured_evader():
    env = make(4, 2)
    cfg = env.config
    opts = {
        "usv_xy": np.vstack([ring([0.0, 120.0, 240.0]), [[0.0, 390.0]]]),
        "evader_xy": np.array([[0.0, 0.0], [300.0, 0.0]]),
        "usv_v": np.zeros(4),
    }
    env.reset(seed=0, options=opts)
    _, _, _, _, infos = env.step(zeros(env))
    assert env.captured.tolist() == [True, False]
    for i, a in enumerate(env.possible_agents):
        d = float(np.hypot(*(env.usv.xy[i] - env.evader.xy[1])))
        want = cfg.r_guide if d <= env._d_cap else cfg.r_guide * math.exp(-cfg.k2 * (d - env._d_cap))
        assert infos[a]["reward_terms"]["guide"] == pytest.approx(want), a


def test_relative_features_match_their_definitions():
    env = make(2, 1)
    cfg = env.config
    obs, _ = env.reset(
        seed=0,
        options={
            "usv_xy": np.array([[0.0, 0.0], [0.0, 100.0]]),
            "usv_psi": np.array([0.0, np.pi]),
            "usv_v": np.array([0.0, 5.0]),
            "evader_xy": np.array([[100.0, 0.0]]),
            "evader_psi": np.array([np.pi / 2]),
            "evader_v": np.array([2.0]),
        },
    )
    f = dict(zip(FRIEND_FEATURES, obs["usv_0"]["friends"][0].tolist(), strict=True))
    vmax = cfg.usv_v_max
    assert f["d"] == pytest.approx(100.0 / cfg.d_comm, abs=1e-6)
    assert (f["x"], f["y"]) == pytest.approx((0.0, 100.0 / cfg.d_comm), abs=1e-6)
    assert f["dv"] == pytest.approx(5.0 / vmax, abs=1e-6)  # friend's speed minus mine
    assert (f["dv_x"], f["dv_y"]) == pytest.approx((-5.0 / (2 * vmax), 0.0), abs=1e-6)
    assert f["q_ij"] == pytest.approx(0.5, abs=1e-6)  # friend 90 deg left of my heading
    assert f["q_ji"] == pytest.approx(0.5, abs=1e-6)  # I am 90 deg left of the friend's heading (west)
    e = dict(zip(EVADER_FEATURES, obs["usv_0"]["evaders"][0].tolist(), strict=True))
    assert e["q_ij"] == pytest.approx(0.0, abs=1e-6)  # dead ahead
    assert e["q_ji"] == pytest.approx(0.5, abs=1e-6)  # evader heads north; I am to its west (left)
    assert e["dv"] == pytest.approx(2.0 / vmax, abs=1e-6)


def test_encircle_feature_on_a_rotated_ring():
    env = make(3, 1)
    obs, _ = env.reset(seed=0, options={"usv_xy": ring([90.0, 180.0, 290.0]), "evader_xy": np.zeros((1, 2))})
    # usv_0 at azimuth 90: ccw gap 90, cw gap 160 -> slide clockwise, i.e. along +x there.
    enc = obs["usv_0"]["encircle"]
    assert enc[0] == pytest.approx((math.radians(160 - 90) / 2) / math.pi, abs=1e-6)
    assert enc[1] == pytest.approx(0.0, abs=1e-6)


def test_critic_usv_rows_hold_each_usvs_velocity_and_last_action():
    env = make(3, 1)
    env.reset(
        seed=0,
        options={
            "usv_xy": np.array([[0.0, 0.0], [100.0, 0.0], [0.0, 100.0]]),
            "usv_v": np.array([2.0, 6.0, 9.0]),
            "usv_psi": np.array([0.0, 1.0, -2.0]),
        },
    )
    acts = {"usv_0": np.array([0.5, -0.25]), "usv_1": np.array([-1.0, 0.0]), "usv_2": np.array([0.1, 0.9])}
    obs, *_ = env.step(acts)
    vel = env.usv.velocity / env.config.usv_v_max
    c = {k: GLOBAL_USV_FEATURES.index(k) for k in ("v_x", "a_x")}
    for agent in env.possible_agents:
        g = obs[agent]["global_usvs"]
        for j, a in enumerate(env.possible_agents):
            np.testing.assert_allclose(g[j, c["v_x"] : c["v_x"] + 2], vel[j], atol=1e-6)
            np.testing.assert_allclose(g[j, c["a_x"] : c["a_x"] + 2], acts[a], atol=1e-6)


def _view(usv_xy, active):
    return EvaderView(
        np.zeros((1, 2)),
        np.array([0.3]),
        np.array([True]),
        np.asarray(usv_xy, float),
        np.asarray(active, bool),
        5.0,
        300.0,
    )


def test_evaders_ignore_failed_usvs():
    v, psi = apf_strategy(_view([[50.0, 0.0]], [False]))
    assert v[0] == pytest.approx(2.5) and psi[0] == pytest.approx(0.3)


def test_apf_weighs_threats_by_inverse_square_distance():
    v, psi = apf_strategy(_view([[-100.0, 0.0], [0.0, -50.0]], [True, True]))
    # u = (100, 0) / 100^2 + (0, 50) / 50^2 = (0.01, 0.02)
    assert v[0] == pytest.approx(5.0) and psi[0] == pytest.approx(math.atan2(0.02, 0.01))
