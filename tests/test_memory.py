"""Tests of the evader memory observation (HuntConfig.evader_memory, an extension)."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th

from usvhunt_sb3.config import HuntConfig
from usvhunt_sb3.envs.usv_hunt import MEMORY_FEATURES, MEMORY_FORGET_FRACTION, USVHuntEnv
from usvhunt_sb3.evaluation import evaluate, load_model, observes_evader_memory
from usvhunt_sb3.policies.scripted import HeuristicPolicy, stack_observations
from usvhunt_sb3.vec_env import make_vec_env

KEYS = ("evader_memory", "evader_memory_mask")
SPOT = 380.0  # in view (d_obs 400) and beyond the forgetting distance (0.9 d_obs)


def _observe(env: USVHuntEnv) -> dict[str, np.ndarray]:
    env._update_geometry()
    return env._observations()


def _two_usvs_one_evader(evader_v: float = 0.0, **config: float) -> USVHuntEnv:
    """USV 0 at the origin sees an evader 380 m east; USV 1 is 2 km west and never sees it."""
    env = USVHuntEnv(HuntConfig(n_usvs=2, n_evaders=1, evader_memory=True, **config))
    env.reset(
        seed=0,
        options={
            "usv_xy": [[0.0, 0.0], [-2000.0, 0.0]],
            "usv_v": [0.0, 0.0],
            "evader_xy": [[SPOT, 0.0]],
            "evader_psi": [0.0],
            "evader_v": [evader_v],
        },
    )
    return env


def test_off_by_default_and_keys_when_on():
    assert not set(KEYS) & set(USVHuntEnv().observation_space("usv_0").spaces)
    env = USVHuntEnv(HuntConfig(n_usvs=4, n_evaders=2, evader_memory=True))
    space = env.observation_space("usv_0")
    assert space["evader_memory"].shape == (2, len(MEMORY_FEATURES)) and space["evader_memory_mask"].shape == (2,)
    obs, _ = env.reset(seed=3)
    assert all(space.contains(o) for o in obs.values())
    assert all(o["evader_memory_mask"].sum() == 0 for o in obs.values())  # nothing remembered yet


@pytest.mark.parametrize("value", [1, "yes", None])
def test_bad_value_names_the_field(value):
    with pytest.raises(ValueError, match="evader_memory must be a bool"):
        HuntConfig(evader_memory=value)


def test_last_sighting_is_shown_only_out_of_sight_and_only_to_who_saw_it():
    env = _two_usvs_one_evader()
    obs = _observe(env)
    assert obs["evaders_mask"][0, 0] == 1 and obs["evader_memory_mask"].sum() == 0  # in view: not a memory
    env.evader.xy[:] = [[900.0, 0.0]]  # it moves away unseen
    env._t += 5
    obs = _observe(env)
    assert obs["evaders_mask"][0, 0] == 0
    assert obs["evader_memory_mask"].tolist() == [[1.0], [0.0]]  # USV 1 never saw it
    d_comm, t_max = env.config.d_comm, env.config.t_max
    np.testing.assert_allclose(
        obs["evader_memory"][0, 0], [SPOT / d_comm, SPOT / d_comm, 0, 0, 0, 5 / t_max], atol=1e-6
    )
    assert not obs["evader_memory"][1].any()  # padding rows are zero


def test_memory_is_dead_reckoned_with_the_last_seen_velocity():
    env = _two_usvs_one_evader(evader_v=2.0)  # heading east at 2 m/s when last seen
    _observe(env)
    env.evader.xy[:] = [[5000.0, 0.0]]
    env.evader.v[:] = 0.0
    env._t += 10
    obs = _observe(env)
    assert obs["evader_memory"][0, 0, 1] == pytest.approx((SPOT + 2.0 * 10) / env.config.d_comm, abs=1e-6)
    assert obs["evader_memory"][0, 0, 3] == pytest.approx(2.0 / (2 * env.config.usv_v_max), abs=1e-6)


@pytest.mark.parametrize("memory_speed", [0.5, 0.2])
def test_memory_speed_caps_the_dead_reckoned_speed(memory_speed):
    env = _two_usvs_one_evader(evader_v=4.0, memory_speed=memory_speed)  # east at 4 m/s when last seen
    _observe(env)
    cap = memory_speed * env.config.evader_v_max  # 2.5 or 1 m/s
    env.evader.xy[:] = [[5000.0, 0.0]]
    env._t += 10
    obs = _observe(env)
    assert obs["evader_memory"][0, 0, 1] == pytest.approx((SPOT + cap * 10) / env.config.d_comm, abs=1e-6)
    assert obs["evader_memory"][0, 0, 3] == pytest.approx(cap / (2 * env.config.usv_v_max), abs=1e-6)


def test_memory_speed_is_checked_and_needs_the_memory():
    with pytest.raises(ValueError, match=r"memory_speed.*\[0, 1\]"):
        HuntConfig(evader_memory=True, memory_speed=1.5)
    with pytest.raises(ValueError, match="memory_speed=0.5 needs evader_memory=true"):
        HuntConfig(memory_speed=0.5)


def test_a_spot_found_empty_is_forgotten_for_good():
    env = _two_usvs_one_evader()
    _observe(env)
    env.evader.xy[:] = [[3000.0, 0.0]]
    env.usv.xy[0] = [SPOT - MEMORY_FORGET_FRACTION * env.config.d_obs - 5.0, 0.0]  # just too far to judge
    assert _observe(env)["evader_memory_mask"][0, 0] == 1
    env.usv.xy[0] = [100.0, 0.0]  # 280 m from the spot: I would see it there, and do not
    assert _observe(env)["evader_memory_mask"][0, 0] == 0
    env.usv.xy[0] = [-500.0, 0.0]  # far again: still forgotten
    assert _observe(env)["evader_memory_mask"][0, 0] == 0
    env.evader.xy[:] = [[-500.0 + SPOT, 0.0]]  # seen again: remembered afresh once out of view
    _observe(env)
    env.evader.xy[:] = [[3000.0, 0.0]]
    assert _observe(env)["evader_memory_mask"][0, 0] == 1


def _memory_trace(seed: int, steps: int = 60, **config: bool) -> list[np.ndarray]:
    cfg = HuntConfig(n_usvs=6, n_evaders=3, evader_memory=True, **config)
    env, policy = USVHuntEnv(cfg), HeuristicPolicy(cfg)
    obs, _ = env.reset(seed=seed)
    trace = []
    for _ in range(steps):
        batch = stack_observations(obs, env.possible_agents)
        trace.append(np.concatenate([batch["evader_memory"].ravel(), batch["evader_memory_mask"].ravel()]))
        action = policy(batch)
        obs, *_ = env.step({a: action[i] for i, a in enumerate(env.possible_agents)})
    return trace


def test_same_seed_same_memory_and_memory_is_used():
    a, b = _memory_trace(4), _memory_trace(4)
    np.testing.assert_array_equal(np.stack(a), np.stack(b))
    assert max(t[-18:].sum() for t in a) > 0  # some USV remembered an evader out of sight


def test_vec_env_matches_single_world():
    """The batched observation of several worlds holds each world's own memory."""
    venv = make_vec_env("6v3", n_envs=2, seed=5, evader_memory=True)
    obs = venv.reset()
    assert obs["evader_memory"].shape == (12, 3, len(MEMORY_FEATURES))
    policy = HeuristicPolicy(HuntConfig(n_usvs=6, n_evaders=3))
    seen = 0.0
    for _ in range(40):
        obs, *_ = venv.step(policy({k: v for k, v in obs.items() if not k.startswith("global_")}))
        seen += obs["evader_memory_mask"].sum()
    assert seen > 0
    venv.close()


