"""Tests of the hunting environment: PettingZoo API, observations, rewards, episode ends, layouts."""

from __future__ import annotations

import math

import numpy as np
import pettingzoo
import pytest
import supersuit
from pettingzoo.test import api_test, parallel_api_test, parallel_seed_test

from usvhunt_sb3.config import HuntConfig
from usvhunt_sb3.envs import ENV_ID, usv_hunt_v0
from usvhunt_sb3.envs.usv_hunt import (
    EVADER_FEATURES,
    GLOBAL_EVADER_FEATURES,
    GLOBAL_USV_FEATURES,
    REWARD_TERMS,
    USVHuntEnv,
    observed_active,
    segment_closest_approach,
)

FAR = 1.0e5  # a position no USV can see or reach within a short episode
CAPTURED_COL = GLOBAL_EVADER_FEATURES.index("captured")
KAPPA_COL = EVADER_FEATURES.index("kappa")
ACTIVE_COL = GLOBAL_USV_FEATURES.index("active")


def make(n=3, m=1, **kw) -> USVHuntEnv:
    kw.setdefault("t_max", 30.0)
    return USVHuntEnv(n_usvs=n, n_evaders=m, **kw)


def ring(azimuths_deg, radius=100.0, centre=(0.0, 0.0)) -> np.ndarray:
    az = np.radians(np.asarray(azimuths_deg, dtype=float))
    return np.asarray(centre) + radius * np.stack([np.cos(az), np.sin(az)], axis=1)


def zero_actions(env) -> dict[str, np.ndarray]:
    return {a: np.zeros(2, np.float32) for a in env.agents}


def random_actions(env, rng) -> dict[str, np.ndarray]:
    return {a: rng.uniform(-1, 1, 2).astype(np.float32) for a in env.agents}


