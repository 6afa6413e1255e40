"""Scripted policies: the heuristic hunts with local observations only; random does not hunt."""

from __future__ import annotations

import numpy as np
import pytest

from usvhunt_sb3.config import HuntConfig
from usvhunt_sb3.contract import is_critic_key
from usvhunt_sb3.envs.usv_hunt import USVHuntEnv
from usvhunt_sb3.evaluation import evaluate
from usvhunt_sb3.policies import HeuristicPolicy, RandomPolicy, stack_observations


def _batch(env: USVHuntEnv, obs: dict) -> dict:
    return stack_observations(obs, env.possible_agents)


def test_heuristic_reads_only_local_keys():
    cfg = HuntConfig(n_usvs=6, n_evaders=3)
    env = USVHuntEnv(cfg)
    obs, _ = env.reset(seed=1)
    batch = _batch(env, obs)
    local = {k: v for k, v in batch.items() if not is_critic_key(k)}
    scrambled = {
        k: (np.random.default_rng(0).normal(size=v.shape) if is_critic_key(k) else v) for k, v in batch.items()
    }
    a_local = HeuristicPolicy(cfg)(local)
    a_scrambled = HeuristicPolicy(cfg)(scrambled)
    np.testing.assert_array_equal(a_local, a_scrambled)
    assert a_local.shape == (6, 2) and np.all(np.abs(a_local) <= 1.0)


def test_heuristic_memory_resets_with_episode_start():
    cfg = HuntConfig(n_usvs=6, n_evaders=3)
    env = USVHuntEnv(cfg)
    pol = HeuristicPolicy(cfg)
    obs, _ = env.reset(seed=2)
    first = pol(_batch(env, obs))
    for _ in range(20):
        obs, *_ = env.step({a: first[i] for i, a in enumerate(env.possible_agents)})
    obs, _ = env.reset(seed=2)
    again = pol(_batch(env, obs), episode_start=np.ones(6, dtype=bool))
    np.testing.assert_array_equal(first, again)


def test_random_policy_is_seeded_and_in_range():
    obs = {"self": np.zeros((5, 4))}
    a, b = RandomPolicy(seed=3)(obs), RandomPolicy(seed=3)(obs)
    np.testing.assert_array_equal(a, b)
    assert a.shape == (5, 2) and np.all(np.abs(a) <= 1.0)


def test_heuristic_hunts_and_random_does_not_12v6():
    """A cheap version of the oracle check on 4 evaluation seeds (the full one is slow)."""
    cfg = HuntConfig.from_scenario("12v6")
    heur = evaluate("heuristic", cfg, episodes=4)
    rand = evaluate("random", cfg, episodes=4)
    assert heur["metrics"]["captures_per_episode"]["mean"] >= 5.0
    assert rand["metrics"]["success_rate"]["mean"] == 0.0
    assert rand["metrics"]["captures_per_episode"]["mean"] < heur["metrics"]["captures_per_episode"]["mean"]


def test_default_separation_keeps_the_hunters_apart():
    """The default separation (250 m since 2026-12-15) against the earlier 40 m on the same 12v6 worlds:
    on 600 fresh episodes 0.06 against 1.91 collisions per episode (docs/results.md, section 27)."""
    cfg = HuntConfig.from_scenario("12v6")
    now = evaluate("heuristic", cfg, episodes=3)["metrics"]
    wide = HeuristicPolicy(cfg)
    assert wide.params["separation"] == 250.0
    narrow = evaluate(HeuristicPolicy(cfg, separation=40.0), cfg, episodes=3)["metrics"]
    assert now["collisions_per_episode"]["mean"] < narrow["collisions_per_episode"]["mean"]
    assert now["captures_per_episode"]["mean"] >= 5.0


@pytest.mark.slow
def test_heuristic_oracle_meets_the_80_percent_bar():
    """Issue requirement: with default parameters the heuristic captures every evader before
    T_max in >= 80 % of 12v6 episodes; random almost never does. 100 fixed evaluation seeds."""
    cfg = HuntConfig.from_scenario("12v6")
    heur = evaluate("heuristic", cfg, episodes=100)
    rand = evaluate("random", cfg, episodes=100)
    assert heur["metrics"]["success_rate"]["mean"] >= 0.8
    assert rand["metrics"]["success_rate"]["mean"] <= 0.02