def test_model_trained_with_memory_is_evaluated_with_it(tmp_path, tiny_model):
    path = tiny_model(tmp_path / "memory.zip", evader_memory=True)
    loaded = load_model(path, "12v6")  # the config says nothing of the memory: the model decides
    assert observes_evader_memory(loaded.observation_space)
    assert not observes_evader_memory(USVHuntEnv().observation_space("usv_0"))
    result = evaluate(path, "6v3", episodes=1, t_max=20.0)
    assert result["evader_memory"] is True
    assert evaluate("heuristic", "6v3", episodes=1, t_max=20.0)["evader_memory"] is False


def test_grid_baselines_place_the_memory_too():
    """The histogram and minimap encoders know where the memory rows' positions are."""
    from usvhunt_sb3.extractors import HistogramExtractor, MinimapExtractor

    venv = make_vec_env("6v3", n_envs=1, seed=0, evader_memory=True)
    obs = {k: th.as_tensor(v) for k, v in venv.reset().items()}
    for cls in (HistogramExtractor, MinimapExtractor):
        without = cls(make_vec_env("6v3", n_envs=1, seed=0).observation_space)
        extractor = cls(venv.observation_space)
        assert "evader_memory" in extractor.channels and extractor.n_channels == without.n_channels + 1
        assert extractor(obs).shape == (6, extractor.features_dim)
    venv.close()