def pairwise(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.linalg.norm(a[:, None, :] - b[None, :, :], axis=-1)


@pytest.fixture
def tolerate_api_probe(monkeypatch):
    """PettingZoo's API tests probe ``reset(options={"options": 1})``; our env rejects unknown
    option keys on purpose, so drop exactly that probe and keep the check everywhere else."""
    original = USVHuntEnv.reset

    def reset(self, seed=None, options=None):
        return original(self, seed=seed, options=None if options == {"options": 1} else options)

    monkeypatch.setattr(USVHuntEnv, "reset", reset)


# ---------------------------------------------------------------- PettingZoo API
SIZES = [(1, 1, 0), (3, 1, 0), (7, 4, 0), (12, 6, 0), (3, 1, 3), (7, 4, 3), (12, 6, 3)]


@pytest.mark.parametrize(("n", "m", "failures"), SIZES, ids=[f"{n}v{m}-f{f}" for n, m, f in SIZES])
def test_parallel_api_and_seed(tolerate_api_probe, n, m, failures):
    kw = dict(n_usvs=n, n_evaders=m, t_max=30.0, max_failures=failures, failure_interval=5.0)
    parallel_api_test(usv_hunt_v0.parallel_env(**kw), num_cycles=40)
    parallel_seed_test(lambda: usv_hunt_v0.parallel_env(**kw))


@pytest.mark.filterwarnings("ignore:Observation is not a NumPy array", "ignore:Observation space for each agent")
def test_aec_api(tolerate_api_probe):
    api_test(usv_hunt_v0.env(n_usvs=3, n_evaders=2, t_max=30.0), num_cycles=40)


def test_api_probe_option_is_rejected_without_the_shim():
    with pytest.raises(ValueError, match="options"):
        make().reset(seed=0, options={"options": 1})


def test_registry_make():
    env = pettingzoo.make("parallel", ENV_ID, n_usvs=6, n_evaders=3)
    assert isinstance(env.unwrapped, USVHuntEnv)
    obs, _ = env.reset(seed=0)
    assert len(obs) == 6 and obs["usv_0"]["evaders"].shape == (3, len(EVADER_FEATURES))


def test_metadata_and_render_mode():
    env = make()
    assert env.metadata["name"] == "usv_hunt_v0" and env.metadata["is_parallelizable"]
    assert env.unwrapped.render_mode is None
    with pytest.raises(ValueError, match="render_mode"):
        make(render_mode="ascii")


# ---------------------------------------------------------------- observations
def assert_same_points(got: np.ndarray, want: np.ndarray, tol: float = 1e-2) -> None:
    """Same set of points, in any order (ties in distance may come in either order)."""
    assert got.shape == want.shape
    if len(got):
        d = pairwise(got, want)
        assert d.min(axis=0).max() < tol and d.min(axis=1).max() < tol


def check_sets_against_brute_force(env: USVHuntEnv, obs) -> None:
    cfg = env.config
    act = env.usv_active
    uu = pairwise(env.usv.xy, env.usv.xy)
    ue = pairwise(env.usv.xy, env.evader.xy)
    for i, agent in enumerate(env.possible_agents):
        o = obs[agent]
        assert env.observation_space(agent).contains(o)
        for key, rows, mask in (
            ("friends", o["friends"], o["friends_mask"]),
            ("evaders", o["evaders"], o["evaders_mask"]),
        ):
            assert set(np.unique(mask)) <= {0.0, 1.0}
            assert np.all(rows[mask == 0] == 0.0), f"{agent} {key}: padding rows must be zero"
            # Rows in range come first.
            k = int(mask.sum())
            assert np.all(mask[:k] == 1.0)
        if not act[i]:
            assert all(np.all(v == 0.0) for v in o.values()), f"failed {agent} must see nothing"
            continue
        others = [j for j in range(cfg.n_usvs) if j != i and act[j] and uu[i, j] < cfg.d_comm]
        seen = o["friends"][o["friends_mask"] == 1]
        assert len(seen) == len(others)
        assert seen[:, 0] * cfg.d_comm == pytest.approx(np.sort(uu[i, others]), abs=1e-3)
        got_xy = seen[:, 1:3] * cfg.d_comm + env.usv.xy[i]
        assert_same_points(got_xy, env.usv.xy[others])

        targets = [m for m in range(cfg.n_evaders) if not env.captured[m] and ue[i, m] < cfg.d_obs]
        seen = o["evaders"][o["evaders_mask"] == 1]
        assert len(seen) == len(targets)
        assert seen[:, 0] * cfg.d_obs == pytest.approx(np.sort(ue[i, targets]), abs=1e-3)
        assert_same_points(seen[:, 1:3] * cfg.d_obs + env.usv.xy[i], env.evader.xy[targets])


def scattered_layout(rng, n, m, spread=1200.0):
    return {"usv_xy": rng.uniform(-spread, spread, (n, 2)), "evader_xy": rng.uniform(-spread, spread, (m, 2))}


@pytest.mark.parametrize(("n", "m"), [(2, 1), (7, 4), (12, 6)])
def test_masks_match_brute_force_ranges(n, m):
    rng = np.random.default_rng(n)
    env = make(n, m, max_failures=min(3, n), failure_interval=2.0)
    for episode in range(3):
        obs, _ = env.reset(seed=episode, options=scattered_layout(rng, n, m))
        check_sets_against_brute_force(env, obs)
        for _ in range(8):
            obs, *_ = env.step(random_actions(env, rng))
            check_sets_against_brute_force(env, obs)


def test_observation_in_space_over_full_episodes():
    rng = np.random.default_rng(0)
    env = make(7, 4, max_failures=3, failure_interval=5.0)
    for seed in range(2):
        obs, _ = env.reset(seed=seed)
        while env.agents:
            for agent, o in obs.items():
                assert env.observation_space(agent).contains(o), agent
                assert all(v.dtype == np.float32 for v in o.values())
            obs, *_ = env.step(random_actions(env, rng))


def test_crowded_fast_layout_stays_in_space():
    env = make(5, 3)
    rng = np.random.default_rng(1)
    obs, _ = env.reset(
        seed=0,
        options={
            "usv_xy": rng.uniform(-5, 5, (5, 2)),
            "usv_v": np.full(5, 10.0),
            "usv_psi": rng.uniform(-np.pi, np.pi, 5),
            "evader_xy": rng.uniform(-5, 5, (3, 2)),
        },
    )
    check_sets_against_brute_force(env, obs)
    obs, *_ = env.step({a: np.array([-1.0, 1.0]) for a in env.agents})
    check_sets_against_brute_force(env, obs)


def test_isolated_usvs_see_nobody():
    env = make(3, 2)
    xy = np.array([[0.0, 0.0], [5000.0, 0.0], [0.0, 5000.0]])
    obs, _ = env.reset(seed=0, options={"usv_xy": xy, "evader_xy": np.array([[-5000.0, 0.0], [FAR, FAR]])})
    for o in obs.values():
        assert o["friends_mask"].sum() == 0 and o["evaders_mask"].sum() == 0
        assert np.all(o["friends"] == 0) and np.all(o["evaders"] == 0)
        assert o["global_usvs_mask"].sum() == 3 and o["global_evaders_mask"].sum() == 2


def capture_layout(azimuths=(0.0, 120.0, 240.0), radius=100.0, n_extra=0):
    """USVs on a ring around evader 0 at the origin; evader 1 in view but out of reach."""
    usv_xy = ring(azimuths, radius)
    extra = np.array([[0.0, 350.0 + 40.0 * k] for k in range(n_extra)]).reshape(-1, 2)
    return {
        "usv_xy": np.vstack([usv_xy, extra]),
        "evader_xy": np.array([[0.0, 0.0], [300.0, 0.0]]),
        "usv_v": np.zeros(len(usv_xy) + n_extra),
    }


def test_captured_evader_leaves_every_observation():
    env = make(4, 2)
    obs, _ = env.reset(seed=0, options=capture_layout(n_extra=1))
    assert all(o["evaders_mask"].sum() == 2 for o in list(obs.values())[:3])
    obs, rewards, terms, truncs, infos = env.step(zero_actions(env))
    assert env.captured.tolist() == [True, False]
    assert infos["usv_0"]["new_captures"] == 1 and infos["usv_0"]["n_captured"] == 1
    assert not any(terms.values()) and not any(truncs.values())
    check_sets_against_brute_force(env, obs)
    for i, o in enumerate(obs.values()):
        seen = o["evaders"][o["evaders_mask"] == 1]
        assert len(seen) == (1 if i < 3 else 0)  # evader 1 is in view of the ring only
        assert np.all(np.linalg.norm(seen[:, 1:3] * env.config.d_obs + env.usv.xy[i] - env.evader.xy[0], axis=1) > 1)
        assert o["global_evaders"][:, CAPTURED_COL].tolist() == [1.0, 0.0]
        assert o["global_evaders"][0, -1] == 0.0  # no demand for a captured evader
    # It stays neutralised: stopped, and never captured or rewarded again.
    xy = env.evader.xy[0].copy()
    for _ in range(3):
        _, _, _, _, infos = env.step(zero_actions(env))
        assert infos["usv_0"]["new_captures"] == 0
        assert all(info["reward_terms"]["capture"] == 0.0 for info in infos.values())
    assert env.evader.v[0] == 0.0 and np.array_equal(env.evader.xy[0], xy)


def test_kappa_is_the_demand():
    env = make(4, 2)
    opts = capture_layout(azimuths=(0.0, 100.0), n_extra=2)  # two hunters on evader 0: not captured
    obs, _ = env.reset(seed=0, options=opts)
    n_req = env.config.n_required
    rows = obs["usv_0"]["evaders"][obs["usv_0"]["evaders_mask"] == 1]
    kappas = sorted(rows[:, KAPPA_COL].tolist())
    assert kappas == pytest.approx(sorted([math.tanh((n_req - 2) / n_req), math.tanh(n_req / n_req)]), abs=1e-6)


def test_encircle_feature_points_to_the_larger_gap():
    env = make(3, 1)
    obs, _ = env.reset(seed=0, options={"usv_xy": ring([0.0, 90.0, 200.0]), "evader_xy": np.zeros((1, 2))})
    # usv_0 at azimuth 0: ccw gap 90 deg, cw gap 160 deg -> slide clockwise (tangent (0, -1)).
    enc = obs["usv_0"]["encircle"]
    assert enc[0] == pytest.approx(0.0, abs=1e-6)
    assert enc[1] == pytest.approx(-(math.radians(160 - 90) / 2) / math.pi, abs=1e-6)
    far = make(3, 1)
    obs, _ = far.reset(seed=0, options={"usv_xy": ring([0.0, 90.0, 200.0], 1000.0), "evader_xy": np.zeros((1, 2))})
    assert all(np.all(o["encircle"] == 0.0) for o in obs.values())


# ---------------------------------------------------------------- node failure
def test_failed_usv_is_zeroed_and_vanishes():
    env = make(5, 2, max_failures=2, failure_interval=2.0)
    rng = np.random.default_rng(0)
    opts = {"usv_xy": ring(np.arange(5) * 72.0, 200.0), "evader_xy": np.array([[FAR, 0.0], [0.0, FAR]])}
    obs, infos = env.reset(seed=0, options=opts)
    assert all(info["active"] for info in infos.values())
    obs, rewards, _, _, infos = env.step(random_actions(env, rng))
    assert all(info["active"] for info in infos.values())
    obs, rewards, _, _, infos = env.step(random_actions(env, rng))
    # The victim was still active during the step in which it failed: its reward is real.
    failed = [a for a, info in infos.items() if info["failed_now"]]
    assert len(failed) == 1 and infos[failed[0]]["active"]
    victim = failed[0]
    j = env.possible_agents.index(victim)
    for _ in range(4):  # two more steps: a second failure at t = 4
        assert all(np.all(v == 0.0) for v in obs[victim].values())
        for agent, o in obs.items():
            if agent in failed:
                continue
            assert o["friends_mask"].sum() == 4 - len(failed)  # every other active USV, none of the failed
            assert o["global_usvs"][j, ACTIVE_COL] == 0.0
        check_sets_against_brute_force(env, obs)
        obs, rewards, _, _, infos = env.step(random_actions(env, rng))
        for agent in failed:
            assert rewards[agent] == 0.0
            assert all(v == 0.0 for v in infos[agent]["reward_terms"].values())
        failed = [a for a, info in infos.items() if not info["active"] or info["failed_now"]]
    assert len(failed) == 2 and env._failures == 2


def test_failed_usv_does_not_count_for_capture():
    opts = {"usv_xy": ring([0.0, 120.0, 240.0, 30.0]), "evader_xy": np.zeros((1, 2))}
    env = make(4, 1)
    env.reset(seed=0, options=opts)
    _, _, terms, _, infos = env.step(zero_actions(env))
    assert infos["usv_0"]["new_captures"] == 1  # control: the full ring captures
    env.reset(seed=0, options=opts)
    env.usv_active[1] = False  # white-box: the USV at 120 deg has failed; 0, 30, 240 leave a 210 deg gap
    _, _, terms, _, infos = env.step(zero_actions(env))
    assert infos["usv_0"]["new_captures"] == 0 and not env.captured.any() and not any(terms.values())


def _failures_by_seed(seeds, **kw) -> tuple[list[int], list[np.ndarray]]:
    """Failures at the end of a 6 s episode (one per second allowed) and the first USV positions, per seed."""
    counts, starts = [], []
    for seed in seeds:
        env = make(5, 1, t_max=6.0, failure_interval=1.0, **kw)
        env.reset(seed=seed)
        starts.append(env.usv.xy.copy())
        while env.agents:
            env.step(zero_actions(env))
        counts.append(env._failures)
    return counts, starts


def test_failures_uniform_draws_each_episodes_cap_from_zero_to_max():
    seeds = range(40)
    counts, starts = _failures_by_seed(seeds, max_failures=4, failures_uniform=True)
    fixed, fixed_starts = _failures_by_seed(seeds, max_failures=4)
    assert fixed == [4] * 40  # control: every episode reaches the cap
    assert set(counts) == {0, 1, 2, 3, 4}  # 40 draws of 5 values: every cap occurs
    assert counts == _failures_by_seed(seeds, max_failures=4, failures_uniform=True)[0]  # seeded
    # The cap is drawn after the spawn: a seed's layout does not depend on the option.
    assert all(np.array_equal(a, b) for a, b in zip(starts, fixed_starts, strict=True))


def test_failures_uniform_must_be_a_bool():
    with pytest.raises(ValueError, match="failures_uniform must be a bool"):
        HuntConfig(failures_uniform=1)


# ---------------------------------------------------------------- rewards
def test_capture_reward_shares_sum_to_even_ring_bonus():
    cfg = HuntConfig(n_usvs=4, n_evaders=2, t_max=30.0, shared_reward=False)
    env = USVHuntEnv(cfg)
    azimuths = (0.0, 100.0, 220.0)  # gaps 100, 120, 140 degrees: captured, but unevenly
    env.reset(seed=0, options=capture_layout(azimuths, n_extra=1))
    _, rewards, _, _, infos = env.step(zero_actions(env))
    assert infos["usv_0"]["new_captures"] == 1
    rel = env.usv.xy[:3] - env.evader.xy[0]
    az = np.arctan2(rel[:, 1], rel[:, 0])
    ccw = np.array([min((az[j] - az[i]) % (2 * np.pi) for j in range(3) if j != i) for i in range(3)])
    cw = np.array([min((az[i] - az[j]) % (2 * np.pi) for j in range(3) if j != i) for i in range(3)])
    bonus = cfg.r_cap * math.exp(-cfg.k1 * np.std(ccw))  # the ccw gaps of the members are the ring's gaps
    capture = [infos[a]["reward_terms"]["capture"] for a in env.possible_agents]
    assert sum(capture) == pytest.approx(bonus, rel=1e-9)
    assert capture[3] == 0.0  # not in the ring
    assert bonus < cfg.r_cap * 0.9  # the uneven ring pays less
    # Each share is the mean of the member's two neighbouring gaps over 2 pi.
    assert capture[:3] == pytest.approx(bonus * (ccw + cw) / 2 / (2 * np.pi), rel=1e-9)
    assert rewards["usv_0"] == pytest.approx(sum(infos["usv_0"]["reward_terms"].values()))
    assert all(tuple(infos[a]["reward_terms"]) == REWARD_TERMS for a in env.possible_agents)  # names and order


def test_reward_terms_formulas_and_shared_mean():
    env = make(3, 2, max_failures=1, failure_interval=3.0)
    cfg = env.config
    rng = np.random.default_rng(5)
    env.reset(seed=0, options={"usv_xy": np.array([[0.0, 0.0], [30.0, 0.0], [0.0, 700.0]])})
    for _ in range(6):
        active_before = env.usv_active.copy()
        _, rewards, _, _, infos = env.step(random_actions(env, rng))
        uu = pairwise(env.usv.xy, env.usv.xy)
        ue = pairwise(env.usv.xy, env.evader.xy)
        totals = []
        for i, agent in enumerate(env.possible_agents):
            t = infos[agent]["reward_terms"]
            assert set(t) == {"capture", "guide", "collision", "time"}
            if not active_before[i]:
                assert rewards[agent] == 0.0
                continue
            d_tar = ue[i].min()
            guide = cfg.r_guide if d_tar <= env._d_cap else cfg.r_guide * math.exp(-cfg.k2 * (d_tar - env._d_cap))
            d_min = min(uu[i, j] for j in range(3) if j != i and active_before[j])
            assert t["guide"] == pytest.approx(guide)
            assert t["collision"] == pytest.approx(-cfg.r_crash * math.exp(-cfg.k3 * d_min))
            assert t["time"] == -cfg.r_time
            totals.append(sum(t.values()))
        assert infos["usv_0"]["fleet_reward"] == pytest.approx(np.mean(totals))
        for i, agent in enumerate(env.possible_agents):
            assert rewards[agent] == (pytest.approx(np.mean(totals)) if active_before[i] else 0.0)
    assert not env.usv_active.all()


@pytest.mark.parametrize("spirit", [0.0, 0.3, 1.0])
def test_team_spirit_mixes_the_fleet_mean_and_the_own_reward(spirit):
    """``team_spirit`` s: each active USV gets s * fleet mean + (1 - s) * its own R_i; failed ones get 0."""
    env = make(3, 2, max_failures=1, failure_interval=3.0, team_spirit=spirit)
    rng = np.random.default_rng(5)
    env.reset(seed=0, options={"usv_xy": np.array([[0.0, 0.0], [30.0, 0.0], [0.0, 700.0]])})
    owns = set()
    for _ in range(6):
        active_before = env.usv_active.copy()
        _, rewards, _, _, infos = env.step(random_actions(env, rng))
        fleet = infos["usv_0"]["fleet_reward"]
        for i, agent in enumerate(env.possible_agents):
            own = sum(infos[agent]["reward_terms"].values())
            want = spirit * fleet + (1 - spirit) * own if active_before[i] else 0.0
            assert rewards[agent] == pytest.approx(want, abs=1e-12)
            owns.add(round(own, 9))
        if spirit == 1.0:  # the paper's shared reward: every active USV gets the mean exactly
            assert {rewards[a] for a, on in zip(env.possible_agents, active_before, strict=True) if on} == {fleet}
    assert len(owns) > 2  # the own rewards differ, so the mix is tested
    assert not env.usv_active.all()


def test_team_spirit_zero_equals_individual_rewards():
    rewards = {}
    for kwargs in ({"team_spirit": 0.0}, {"shared_reward": False}):
        env = make(3, 2, **kwargs)
        env.reset(seed=3)
        rng = np.random.default_rng(1)
        rewards[tuple(kwargs)] = [list(env.step(random_actions(env, rng))[1].values()) for _ in range(5)]
    a, b = (np.array(r) for r in rewards.values())
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)
    assert np.ptp(a, axis=1).max() > 0  # the USVs' rewards differ


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"team_spirit": 1.5}, "team_spirit"),
        ({"team_spirit": -0.1}, "team_spirit"),
        ({"team_spirit": float("nan")}, "team_spirit"),
        ({"team_spirit": 0.5, "shared_reward": False}, "needs shared_reward=true"),
    ],
)
def test_team_spirit_out_of_range_is_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        HuntConfig(**kwargs)