def test_heuristic_oracle_script_takes_other_seeds(tmp_path):
    import json
    import pathlib
    import runpy

    script = pathlib.Path(__file__).resolve().parents[1] / "benchmarks" / "heuristic_oracle.py"
    main = runpy.run_path(str(script), run_name="bench_oracle")["main"]
    out = tmp_path / "o.json"
    argv = ["--policies", "random", "--scenarios", "3v1", "--episodes", "2", "--out", str(out)]
    moved = main([*argv, "--seed-base", "500"])
    assert moved[0]["eval_seeds"] == [500, 501] and json.loads(out.read_text())["records"][0]["eval_seeds"] == [
        500,
        501,
    ]
    assert main(argv)[0]["eval_seeds"] == [10_000, 10_001]
    assert [r["seed"] for r in moved[0]["episode_records"]] == [500, 501]
    both = main(["--policies", "random,heuristic", "--scenarios", "3v1", "--episodes", "3", "--out", str(out)])
    paired = both[1]["paired_vs"]
    assert paired["policy"] == "random" and "paired_vs" not in both[0]
    gain = both[1]["success_rate"] - both[0]["success_rate"]
    assert paired["is_success"]["mean"] == pytest.approx(gain) and paired["is_success"]["n"] == 3
    with pytest.raises(SystemExit):
        main([*argv, "--seed-base", "-1"])
    with pytest.raises(SystemExit):
        main([*argv, "--torch-threads", "0"])
    main([*argv, "--torch-threads", "2"])
    assert json.loads(out.read_text())["torch_threads"] == 2  # the conftest fixture sets 1 for every test


def test_heuristic_oracle_no_progress_hides_the_bar(tmp_path, capsys):
    import pathlib
    import runpy

    script = pathlib.Path(__file__).resolve().parents[1] / "benchmarks" / "heuristic_oracle.py"
    main = runpy.run_path(str(script), run_name="bench_oracle")["main"]
    argv = ["--policies", "random", "--scenarios", "3v1", "--episodes", "2", "--out", str(tmp_path / "o.json")]
    quiet = main([*argv, "--no-progress"])
    assert "%|" not in capsys.readouterr().err
    main(argv)
    assert "%|" in capsys.readouterr().err  # the bar, on by default
    assert quiet[0]["success_rate"] == main(argv)[0]["success_rate"]


def test_heuristic_oracle_script_takes_heuristic_parameters(tmp_path, capsys):
    import pathlib
    import runpy

    script = pathlib.Path(__file__).resolve().parents[1] / "benchmarks" / "heuristic_oracle.py"
    namespace = runpy.run_path(str(script), run_name="bench_oracle")
    main = namespace["main"]
    from usvhunt_sb3.policies import parse_heuristic_spec as parse

    assert parse("heuristic") == {} and parse("random") is None
    assert parse("heuristic:group_radius=2.5:gain=0.05") == {"group_radius": 2.5, "gain": 0.05}
    out = tmp_path / "o.json"
    argv = ["--scenarios", "6v3", "--episodes", "2", "--out", str(out)]
    recs = main(["--policies", "heuristic:separation=5,heuristic", *argv])
    assert recs[0]["method"] == "heuristic:separation=5" and recs[1]["paired_vs"]["policy"] == recs[0]["method"]
    rewards = [[r["reward_per_step"] for r in rec["episode_records"]] for rec in recs]
    assert rewards[0] != rewards[1]  # the same worlds, played by another heuristic
    for bad, message in (
        ("heuristic:radius=1", "unknown key(s) ['radius']; valid keys: ['ring_fraction'"),
        ("heuristic:group_radius", "'group_radius' must be NAME=NUMBER"),
        ("heuristic:group_radius=-1", "group_radius=-1.0 is out of range"),
    ):
        with pytest.raises(SystemExit):
            main(["--policies", bad, *argv])
        assert message in capsys.readouterr().err