def _relay_world(
    share: bool, gap: float = 700.0, evader_xy: tuple[float, float] = (SPOT, 0.0), evader_v: float = 3.0
) -> USVHuntEnv:
    """USV 0 at the origin sees an evader 380 m east (``evader_xy``); USV 1 is ``gap`` m west, out of its view."""
    env = USVHuntEnv(HuntConfig(n_usvs=3, n_evaders=1, evader_memory=True, share_sightings=share))
    env.reset(
        seed=0,
        options={
            "usv_xy": [[0.0, 0.0], [-gap, 0.0], [-5000.0, 0.0]],  # USV 2: out of everyone's d_comm
            "usv_v": [0.0, 0.0, 0.0],
            "evader_xy": [list(evader_xy)],
            "evader_psi": [0.0],
            "evader_v": [evader_v],
        },
    )
    return env


def test_shared_sightings_reach_friends_in_range_only():
    obs = _observe(_relay_world(share=False))
    assert obs["evader_memory_mask"][:, 0].tolist() == [0.0, 0.0, 0.0]
    env = _relay_world(share=True)
    obs = _observe(env)
    # USV 0 sees it (evaders set, not memory); USV 1 hears it at its true spot, age 0; USV 2 is out of range.
    assert obs["evaders_mask"][0, 0] == 1 and obs["evaders_mask"][1, 0] == 0
    assert obs["evader_memory_mask"][:, 0].tolist() == [0.0, 1.0, 0.0]
    d_comm = env.config.d_comm
    rel = SPOT + 700.0  # under d_comm: the memory features saturate beyond it
    np.testing.assert_allclose(
        obs["evader_memory"][1, 0], [rel / d_comm, rel / d_comm, 0, 3.0 / (2 * env.config.usv_v_max), 0, 0], atol=1e-6
    )
    # Once nobody in range sees it, the relayed sighting is dead-reckoned like my own memory.
    env.evader.xy[:] = [[5000.0, 3000.0]]
    env._t += 10
    obs = _observe(env)
    assert obs["evader_memory_mask"][:, 0].tolist() == [1.0, 1.0, 0.0]
    assert obs["evader_memory"][1, 0, 1] == pytest.approx((rel + 30.0) / d_comm, abs=1e-6)
    assert obs["evader_memory"][1, 0, 5] == pytest.approx(10 / env.config.t_max, abs=1e-6)


def test_a_failed_friend_relays_nothing():
    env = _relay_world(share=True, evader_xy=(3000.0, 0.0))  # nobody sees it at the start
    env.usv_active[0] = False
    env.evader.xy[:] = [[SPOT, 0.0]]  # in what was USV 0's view
    assert _observe(env)["evader_memory_mask"].sum() == 0


def test_shared_sightings_need_the_memory_and_a_bool():
    with pytest.raises(ValueError, match="share_sightings=true needs evader_memory=true"):
        HuntConfig(share_sightings=True)
    with pytest.raises(ValueError, match="share_sightings must be a bool"):
        HuntConfig(evader_memory=True, share_sightings="yes")


def test_shared_sightings_same_seed_same_episode():
    a, b = _memory_trace(4, steps=40, share_sightings=True), _memory_trace(4, steps=40, share_sightings=True)
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    assert sum(float(x[-18:].sum()) for x in a) > 0  # something was remembered or relayed


@pytest.mark.parametrize("share", [False, True])
def test_heuristic_searches_an_observed_relayed_sighting(share):
    # The evader is north of USV 0, 1,080 m from USV 1 and out of its view.
    env = _relay_world(share, evader_xy=(0.0, SPOT), evader_v=0.0)
    batch = _observe(env)
    plain = HeuristicPolicy(env.config)(batch)[1]
    observed = HeuristicPolicy(env.config, observed_memory=1)(batch)[1]
    # Without the relay (or without reading it) USV 1 closes on its friend, due east.
    assert np.arctan2(plain[1], plain[0]) == pytest.approx(0.0, abs=1e-6)
    want = np.arctan2(SPOT, 700.0) if share else 0.0  # with it, on the spot USV 0 sees
    assert np.arctan2(observed[1], observed[0]) == pytest.approx(want, abs=1e-4)


def test_heuristic_observed_memory_is_a_switch():
    from usvhunt_sb3.policies.scripted import parse_heuristic_spec

    with pytest.raises(ValueError, match=r"observed_memory=0.5 is a switch: allowed 0 or 1"):
        HeuristicPolicy(HuntConfig(), observed_memory=0.5)
    with pytest.raises(ValueError, match="is a switch"):  # the paths that check a spec or teacher_kwargs
        parse_heuristic_spec("heuristic:observed_memory=0.5")
    assert HeuristicPolicy(HuntConfig(), observed_memory=1).params["observed_memory"] == 1.0