@pytest.mark.parametrize("failures", [0, 2])
def test_episode_reward_per_step_by_term_sums_to_the_reward_per_step(failures):
    """The episode's per-term reward per step: fleet means over the active USVs, weighted, summing to the total."""
    env = make(4, 2, max_failures=failures, failure_interval=3.0, reward_weights=(1.0, 2.0, 0.5, 1.0))
    rng = np.random.default_rng(1)
    env.reset(seed=3)
    expected = dict.fromkeys(REWARD_TERMS, 0.0)
    weights = dict(zip(REWARD_TERMS, env.config.reward_weights, strict=True))
    steps = 0
    while True:
        _, _, terms, truncs, infos = env.step(random_actions(env, rng))
        active = [a for a in env.possible_agents if infos[a]["active"]]
        for term in REWARD_TERMS:
            expected[term] += weights[term] * np.mean([infos[a]["reward_terms"][term] for a in active])
        steps += 1
        if any(terms.values()) or any(truncs.values()):
            break
    by_term = infos["usv_0"]["reward_terms_per_step"]
    assert tuple(by_term) == REWARD_TERMS
    assert by_term == pytest.approx({k: v / steps for k, v in expected.items()})
    assert sum(by_term.values()) == pytest.approx(infos["usv_0"]["reward_per_step"])
    assert by_term["time"] == pytest.approx(-env.config.r_time) and by_term["collision"] < 0.0
    assert infos["usv_0"]["failures"] == failures