def test_heuristic_oracle_action_gain_scales_learned_models_only(tmp_path, capsys):
    import pathlib
    import runpy

    import numpy as np

    script = pathlib.Path(__file__).resolve().parents[1] / "benchmarks" / "heuristic_oracle.py"
    namespace = runpy.run_path(str(script), run_name="bench_oracle")
    main, scale_actions = namespace["main"], namespace["scale_actions"]

    class Fixed:
        def predict(self, obs, state=None, episode_start=None, deterministic=True):
            return np.full((2, 2), 0.4), "state"

    actions, state = scale_actions(Fixed(), 2.0).predict({})
    assert np.allclose(actions, 0.8) and state == "state"
    argv = ["--scenarios", "3v1", "--episodes", "2", "--out", str(tmp_path / "o.json")]
    plain = main(["--policies", "pretrained,heuristic", *argv])
    recs = main(["--policies", "pretrained,heuristic", "--action-gain", "3", *argv])
    assert [r["method"] for r in recs] == ["pretrained*3", "heuristic"]
    assert recs[1]["paired_vs"]["policy"] == "pretrained*3"
    # The heuristic is not scaled: the same episodes as without the gain; the model's are other ones.
    assert recs[1]["episode_records"] == plain[1]["episode_records"]
    assert recs[0]["episode_records"] != plain[0]["episode_records"]
    for bad in ("0", "-1", "nan"):
        with pytest.raises(SystemExit):
            main(["--policies", "pretrained", "--action-gain", bad, *argv])
        assert "--action-gain" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["--policies", "heuristic", "--action-gain", "2", *argv])
    assert "--action-gain applies to learned models only" in capsys.readouterr().err


def test_heuristic_oracle_env_kwargs_change_every_world(tmp_path, capsys):
    import pathlib
    import runpy

    script = pathlib.Path(__file__).resolve().parents[1] / "benchmarks" / "heuristic_oracle.py"
    main = runpy.run_path(str(script), run_name="bench_oracle")["main"]
    argv = ["--policies", "heuristic", "--scenarios", "3v1,6v3", "--episodes", "2", "--out", str(tmp_path / "o.json")]
    plain = main(argv)
    short = main([*argv, "--env-kwargs", "t_max=20", "d_obs=800"])
    assert [r["env_kwargs"] for r in short] == [{"t_max": 20, "d_obs": 800}] * 2 and plain[0]["env_kwargs"] == {}
    assert [r["method"] for r in short] == ["heuristic@t_max=20,d_obs=800"] * 2 and plain[0]["method"] == "heuristic"
    # 20 s is too short to capture anything: every episode of both scenarios times out at 20 s.
    assert all(e["completion_time_s"] == 20.0 and not e["is_success"] for r in short for e in r["episode_records"])
    assert plain[0]["episode_records"] != short[0]["episode_records"]
    for bad, message in (
        (["d_obz=5"], "d_obz"),
        (["d_obs=-1"], "d_obs"),
        (["t_max"], "must have the form key=value"),
        (["max_failures=2"], "--env-kwargs max_failures: set it with --failures"),
        (["n_usvs=4"], "--env-kwargs n_usvs: set it with --scenarios"),
    ):
        with pytest.raises(SystemExit):
            main([*argv, "--env-kwargs", *bad])
        assert message in capsys.readouterr().err


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"group_radius": 0.0}, r"group_radius=0.0 is out of range: allowed \(0, inf\)"),
        ({"ring_fraction": 1.5}, r"ring_fraction=1.5 is out of range: allowed \(0, 1\]"),
        ({"gain": float("nan")}, r"gain=nan is out of range"),
        ({"separation": 0.0}, r"separation=0.0 is out of range: allowed \(0, inf\)"),
    ],
)
def test_heuristic_parameters_are_validated(kwargs, message):
    with pytest.raises(ValueError, match=message):
        HeuristicPolicy(HuntConfig(), **kwargs)
    HeuristicPolicy(HuntConfig(), memory_s=float("inf"))  # never forget: allowed
    assert HeuristicPolicy.check_params({"gain": 1}) == {"gain": 1.0}
    with pytest.raises(ValueError, match=message):
        HeuristicPolicy.check_params(kwargs)