def test_a_failed_friend_hears_nothing():
    env = _relay_world(share=True, evader_xy=(3000.0, 0.0))
    env.usv_active[1] = False  # the would-be receiver fails; USV 0 sees the evader
    env.evader.xy[:] = [[SPOT, 0.0]]
    obs = _observe(env)
    assert obs["evaders_mask"][0, 0] == 1 and obs["evader_memory_mask"].sum() == 0
    assert env._mem_ok[1, 0] == 0  # nor is it stored for later: a failed USV hears nothing


def test_a_model_without_the_memory_refuses_a_relay_world(tmp_path):
    from usvhunt_sb3.evaluation import _with_memory

    relay = HuntConfig(evader_memory=True, share_sightings=True)
    assert _with_memory(relay, True) is relay
    with pytest.raises(ValueError, match="share_sightings=true relays sightings into the evader memory"):
        _with_memory(relay, False)
    assert _with_memory(HuntConfig(), True).evader_memory


def _news_world(share: bool) -> USVHuntEnv:
    """A chain of USVs 700 m apart (0, 1, 2; each hears its neighbours only) and USV 3 far off.

    USV 1 saw the evader at the start; the evader is then 380 m east of USV 0, in its view only.
    """
    env = USVHuntEnv(HuntConfig(n_usvs=4, n_evaders=1, evader_memory=True, share_captures=share))
    env.reset(
        seed=0,
        options={
            "usv_xy": [[0.0, 0.0], [-700.0, 0.0], [-1400.0, 0.0], [-9000.0, 0.0]],
            "usv_v": [0.0] * 4,
            "evader_xy": [[-320.0, 0.0]],  # 320 m from USV 0, 380 m from USV 1
            "evader_psi": [0.0],
            "evader_v": [0.0],
        },
    )
    _observe(env)
    env.evader.xy[:] = [[SPOT, 0.0]]
    env._t = 1
    return env


@pytest.mark.parametrize("share", [False, True])
def test_capture_news_spreads_one_hop_per_step(share):
    env = _news_world(share)
    assert _observe(env)["evader_memory_mask"][:, 0].tolist() == [0.0, 1.0, 0.0, 0.0]  # USV 1 remembers it
    env.captured[0], env.capture_time[0], env._t = True, 2.0, 2  # captured at step 2 beside USV 0
    heard = []
    for t in (2, 3, 4, 5):
        env._t = t
        mask = _observe(env)["evader_memory_mask"][:, 0]
        heard.append(env._news[:, 0].tolist() if share else [])
        # USV 1 keeps the ghost until the news reaches it, one hop from the witness, at step 3.
        assert mask[1] == (1.0 if (not share or t < 3) else 0.0)
    if share:
        assert heard == [
            [True, False, False, False],  # the witness: it had the evader in view
            [True, True, False, False],
            [True, True, True, False],  # USV 2 is 1,400 m from USV 0: two hops
            [True, True, True, False],  # USV 3 is out of every link
        ]


def test_a_capture_watched_from_the_edge_of_view_leaves_the_memory():
    """Without the news, a USV that had the evader in view at its capture forgets it too."""
    env = _news_world(share=False)
    assert _observe(env)["evader_memory_mask"][:, 0].tolist() == [0.0, 1.0, 0.0, 0.0]
    env._t = 2
    _observe(env)  # USV 0 sees it at 380 m: beyond the forgetting distance, so it stays in its memory
    assert env._mem_ok[0, 0]
    env.captured[0], env.capture_time[0], env._t = True, 3.0, 3  # captured in USV 0's view
    mask = _observe(env)["evader_memory_mask"][:, 0]
    assert mask.tolist() == [0.0, 1.0, 0.0, 0.0]  # the witness forgets it; USV 1, 700 m away, does not
    assert not env._mem_ok[0, 0] and env._mem_ok[1, 0]
    env._t = 4
    assert _observe(env)["evader_memory_mask"][:, 0].tolist() == [0.0, 1.0, 0.0, 0.0]


def test_capture_news_skips_failed_usvs():
    env = _news_world(share=True)
    _observe(env)
    env.usv_active[1] = False  # the only link between USV 0 and USV 2
    env.captured[0], env.capture_time[0], env._t = True, 2.0, 2
    for t in (2, 3, 4, 5):
        env._t = t
        _observe(env)
    assert env._news[:, 0].tolist() == [True, False, False, False]