def test_collisions_are_counted_once_per_contact():
    env = make(3, 1)
    env.reset(seed=0, options={"usv_xy": np.array([[0.0, 0.0], [5.0, 0.0], [500.0, 0.0]])})
    _, _, _, _, infos = env.step(zero_actions(env))
    assert infos["usv_0"]["collisions"] == 1
    _, _, _, _, infos = env.step(zero_actions(env))
    assert infos["usv_0"]["collisions"] == 0  # still touching: not a new contact


def test_a_contact_between_decision_points_is_counted():
    # Head-on at 10 m/s each, 2 m apart sideways: 10.2 m apart at t = 1 s and t = 2 s, 2 m at t = 1.5 s.
    env = make(3, 1)
    env.reset(
        seed=0,
        options={
            "usv_xy": np.array([[-15.0, 0.0], [15.0, 2.0], [500.0, 0.0]]),
            "usv_psi": np.array([0.0, np.pi, 0.0]),
            "usv_v": np.array([10.0, 10.0, 0.0]),
            "evader_xy": np.array([[FAR, FAR]]),
        },
    )
    counted = []
    for _ in range(3):
        acts = {"usv_0": np.array([1.0, 0.0]), "usv_1": np.array([-1.0, 0.0]), "usv_2": np.zeros(2)}
        _, _, _, _, infos = env.step(acts)
        assert np.hypot(*(env.usv.xy[0] - env.usv.xy[1])) >= env.config.d_collision  # never at a decision point
        counted.append(infos["usv_0"]["collisions"])
    assert counted == [0, 1, 0]
    assert env.episode_metrics()["collisions_total"] == 1