def test_group_radius_changes_the_hunt():
    # Mid-hunt on 12v6, friends between 1.5 and 2.5 d_cap of an evader count as its hunters for one
    # radius and not for the other: some USV must choose another target or slot.
    cfg = HuntConfig.from_scenario("12v6")
    env = USVHuntEnv(cfg)
    pol = HeuristicPolicy(cfg)
    obs, _ = env.reset(seed=0)
    for _ in range(60):
        act = pol({k: v for k, v in _batch(env, obs).items() if not is_critic_key(k)})
        obs, *_ = env.step({a: act[i] for i, a in enumerate(env.possible_agents)})
    batch = {k: v for k, v in _batch(env, obs).items() if not is_critic_key(k)}
    wide = HeuristicPolicy(cfg, group_radius=2.5)(batch)
    narrow = HeuristicPolicy(cfg, group_radius=1.5)(batch)
    assert np.abs(wide - narrow).max() > 0.05


def test_search_outward_leaves_the_centroid_only_where_a_usv_has_nothing_to_follow():
    cfg = HuntConfig(n_usvs=4, n_evaders=2)
    # Row 0: friends 600 m east, at rest, no evader. Row 1: no friend in view, moving north.
    # Row 2: an evader in sight (hunted, the search does not apply).
    friends = np.zeros((3, 3, 8), dtype=np.float32)
    mask = np.zeros((3, 3), dtype=np.float32)
    friends[0, :2, 0], friends[0, :2, 1], mask[0, :2] = 600 / cfg.d_comm, 600 / cfg.d_comm, 1.0
    evaders = np.zeros((3, 2, 9), dtype=np.float32)
    ev_mask = np.zeros((3, 2), dtype=np.float32)
    evaders[2, 0, :3], ev_mask[2, 0] = (200 / cfg.d_obs, 0.0, 200 / cfg.d_obs), 1.0
    own = np.zeros((3, 4), dtype=np.float32)
    own[1, 1] = 0.5  # moving north at half speed
    obs = {
        "friends": friends,
        "friends_mask": mask,
        "evaders": evaders,
        "evaders_mask": ev_mask,
        "self": own,
        "encircle": np.zeros((3, 2), dtype=np.float32),
    }
    gather = HeuristicPolicy(cfg)(obs)
    search = HeuristicPolicy(cfg, search_outward=0.8)(obs)
    assert gather[0, 0] > 0.9 and search[0, 0] == pytest.approx(-0.8) and abs(search[0, 1]) < 1e-6  # away, east -> west
    assert np.allclose(gather[1], 0.0) and search[1] == pytest.approx([0.0, 0.8])  # on along its heading
    assert np.allclose(gather[2], search[2])  # hunting: unchanged
    with pytest.raises(ValueError, match=r"search_outward=1.5 is out of range: allowed \[0, 1\]"):
        HeuristicPolicy(cfg, search_outward=1.5)


def test_parse_heuristic_spec():
    from usvhunt_sb3.policies import parse_heuristic_spec

    assert parse_heuristic_spec(" heuristic ") == {} and parse_heuristic_spec("pretrained") is None
    assert parse_heuristic_spec("heuristic:group_radius=2.5::gain=0.05") == {"group_radius": 2.5, "gain": 0.05}
    for bad, message in (
        ("heuristic:radius=1", r"unknown key\(s\) \['radius'\]; valid keys: \['ring_fraction'"),
        ("heuristic:gain=fast", "'gain=fast' must be NAME=NUMBER"),
        ("heuristic:ring_fraction=2", r"ring_fraction=2.0 is out of range: allowed \(0, 1\]"),
    ):
        with pytest.raises(ValueError, match=message):
            parse_heuristic_spec(bad)