def test_capture_news_needs_the_memory_and_a_bool():
    with pytest.raises(ValueError, match="share_captures=true needs evader_memory=true"):
        HuntConfig(share_captures=True)
    with pytest.raises(ValueError, match="share_captures must be a bool"):
        HuntConfig(evader_memory=True, share_captures=1)


def test_capture_news_same_seed_same_episode_and_off_changes_nothing():
    a, b = _memory_trace(4, steps=120, share_captures=True), _memory_trace(4, steps=120, share_captures=True)
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    # Off, the world is the one of before: the same trace as without the field.
    off, plain = _memory_trace(4, steps=60, share_captures=False), _memory_trace(4, steps=60)
    assert all(np.array_equal(x, y) for x, y in zip(off, plain, strict=True))


def test_a_model_without_the_memory_refuses_a_news_world():
    from usvhunt_sb3.evaluation import _with_memory

    news = HuntConfig(evader_memory=True, share_captures=True)
    with pytest.raises(ValueError, match="share_captures=true spreads capture news into the evader memory"):
        _with_memory(news, False)


def test_heuristic_without_its_own_memory_obeys_the_news():
    env = USVHuntEnv(HuntConfig(n_usvs=4, n_evaders=1, evader_memory=True, share_captures=True))
    usv_xy = [[0.0, 0.0], [-700.0, 0.0], [-1400.0, 0.0], [-9000.0, 0.0]]
    evader = {"evader_xy": [[-320.0, 0.0]], "evader_psi": [0.0], "evader_v": [0.0]}
    env.reset(seed=0, options={"usv_xy": usv_xy, "usv_v": [0.0] * 4, **evader})
    own, world_only = (
        HeuristicPolicy(env.config, observed_memory=1),
        HeuristicPolicy(env.config, observed_memory=1, own_memory=0),
    )
    for t in range(4):  # USV 1 sees the evader at step 0; it then sits beside USV 0, captured at step 2
        env._t = t
        if t == 1:
            env.evader.xy[:] = [[SPOT, 0.0]]
        if t == 2:
            env.captured[0], env.capture_time[0] = True, 2.0
        batch = _observe(env)
        a_own, a_world = own(batch)[1], world_only(batch)[1]
    assert batch["evader_memory_mask"][1].sum() == 0  # by step 3 USV 1 has heard of the capture
    # With its own memory USV 1 still heads for the ghost, east; reading the world's only, it idles
    # between its two friends (their centroid is where it is).
    assert a_own[0] > 0.9 and abs(a_own[1]) < 1e-6
    assert np.hypot(a_world[0], a_world[1]) < 1e-6


def test_heuristic_own_memory_is_a_switch():
    with pytest.raises(ValueError, match=r"own_memory=0.5 is a switch: allowed 0 or 1"):
        HeuristicPolicy(HuntConfig(), own_memory=0.5)
    with pytest.raises(ValueError, match="own_memory=0 needs observed_memory=1"):
        HeuristicPolicy(HuntConfig(), own_memory=0)
    from usvhunt_sb3.policies.scripted import parse_heuristic_spec

    with pytest.raises(ValueError, match="own_memory=0 needs observed_memory=1"):
        parse_heuristic_spec("heuristic:own_memory=0")
    assert parse_heuristic_spec("heuristic:observed_memory=1:own_memory=0") == {
        "observed_memory": 1.0,
        "own_memory": 0.0,
    }


def test_radio_world_relay_and_news_together():
    """Relay and news at once (the radio world of docs/results.md, section 39): deterministic, and a
    USV that has heard of a capture never keeps that evader in its memory, relayed or not."""
    a = _memory_trace(4, steps=120, share_sightings=True, share_captures=True)
    b = _memory_trace(4, steps=120, share_sightings=True, share_captures=True)
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    cfg = HuntConfig(n_usvs=6, n_evaders=3, evader_memory=True, share_sightings=True, share_captures=True, t_max=300.0)
    env, policy = USVHuntEnv(cfg), HeuristicPolicy(cfg, observed_memory=1, own_memory=0)
    obs, _ = env.reset(seed=4)
    heard_any = False
    for _ in range(300):
        batch = stack_observations(obs, env.possible_agents)
        heard = env._news & env.captured[None, :]
        heard_any |= bool(heard.any())
        assert not (env._mem_ok & heard).any()  # the memory set's rows are sorted by distance: check the store
        action = policy(batch)
        obs, _, term, trunc, _ = env.step({a: action[i] for i, a in enumerate(env.possible_agents)})
        if any(term.values()) or any(trunc.values()):
            break
    assert heard_any  # some capture news went round