def test_segment_closest_approach_matches_a_fine_sampling():
    rng = np.random.default_rng(3)
    start, end = rng.normal(0, 20, (2, 3, 7, 2))
    got = segment_closest_approach(start, end)
    s = np.linspace(0.0, 1.0, 20001)[:, None, None, None]
    brute = np.hypot(*np.moveaxis(start + s * (end - start), -1, 0)).min(axis=0)
    assert got.shape == (3, 7)
    np.testing.assert_allclose(got, brute, atol=1e-3)
    assert segment_closest_approach(start[0, 0], start[0, 0]) == pytest.approx(np.hypot(*start[0, 0]))  # at rest


# ---------------------------------------------------------------- episode ends
def test_time_limit_truncation():
    env = make(3, 1, t_max=5.0)
    env.reset(seed=0, options={"evader_xy": np.array([[FAR, 0.0]])})
    for t in range(1, 6):
        _, _, terms, truncs, infos = env.step(zero_actions(env))
        assert not any(terms.values())
        assert all(truncs.values()) == (t == 5) and any(truncs.values()) == (t == 5)
        assert all(info["TimeLimit.truncated"] == (t == 5) for info in infos.values())
    assert set(truncs) == set(env.possible_agents) == set(infos)
    assert env.agents == []
    assert infos["usv_0"]["is_success"] is False and infos["usv_0"]["completion_time"] == 5.0
    with pytest.raises(RuntimeError, match="reset"):
        env.step({})


def test_termination_when_all_captured():
    env = make(6, 2)
    opts = {
        "usv_xy": np.vstack([ring([0, 120, 240]), ring([60, 180, 300], centre=(2000.0, 0.0))]),
        "evader_xy": np.array([[0.0, 0.0], [2000.0, 0.0]]),
    }
    env.reset(seed=0, options=opts)
    _, _, terms, truncs, infos = env.step(zero_actions(env))
    assert all(terms.values()) and not any(truncs.values())
    assert all(info["TimeLimit.truncated"] is False for info in infos.values())
    assert infos["usv_0"]["new_captures"] == 2
    assert infos["usv_0"]["is_success"] is True and infos["usv_0"]["completion_time"] == env.config.dt
    assert env.agents == []


# ---------------------------------------------------------------- determinism and start layout
def rollout(seed: int, n=7, m=4):
    env = make(n, m, max_failures=2, failure_interval=5.0)
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    trace = [obs]
    while env.agents:
        obs, rewards, *_ = env.step(random_actions(env, rng))
        trace.append((obs, rewards))
    return trace


def assert_trees_equal(a, b):
    if isinstance(a, dict):
        assert a.keys() == b.keys()
        for k in a:
            assert_trees_equal(a[k], b[k])
    elif isinstance(a, list | tuple):
        assert len(a) == len(b)
        for x, y in zip(a, b, strict=True):
            assert_trees_equal(x, y)
    else:
        assert np.array_equal(a, b)


def test_same_seed_same_episode():
    assert_trees_equal(rollout(3), rollout(3))


def test_reset_with_same_seed_restarts_the_same_layout():
    env = make(7, 4)
    env.reset(seed=11)
    first = (env.usv.xy.copy(), env.evader.xy.copy())
    env.reset(seed=12)
    env.reset(seed=11)
    assert np.array_equal(env.usv.xy, first[0]) and np.array_equal(env.evader.xy, first[1])


def test_different_seeds_different_layouts():
    env = make(7, 4)
    layouts = []
    for seed in range(5):
        env.reset(seed=seed)
        layouts.append(np.concatenate([env.usv.psi[:1], env.evader.xy.ravel()]))
    for i in range(5):
        for j in range(i + 1, 5):
            assert not np.allclose(layouts[i], layouts[j])


@pytest.mark.parametrize(("n", "m"), [(1, 3), (3, 1), (7, 4), (12, 6), (24, 12), (2, 6)])
def test_start_layout(n, m):
    env = make(n, m)
    cfg = env.config
    for seed in range(5):
        env.reset(seed=seed)
        usv = env.usv
        assert np.all(usv.v == 0.0) and np.all(usv.omega == 0.0)
        assert np.all(usv.psi == usv.psi[0])
        heading = np.array([math.cos(usv.psi[0]), math.sin(usv.psi[0])])
        steps = np.diff(usv.xy, axis=0)
        assert np.linalg.norm(steps, axis=1) == pytest.approx(np.full(n - 1, cfg.spawn_spacing))
        assert steps @ heading == pytest.approx(np.zeros(n - 1), abs=1e-9)  # abreast: normal to the heading
        assert np.all(steps @ steps[0] > 0) if n > 1 else True  # one straight line
        assert usv.xy.mean(axis=0) == pytest.approx([0.0, 0.0], abs=1e-9)
        ee = pairwise(env.evader.xy, env.evader.xy) + np.diag(np.full(m, np.inf))
        assert ee.min() >= 2 * cfg.d_cap
        assert np.all(env.evader.v == 0.0)
        assert not env.captured.any()


def test_most_evaders_start_in_view():
    env = make(12, 6)
    seen = []
    for seed in range(10):
        env.reset(seed=seed)
        seen.append((pairwise(env.usv.xy, env.evader.xy).min(axis=0) < env.config.d_obs).mean())
    assert np.mean(seen) > 0.5


# ---------------------------------------------------------------- reset options
def test_reset_options_place_every_entity_exactly():
    env = make(3, 2)
    opts = {
        "usv_xy": np.array([[1.0, 2.0], [3.0, -4.0], [-50.0, 60.0]]),
        "usv_psi": np.array([0.1, -0.2, 3.0]),
        "usv_v": np.array([0.0, 2.5, 10.0]),
        "evader_xy": np.array([[400.0, 0.0], [-300.0, 250.0]]),
        "evader_psi": np.array([1.0, -1.5]),
        "evader_v": np.array([1.0, 4.0]),
    }
    obs, _ = env.reset(seed=0, options=opts)
    for key in opts:
        kind, attr = key.split("_")
        assert np.array_equal(getattr(getattr(env, "usv" if kind == "usv" else "evader"), attr), opts[key]), key
    vel = obs["usv_1"]["self"][:2] * env.config.usv_v_max
    assert vel == pytest.approx(2.5 * np.array([math.cos(-0.2), math.sin(-0.2)]), abs=1e-5)
    opts["usv_xy"][0] = 99.0  # the env holds a copy
    assert env.usv.xy[0, 0] == 1.0