def test_parse_policy_specs(tmp_path):
    from usvhunt_sb3.policies import parse_policy_specs

    ckpt = tmp_path / "model.zip"
    ckpt.write_bytes(b"")
    specs = parse_policy_specs(f" heuristic,random,heuristic:gain=0.05,{ckpt},heuristic", ("random",), paths=True)
    assert specs == {"heuristic": {}, "random": None, "heuristic:gain=0.05": {"gain": 0.05}, str(ckpt): None}
    with pytest.raises(ValueError, match=r"unknown policy 'random'; choose from heuristic, heuristic:NAME=VALUE$"):
        parse_policy_specs("heuristic,random")
    with pytest.raises(ValueError, match="checkpoint .*model.zip' not found .policies are .*, pretrained or a"):
        parse_policy_specs(str(tmp_path / "missing" / "model.zip"), ("pretrained",), paths=True)
    with pytest.raises(ValueError, match="unknown policy 'pretraind'; choose from .*, pretrained or a checkpoint"):
        parse_policy_specs("pretraind", ("pretrained",), paths=True)
    with pytest.raises(ValueError, match="no policy given"):
        parse_policy_specs(" , ")
    with pytest.raises(ValueError, match=r"'heuristic:gain=-1': HeuristicPolicy gain=-1.0 is out of range"):
        parse_policy_specs("heuristic:gain=-1")


def _one_usv_obs(cfg: HuntConfig, evader: tuple[float, float, float, float] | None, friends=()) -> dict:
    """A batch of one USV at rest: an evader at (x, y) m moving (vx, vy) m/s, or none; friends at (x, y)."""
    ev = np.zeros((1, cfg.n_evaders, 9), dtype=np.float32)
    ev_mask = np.zeros((1, cfg.n_evaders), dtype=np.float32)
    if evader is not None:
        x, y, vx, vy = evader
        ev[0, 0, :3] = (np.hypot(x, y) / cfg.d_obs, x / cfg.d_obs, y / cfg.d_obs)
        ev[0, 0, 4:6] = (vx / (2 * cfg.usv_v_max), vy / (2 * cfg.usv_v_max))
        ev_mask[0, 0] = 1.0
    fr = np.zeros((1, cfg.n_usvs - 1, 8), dtype=np.float32)
    fr_mask = np.zeros((1, cfg.n_usvs - 1), dtype=np.float32)
    for j, (x, y) in enumerate(friends):
        fr[0, j, :3] = (np.hypot(x, y) / cfg.d_comm, x / cfg.d_comm, y / cfg.d_comm)
        fr_mask[0, j] = 1.0
    return {
        "friends": fr,
        "friends_mask": fr_mask,
        "evaders": ev,
        "evaders_mask": ev_mask,
        "self": np.zeros((1, 4), dtype=np.float32),
        "encircle": np.zeros((1, 2), dtype=np.float32),
    }


@pytest.mark.parametrize("lost_speed", [1.0, 0.5])
def test_lost_speed_caps_the_dead_reckoned_speed_of_a_lost_evader(lost_speed):
    cfg = HuntConfig(n_usvs=3, n_evaders=1)
    pol = HeuristicPolicy(cfg, lost_speed=lost_speed)
    pol(_one_usv_obs(cfg, (390.0, 0.0, 0.0, 5.0)))  # seen at 390 m, fleeing north at full speed
    for _ in range(19):  # then out of sight; I stay at rest (the observation says so)
        pol(_one_usv_obs(cfg, None))
    act = pol(_one_usv_obs(cfg, None))
    # The first second at the speed seen, then 19 s at lost_speed * 5 m/s: the search heads there.
    expected = np.arctan2(5.0 + 19 * 5.0 * lost_speed, 390.0)
    assert np.arctan2(act[0, 1], act[0, 0]) == pytest.approx(expected, abs=1e-3)
    with pytest.raises(ValueError, match=r"lost_speed=1.5 is out of range: allowed \[0, 1\]"):
        HeuristicPolicy(cfg, lost_speed=1.5)


def test_pack_memory_herds_towards_the_friends_last_seen():
    cfg = HuntConfig(n_usvs=3, n_evaders=1)
    # An evader 100 m north of me, alone with it; a friend 1,000 m west, at rest, then out of range.
    seen = _one_usv_obs(cfg, (0.0, 100.0, 0.0, 0.0), friends=[(-1000.0, 0.0)])
    gone = _one_usv_obs(cfg, (0.0, 100.0, 0.0, 0.0))
    plain, pack = HeuristicPolicy(cfg), HeuristicPolicy(cfg, pack_memory=1)
    for pol in (plain, pack):
        pol(seen)
    a_plain, a_pack = plain(gone), pack(gone)
    # Herding: my slot is on the far side of the evader from the remembered friend, i.e. east of it.
    assert a_pack[0, 0] > 0.3 and abs(a_plain[0, 0]) < 1e-6  # plain: alone, straight at my slot (north)
    # With the friend in view both herd alike.
    np.testing.assert_allclose(HeuristicPolicy(cfg)(seen), HeuristicPolicy(cfg, pack_memory=1)(seen))
    pack.reset()
    assert np.allclose(pack(gone), a_plain)  # forgotten at reset
    with pytest.raises(ValueError, match=r"pack_memory=0.5 is a switch: allowed 0 or 1"):
        HeuristicPolicy(cfg, pack_memory=0.5)


def _moving(obs: dict, cfg: HuntConfig, own=(0.0, 0.0), friend_vel=None) -> dict:
    """``obs`` with my velocity ``own`` (m/s) and every friend in view moving at ``friend_vel`` (m/s)."""
    obs["self"][0, :2] = (own[0] / cfg.usv_v_max, own[1] / cfg.usv_v_max)
    if friend_vel is not None:
        rel = (np.asarray(friend_vel) - np.asarray(own)) / (2 * cfg.usv_v_max)
        obs["friends"][0, obs["friends_mask"][0] > 0.5, 4:6] = rel
    return obs


@pytest.mark.parametrize("rally_speed", [0.5, 1.0])
def test_rally_heads_for_a_friend_last_seen_out_of_range(rally_speed):
    cfg = HuntConfig(n_usvs=3, n_evaders=1)
    # A friend 1,100 m east, going north at 10 m/s, then out of my range; I stay at rest, see no evader.
    seen = _moving(_one_usv_obs(cfg, None, friends=[(1100.0, 0.0)]), cfg, friend_vel=(0.0, 10.0))
    plain, rally = HeuristicPolicy(cfg), HeuristicPolicy(cfg, rally=1, rally_speed=rally_speed)
    for pol in (plain, rally):
        pol(seen)
        for _ in range(19):
            pol(_one_usv_obs(cfg, None))
    a_plain, a_rally = plain(_one_usv_obs(cfg, None)), rally(_one_usv_obs(cfg, None))
    assert np.allclose(a_plain, 0.0)  # nothing to follow: gather at a centroid that is mine
    # 20 s dead-reckoned at rally_speed * 5 m/s north, at full speed towards it.
    expected = np.arctan2(20 * 5.0 * rally_speed, 1100.0)
    assert np.arctan2(a_rally[0, 1], a_rally[0, 0]) == pytest.approx(expected, abs=1e-3)
    assert np.hypot(*a_rally[0]) == pytest.approx(1.0, abs=1e-4)
    rally.reset()
    assert np.allclose(rally(_one_usv_obs(cfg, None)), 0.0)  # forgotten at reset
    # A friend that vanishes within my range failed (or I would still see it): not followed.
    near = HeuristicPolicy(cfg, rally=1)
    near(_one_usv_obs(cfg, None, friends=[(900.0, 0.0)]))
    near(_one_usv_obs(cfg, None))
    assert np.allclose(near(_one_usv_obs(cfg, None)), 0.0)