@pytest.mark.parametrize(
    ("options", "match"),
    [
        ({"usv_pos": np.zeros((3, 2))}, "usv_pos"),
        ({"usv_xy": np.zeros((2, 2))}, "usv_xy"),
        ({"usv_xy": np.zeros(6)}, "usv_xy"),
        ({"evader_xy": np.zeros((2, 3))}, "evader_xy"),
        ({"usv_psi": np.zeros((3, 1))}, "usv_psi"),
        ({"evader_v": np.zeros(3)}, "evader_v"),
        ({"usv_xy": np.full((3, 2), np.nan)}, "usv_xy"),
        ({"difficulty": 2.0}, "difficulty"),
    ],
)
def test_bad_reset_options_raise(options, match):
    with pytest.raises(ValueError, match=match):
        make(3, 2).reset(seed=0, options=options)


# ---------------------------------------------------------------- actions
def test_nan_actions_raise_naming_the_agent():
    env = make(3, 1)
    env.reset(seed=0)
    acts = zero_actions(env)
    acts["usv_1"] = np.array([np.nan, 0.0])
    with pytest.raises(ValueError, match="usv_1"):
        env.step(acts)
    acts["usv_1"] = np.array([0.0, np.inf])
    with pytest.raises(ValueError, match="usv_1"):
        env.step(acts)


def test_step_batch_matches_step_and_rejects_bad_actions():
    a, b = make(4, 2), make(4, 2)
    a.reset(seed=5)
    b.reset(seed=5)
    rng = np.random.default_rng(0)
    for _ in range(5):
        acts = rng.uniform(-1, 1, (4, 2))
        obs_a, rew_a, *_ = a.step(dict(zip(a.possible_agents, acts, strict=True)))
        batch, rew_b, done, trunc, infos = b.step_batch(acts)
        assert np.array_equal(rew_b, [rew_a[x] for x in a.possible_agents]) and len(infos) == 4
        for key, value in batch.items():
            assert np.array_equal(value, np.stack([obs_a[x][key] for x in a.possible_agents]))
    with pytest.raises(ValueError, match=r"shape \(4, 2\), got \(3, 2\)"):
        b.step_batch(np.zeros((3, 2)))
    bad = np.zeros((4, 2))
    bad[2, 1] = np.nan
    with pytest.raises(ValueError, match="usv_2"):
        b.step_batch(bad)


def test_missing_or_misshapen_actions_raise():
    env = make(3, 1)
    env.reset(seed=0)
    acts = zero_actions(env)
    del acts["usv_2"]
    with pytest.raises(ValueError, match="usv_2"):
        env.step(acts)
    with pytest.raises(ValueError, match="usv_0"):
        env.step({**zero_actions(env), "usv_0": np.zeros(3)})
    with pytest.raises(ValueError, match=r"unknown agent\(s\) \['usv_99'\]; the agents are 'usv_0'..'usv_2'"):
        env.step({**zero_actions(env), "usv_99": np.zeros(2)})


def test_out_of_range_actions_are_clipped():
    a, b = make(3, 1), make(3, 1)
    obs_a, _ = a.reset(seed=4)
    b.reset(seed=4)
    big = {"usv_0": np.array([7.0, -3.0]), "usv_1": np.array([-1e6, 0.5]), "usv_2": np.array([0.2, 2.0])}
    clipped = {k: np.clip(v, -1.0, 1.0) for k, v in big.items()}
    for _ in range(3):
        obs_a, rew_a, *_ = a.step(big)
        obs_b, rew_b, *_ = b.step(clipped)
        assert_trees_equal(obs_a, obs_b)
        assert rew_a == rew_b
    assert obs_a["usv_0"]["self"][2:].tolist() == [1.0, -1.0]


# ---------------------------------------------------------------- curriculum
def test_difficulty_zero_scales_evader_speed_and_d_cap():
    env = make(3, 1, difficulty=0.0)
    env.reset(seed=0)
    assert env._evader_limits.v_max == pytest.approx(0.4 * 5.0)
    assert env._d_cap == pytest.approx(2 * 150.0)
    # Behaviour: a ring of radius 200 m captures at d = 0 but not at d = 1.
    opts = {"usv_xy": ring([0, 120, 240], 200.0), "evader_xy": np.zeros((1, 2))}
    env.reset(seed=0, options=opts)
    _, _, terms, _, _ = env.step(zero_actions(env))
    assert all(terms.values())
    env.reset(seed=0, options={**opts, "difficulty": 1.0})
    assert env._d_cap == pytest.approx(150.0)
    _, _, terms, _, _ = env.step(zero_actions(env))
    assert not any(terms.values())


def test_slow_evaders_at_difficulty_zero():
    env = make(3, 1, difficulty=0.0)
    env.reset(seed=0, options={"usv_xy": ring([0, 90, 180], 300.0), "evader_xy": np.zeros((1, 2))})
    top = 0.0
    for _ in range(10):
        env.step(zero_actions(env))
        top = max(top, float(env.evader.v.max()))
    assert 1.99 < top <= 2.0 + 1e-9  # flees at the reduced v_max, never faster


def test_set_difficulty():
    env = make(3, 1)
    env.set_difficulty(0.5)
    env.reset(seed=0)
    assert env._d_cap == pytest.approx(225.0)
    for bad in (-0.1, 1.5):
        with pytest.raises(ValueError, match="difficulty"):
            env.set_difficulty(bad)
    assert env.difficulty == 0.5