def test_rally_2_goes_before_my_memories():
    cfg = HuntConfig(n_usvs=3, n_evaders=1)
    # An evader seen 390 m east (then out of sight), a friend 1,100 m north (then out of range).
    first = _one_usv_obs(cfg, (390.0, 0.0, 0.0, 0.0), friends=[(0.0, 1100.0)])
    acts = {}
    for mode in (0, 1, 2):
        pol = HeuristicPolicy(cfg, rally=mode)
        pol(first)
        acts[mode] = pol(_one_usv_obs(cfg, None))
    assert acts[0][0] == pytest.approx([1.0, 0.0], abs=1e-3)  # the evader's spot, east
    assert acts[1][0] == pytest.approx([1.0, 0.0], abs=1e-3)  # 1: my memory first
    assert acts[2][0] == pytest.approx([0.0, 1.0], abs=1e-3)  # 2: the friend's spot, north
    with pytest.raises(ValueError, match=r"rally=1.5 must be a whole number in \[0, 2\]"):
        HeuristicPolicy(cfg, rally=1.5)
    with pytest.raises(ValueError, match=r"rally=3.0 is out of range: allowed \[0, 2\]"):
        HeuristicPolicy(cfg, rally=3)


def test_memory_push_looks_one_view_further_along_an_empty_spot():
    cfg = HuntConfig(n_usvs=3, n_evaders=1)
    # An evader seen 390 m east going east at 2 m/s; then out of sight while I close at 10 m/s.
    acts = {}
    for pushes in (0, 1):
        pol = HeuristicPolicy(cfg, memory_push=pushes)
        pol(_moving(_one_usv_obs(cfg, (390.0, 0.0, -8.0, 0.0)), cfg, own=(10.0, 0.0)))  # -8: relative
        for _ in range(10):  # the spot comes within 0.9 d_obs after 4 s, empty
            acts[pushes] = pol(_moving(_one_usv_obs(cfg, None), cfg, own=(10.0, 0.0)))
    assert np.allclose(acts[0], 0.0)  # forgotten: nothing left to follow
    assert acts[1][0] == pytest.approx([1.0, 0.0], abs=1e-3)  # moved 400 m on: still heading east
    with pytest.raises(ValueError, match=r"memory_push=0.5 must be a whole number"):
        HeuristicPolicy(cfg, memory_push=0.5)


def test_sweep_cruises_with_the_friends_when_idle():
    cfg = HuntConfig(n_usvs=3, n_evaders=1)
    # Friends 100 m east going north at 4 m/s, no evader: the gathered fleet sweeps on north.
    idle = _moving(_one_usv_obs(cfg, None, friends=[(100.0, 0.0)]), cfg, own=(0.0, 4.0), friend_vel=(0.0, 4.0))
    plain, sweep = HeuristicPolicy(cfg)(idle), HeuristicPolicy(cfg, sweep=0.8)(idle)
    assert abs(plain[0, 1]) < 1e-6 and plain[0, 0] < 0.0  # only the push away from the friend
    np.testing.assert_allclose(sweep[0] - plain[0], [0.0, 0.8], atol=1e-4)
    hunting = _one_usv_obs(cfg, (200.0, 0.0, 0.0, 0.0), friends=[(100.0, 0.0)])
    np.testing.assert_allclose(HeuristicPolicy(cfg)(hunting), HeuristicPolicy(cfg, sweep=0.8)(hunting))
    with pytest.raises(ValueError, match=r"sweep=2.0 is out of range: allowed \[0, 1\]"):
        HeuristicPolicy(cfg, sweep=2)


def test_failure_spots_search_where_a_friend_vanished_in_view():
    cfg = HuntConfig(n_usvs=3, n_evaders=1)
    # A friend 600 m east, then gone although well inside my 1,200 m range: it failed. No evader.
    seen, gone = _one_usv_obs(cfg, None, friends=[(600.0, 0.0)]), _one_usv_obs(cfg, None)
    plain, spots = HeuristicPolicy(cfg), HeuristicPolicy(cfg, failure_spots=1)
    for pol in (plain, spots):
        pol(seen)
    assert np.allclose(plain(gone), 0.0)  # nothing left to follow
    assert spots(gone)[0] == pytest.approx([1.0, 0.0], abs=1e-4)  # to where it failed, at full speed
    for _ in range(30):  # I close at 10 m/s: after 25 s the spot is within 0.9 d_obs, empty
        act = spots(_moving(_one_usv_obs(cfg, None), cfg, own=(10.0, 0.0)))
    assert np.allclose(act, 0.0)  # been there: forgotten
    # A friend that leaves my range (last seen at 1,150 m) did not fail: no spot.
    leaving = HeuristicPolicy(cfg, failure_spots=1)
    leaving(_one_usv_obs(cfg, None, friends=[(1150.0, 0.0)]))
    assert np.allclose(leaving(gone), 0.0)
    spots.reset()
    assert np.allclose(spots(gone), 0.0)  # forgotten at reset
    with pytest.raises(ValueError, match=r"failure_spots=0.5 is a switch: allowed 0 or 1"):
        HeuristicPolicy(cfg, failure_spots=0.5)