def test_set_difficulty_mid_episode_waits_for_the_reset():
    """A pending difficulty changes nothing in the running episode: not what it reports, not the
    memory's speed cap for lost evaders (memory_speed < 1)."""
    runs = []
    for pending in (None, 1.0):
        env = make(6, 3, difficulty=0.0, evader_memory=True, memory_speed=0.5, t_max=120.0)
        obs, _ = env.reset(seed=3)
        if pending is not None:
            env.set_difficulty(pending)
        steps, lost = [(obs, {})], 0
        for _ in range(100):
            obs, rew, _, _, infos = env.step(zero_actions(env))
            steps.append((obs, rew, {a: info["difficulty"] for a, info in infos.items()}))
            lost += sum(int(o["evader_memory_mask"].sum()) for o in obs.values())
        assert lost > 100  # lost evaders are dead-reckoned: the cap is exercised
        runs.append((steps, env.episode_difficulty, env.difficulty))
    (plain, d_plain, _), (changed, d_running, d_next) = runs
    assert d_plain == d_running == 0.0 and d_next == 1.0
    for a, b in zip(plain, changed, strict=True):
        assert_trees_equal(a, b)


def test_no_failure_on_the_step_that_ends_the_hunt():
    env = make(3, 1, max_failures=2, failure_interval=1.0)
    env.reset(seed=0, options={"usv_xy": ring([0, 120, 240], 100.0), "evader_xy": np.zeros((1, 2))})
    _, _, terms, _, infos = env.step(zero_actions(env))
    assert all(terms.values())  # captured on the first step, a failure step
    assert not any(info["failed_now"] for info in infos.values()) and env.usv_active.all()
    assert {info["failures"] for info in infos.values()} == {0}


def test_no_failure_on_the_step_that_truncates():
    # t_max a multiple of the failure interval, the cap not reached: the last step would fail a USV.
    env = make(4, 2, max_failures=2, failure_interval=15.0, t_max=30.0)
    env.reset(seed=0, options={"usv_xy": ring([0, 90, 180, 270], 100.0), "evader_xy": [[5e4, 0.0], [-5e4, 0.0]]})
    while env.agents:
        _, _, _, truncs, infos = env.step(zero_actions(env))
    assert all(truncs.values()) and env.time == 30.0
    assert {info["failures"] for info in infos.values()} == {1}  # the one at 15 s, not at 30 s
    assert int(env.usv_active.sum()) == 3


def test_failed_completion_time_is_the_episodes_length():
    # dt does not divide t_max: the episode runs whole steps past it, and a failure counts them all.
    env = make(3, 1, dt=3.0, t_max=10.0)
    env.reset(seed=0, options={"usv_xy": ring([0, 90, 180], 100.0), "evader_xy": [[5e4, 0.0]]})
    while env.agents:
        env.step(zero_actions(env))
    metrics = env.episode_metrics()
    assert not metrics["is_success"] and env.config.n_steps == 4
    assert metrics["completion_time"] == 12.0 == env.time


def test_evader_strategy_by_name_or_callable():
    with pytest.raises(ValueError, match="evader_strategy"):
        make(3, 1, evader_strategy="teleport")
    env = pettingzoo.make("parallel", ENV_ID, n_usvs=3, n_evaders=1, evader_strategy="apf")
    assert env.unwrapped.config.evader_strategy == "apf"
    env.reset(seed=0)
    env.step(zero_actions(env))

    def still(view):
        return np.zeros(len(view.evader_xy)), view.evader_psi

    env = make(3, 1, evader_strategy=still)
    env.reset(seed=0, options={"usv_xy": ring([0, 90, 180], 300.0), "evader_xy": np.zeros((1, 2))})
    env.step(zero_actions(env))
    assert env.evader.v[0] == 0.0 and np.array_equal(env.evader.xy[0], [0.0, 0.0])


# ---------------------------------------------------------------- SuperSuit / SB3
def test_supersuit_vec_env():
    n, m, copies = 3, 2, 2
    env = usv_hunt_v0.parallel_env(n_usvs=n, n_evaders=m, t_max=4.0)
    vec = supersuit.pettingzoo_env_to_vec_env_v1(env)
    venv = supersuit.concat_vec_envs_v1(vec, copies, num_cpus=0, base_class="stable_baselines3")
    k = n * copies
    assert venv.num_envs == k
    obs = venv.reset()
    space = env.observation_space("usv_0")
    for key, sub in space.spaces.items():
        assert obs[key].shape == (k, *sub.shape), key
    rng = np.random.default_rng(0)
    for t in range(1, 6):
        obs, rewards, dones, infos = venv.step(rng.uniform(-1, 1, (k, 2)).astype(np.float32))
        assert rewards.shape == (k,) and dones.shape == (k,) and len(infos) == k
        assert obs["friends"].shape == (k, n - 1, 8)
        assert dones.all() == (t == 4)
        assert all(info["TimeLimit.truncated"] == (t == 4) for info in infos)
    venv.close()


# ---------------------------------------------------------------- several worlds in one batch
def _world_state(env: USVHuntEnv) -> list[np.ndarray]:
    return [env.usv.xy, env.usv.psi, env.usv.v, env.evader.xy, env.evader.v, env.captured, env.usv_active]


def _run_worlds(seeds, difficulties, together: bool, steps: int = 40, strategy=None, per_world=None, **kw):
    """Step worlds with the given seeds and curriculum levels, jointly or one by one; record everything."""
    from usvhunt_sb3.envs.usv_hunt import step_worlds

    per_world = per_world or [{} for _ in seeds]
    envs = [make(5, 2, evader_strategy=strategy, **{**kw, **extra}) for extra in per_world]
    for env, seed, d in zip(envs, seeds, difficulties, strict=True):
        env.reset(seed=seed, options={"difficulty": d})
    rng = np.random.default_rng(3)
    record = []
    for _ in range(steps):
        acts = [rng.uniform(-1.3, 1.3, (5, 2)) for _ in envs]
        live = [i for i, env in enumerate(envs) if env.agents]
        if not live:
            break
        if together:
            stacked, results = step_worlds([envs[i] for i in live], [acts[i] for i in live])
            assert all(np.array_equal(stacked[k][j], r[0][k]) for j, r in enumerate(results) for k in stacked)
        else:
            results = [envs[i].step_batch(acts[i]) for i in live]
        for batch, rewards, done, trunc, infos in results:
            record.append(([batch[k].copy() for k in sorted(batch)], rewards.copy(), done, trunc, infos))
    return record


def _assert_same_records(a, b):
    assert len(a) == len(b) > 0
    for (obs_a, rew_a, d_a, t_a, inf_a), (obs_b, rew_b, d_b, t_b, inf_b) in zip(a, b, strict=True):
        assert all(np.array_equal(x, y) for x, y in zip(obs_a, obs_b, strict=True))
        assert np.array_equal(rew_a, rew_b) and (d_a, t_a) == (d_b, t_b) and inf_a == inf_b