def test_a_failure_spot_nearer_than_an_observed_memory_spot_wins():
    cfg = HuntConfig(n_usvs=3, n_evaders=1)
    seen, gone = _one_usv_obs(cfg, None, friends=[(600.0, 0.0)]), _one_usv_obs(cfg, None)
    # An observed memory spot 1,000 m north (fresh), farther than the failure spot 600 m east.
    memory = np.zeros((1, cfg.n_evaders, 6), dtype=np.float32)
    memory[0, 0, :3] = (1000.0 / cfg.d_comm, 0.0, 1000.0 / cfg.d_comm)
    gone = {**gone, "evader_memory": memory, "evader_memory_mask": np.ones((1, cfg.n_evaders), np.float32)}
    both = HeuristicPolicy(cfg, failure_spots=1, observed_memory=1)
    both(seen)
    assert both(gone)[0] == pytest.approx([1.0, 0.0], abs=1e-4)  # east, to the nearer spot
    observed = HeuristicPolicy(cfg, observed_memory=1)
    observed(seen)
    assert observed(gone)[0] == pytest.approx([0.0, 1.0], abs=1e-4)  # without the failure spots: north


def test_without_its_own_memory_the_heuristic_keeps_the_failure_spots():
    cfg = HuntConfig(n_usvs=3, n_evaders=1)
    seen, gone = _one_usv_obs(cfg, None, friends=[(600.0, 0.0)]), _one_usv_obs(cfg, None)
    empty = {"evader_memory": np.zeros((1, 1, 6), np.float32), "evader_memory_mask": np.zeros((1, 1), np.float32)}
    policy = HeuristicPolicy(cfg, failure_spots=1, observed_memory=1, own_memory=0)
    policy(seen)
    assert policy({**gone, **empty})[0] == pytest.approx([1.0, 0.0], abs=1e-4)  # to where the friend failed


def test_heuristic_oracle_checks_checkpoints_and_out_before_playing(tmp_path, capsys):
    import pathlib
    import runpy
    from unittest import mock

    script = pathlib.Path(__file__).resolve().parents[1] / "benchmarks" / "heuristic_oracle.py"
    namespace = runpy.run_path(str(script), run_name="bench_oracle")
    main = namespace["main"]
    bad = tmp_path / "bad.zip"
    bad.write_text("not a zip")
    argv = ["--scenarios", "3v1", "--episodes", "1", "--no-progress"]
    with mock.patch.dict(main.__globals__, {"evaluate": mock.Mock(side_effect=AssertionError("played"))}):
        with pytest.raises(SystemExit) as exc:
            main([*argv, "--policies", f"heuristic,{bad}", "--out", str(tmp_path / "o.json")])
        assert exc.value.code == 2 and f"--policies {bad}" in capsys.readouterr().err
        with pytest.raises(SystemExit):
            main([*argv, "--policies", "heuristic", "--out", str(tmp_path)])
        assert "is a directory" in capsys.readouterr().err
    # The JSON is written after every policy: a crash in the second keeps the first one's record.
    real = main.__globals__["evaluate"]
    calls = []

    def second_fails(*args, **kwargs):
        calls.append(1)
        if len(calls) == 2:
            raise RuntimeError("crash")
        return real(*args, **kwargs)

    out = tmp_path / "partial.json"
    with mock.patch.dict(main.__globals__, {"evaluate": second_fails}), pytest.raises(RuntimeError, match="crash"):
        main([*argv, "--policies", "heuristic,random", "--out", str(out)])
    import json

    assert [r["method"] for r in json.loads(out.read_text())["records"]] == ["heuristic"]