def test_step_worlds_equals_stepping_one_by_one():
    """Moving worlds as one physics batch gives bit-identical steps, also at different curriculum levels
    (per-world evader limits), with failures and captures on, and through episode ends."""
    kw = dict(t_max=15.0, max_failures=2, failure_interval=3.0, d_cap=150.0, alpha_cap=6.2)
    for difficulties in ((1.0, 1.0, 1.0), (0.0, 0.5, 1.0)):
        together = _run_worlds((1, 2, 3), difficulties, True, **kw)
        alone = _run_worlds((1, 2, 3), difficulties, False, **kw)
        _assert_same_records(together, alone)
        # The run covers captures, failures and episode ends.
        infos = [info for *_, step_infos in together for info in step_infos]
        assert max(i["n_captured"] for i in infos) >= 1 and not all(i["active"] for i in infos)
        assert any(r[2] or r[3] for r in together)
    # Worlds of one size but different parameters share no numpy call, but may be stepped together.
    mixed = [{"alpha_cap": 6.2}, {"alpha_cap": 3.0, "d_obs": 300.0}, {"alpha_cap": 6.2}]
    kw.pop("alpha_cap")
    together = _run_worlds((1, 2, 3), (1.0, 1.0, 1.0), True, per_world=mixed, **kw)
    _assert_same_records(together, _run_worlds((1, 2, 3), (1.0, 1.0, 1.0), False, per_world=mixed, **kw))


def test_step_worlds_with_an_unbatched_strategy():
    """A strategy registered without ``batched`` sees one world at a time, with the same result."""
    from usvhunt_sb3.envs.evaders import apf_strategy, is_batched_strategy, register_evader_strategy

    calls = []

    def one_world(view):
        calls.append(view.evader_xy.shape)
        return apf_strategy(view)

    register_evader_strategy("test_one_world", one_world)
    assert not is_batched_strategy(one_world)
    register_evader_strategy("test_apf_alias", apf_strategy)  # batched=None keeps what is known
    assert is_batched_strategy(apf_strategy)
    together = _run_worlds((4, 5), (1.0, 1.0), True, steps=10, strategy="test_one_world")
    assert set(calls) == {(2, 2)}  # never a batch of worlds
    _assert_same_records(together, _run_worlds((4, 5), (1.0, 1.0), True, steps=10))  # plain apf, batched


def test_step_worlds_checks_every_world_before_moving():
    from usvhunt_sb3.envs.usv_hunt import step_worlds

    envs = [make(3, 1) for _ in range(3)]
    for k, env in enumerate(envs):
        env.reset(seed=k)
    before = [[x.copy() for x in _world_state(env)] for env in envs]
    acts = [np.zeros((3, 2)) for _ in envs]
    acts[2][1, 0] = np.nan
    with pytest.raises(ValueError, match="usv_1"):
        step_worlds(envs, acts)
    with pytest.raises(ValueError, match="one action array per world"):
        step_worlds(envs, acts[:2])
    with pytest.raises(ValueError, match="worlds of one size"):
        step_worlds([*envs[:2], make(4, 1)], [np.zeros((3, 2)), np.zeros((3, 2)), np.zeros((4, 2))])
    for env, saved in zip(envs, before, strict=True):
        assert all(np.array_equal(x, y) for x, y in zip(_world_state(env), saved, strict=True))
        assert env._t == 0


def test_unhashable_strategy_and_duplicate_worlds():
    """A callable dataclass instance (unhashable) works as a strategy; one world twice is refused."""
    from dataclasses import dataclass

    from usvhunt_sb3.envs.evaders import apf_strategy, is_batched_strategy, register_evader_strategy
    from usvhunt_sb3.envs.usv_hunt import step_worlds

    @dataclass
    class Slower:
        factor: float = 0.9

        def __call__(self, view):
            v, psi = apf_strategy(view)
            return self.factor * v, psi

    strategy = Slower()
    register_evader_strategy("test_slower", strategy)
    assert not is_batched_strategy(strategy)
    env = make(3, 1, evader_strategy=strategy)
    env.reset(seed=0)
    env.step_batch(np.zeros((3, 2)))
    with pytest.raises(ValueError, match="same world twice"):
        step_worlds([env, env], [np.zeros((3, 2))] * 2)


def test_guidance_with_every_evader_captured_and_k2_zero():
    """With no target left the guidance term is r_guide, without a 0 * inf warning when k2 = 0."""
    import warnings

    from usvhunt_sb3.envs.usv_hunt import _rewards_of

    env = make(3, 1, k2=0.0)
    env.reset(seed=0)
    env.captured[:] = True
    env._update_geometry()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        _, terms = _rewards_of([env], [np.zeros(1, bool)], [env._rings])[0]
    assert np.all(terms["guide"] == env.config.r_guide)


def test_observed_active_tells_failed_usvs_from_the_observation():
    env = make(4, 1, max_failures=2, failure_interval=1.0)
    obs, _ = env.reset(seed=0)
    for _ in range(2):
        obs, *_ = env.step(zero_actions(env))
    batch = {k: np.stack([obs[a][k] for a in env.possible_agents]) for k in obs["usv_0"]}
    assert (~env.usv_active).sum() == 2
    np.testing.assert_array_equal(observed_active(batch), env.usv_active)
    actor = {k: v for k, v in batch.items() if not k.startswith("global_")}
    np.testing.assert_array_equal(observed_active(actor), env.usv_active)  # without the critic's keys
    time_major = {k: v[None] for k, v in actor.items()}
    np.testing.assert_array_equal(observed_active(time_major, batch_ndim=2), env.usv_active[None])


def test_a_config_that_is_no_hunt_config_and_an_action_array_are_named():
    for bad in ("12v6", {"n_usvs": 4}):
        with pytest.raises(TypeError, match="config must be a HuntConfig or None.*from_scenario"):
            USVHuntEnv(bad)
    env = USVHuntEnv(HuntConfig(n_usvs=3, n_evaders=1))
    env.reset(seed=0)
    with pytest.raises(TypeError, match=r"step\(\) takes a dict .*use step_batch\(\)"):
        env.step(np.zeros((3, 2)))
