"""The separation guard: a hand-written push from close friends on top of any policy's actions."""

from __future__ import annotations

import numpy as np
import pytest

from usvhunt_sb3.config import HuntConfig
from usvhunt_sb3.evaluation import evaluate, load_model
from usvhunt_sb3.policies import HeuristicPolicy, add_separation_guard, guard_actions, separation_push
from usvhunt_sb3.policies.guard import apply_push, check_guard_options, guard_label, predicted_separation_push
from usvhunt_sb3.pretrained import pretrained_path


def _obs(cfg: HuntConfig, friends_xy: list[list[tuple[float, float]]], k: int = 4) -> dict[str, np.ndarray]:
    """Observations of B USVs with the given friends (relative positions in metres), padded to k rows."""
    b = len(friends_xy)
    fr = np.zeros((b, k, 6), dtype=np.float32)
    mask = np.zeros((b, k), dtype=np.float32)
    for i, rows in enumerate(friends_xy):
        for j, (x, y) in enumerate(rows):
            fr[i, j, 0] = np.hypot(x, y) / cfg.d_comm
            fr[i, j, 1:3] = (x / cfg.d_comm, y / cfg.d_comm)
            mask[i, j] = 1.0
    return {"friends": fr, "friends_mask": mask}


def test_separation_push_points_away_and_grows_towards_contact():
    cfg = HuntConfig()
    obs = _obs(cfg, [[(50.0, 0.0)], [(0.0, -150.0)], [(300.0, 0.0)], [], [(50.0, 0.0), (-50.0, 0.0)]])
    push = separation_push(obs, cfg, 200.0)
    assert np.allclose(push[0], [-0.75, 0.0])  # (200 - 50) / 200, away from the friend ahead
    assert np.allclose(push[1], [0.0, 0.25])
    assert np.allclose(push[2], 0.0) and np.allclose(push[3], 0.0)  # beyond the radius; no friend
    assert np.allclose(push[4], 0.0)  # two friends on either side cancel
    # Padding rows never push, whatever they hold.
    obs["friends"][3, 0, :3] = (0.01, 0.01, 0.0)
    assert np.allclose(separation_push(obs, cfg, 200.0)[3], 0.0)


def test_guard_actions_leave_free_rows_alone_and_stay_in_the_unit_disc():
    cfg = HuntConfig()
    obs = _obs(cfg, [[], [(20.0, 0.0)], [(500.0, 0.0)]])
    actions = np.array([[1.0, 1.0], [1.0, 0.0], [-0.3, 0.2]], dtype=np.float32)
    out = guard_actions(actions, obs, cfg, 100.0)
    assert out.dtype == np.float32
    assert np.array_equal(out[[0, 2]], actions[[0, 2]])  # bit for bit where no friend is close
    # Heading at a friend 20 m ahead at full speed: the push (0.8) turns it to a crawl.
    assert np.allclose(out[1], [0.2, 0.0], atol=1e-6)
    obs = _obs(cfg, [[(5.0, 0.0)]])
    out = guard_actions(np.array([[-1.0, 0.0]], dtype=np.float32), obs, cfg, 100.0)
    assert np.hypot(*out[0]) <= 1.0 + 1e-6 and out[0, 0] < 0  # away, capped at full speed
    for bad in (0.0, -5.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match=r"separation=.* is out of range: allowed \(0, inf\)"):
            guard_actions(actions, obs, cfg, bad)


def _moving_obs(cfg: HuntConfig, rows: list[tuple[float, float, float, float]]) -> dict[str, np.ndarray]:
    """One USV per row, each with one friend at (x, y) m moving at (vx, vy) m/s relative to it."""
    obs = _obs(cfg, [[(x, y)] for x, y, _, _ in rows])
    for i, (_, _, vx, vy) in enumerate(rows):
        obs["friends"][i, 0, 4:6] = (vx / (2 * cfg.usv_v_max), vy / (2 * cfg.usv_v_max))
    return obs


def test_predicted_push_acts_on_friends_that_close_in_and_only_on_them():
    cfg = HuntConfig()
    obs = _moving_obs(
        cfg,
        [
            (200.0, 0.0, -10.0, 0.0),  # head-on at 10 m/s: at contact in 20 s
            (200.0, 0.0, 10.0, 0.0),  # opening: its closest is now
            (60.0, 0.0, 0.0, 5.0),  # moving alongside: closest now (60 m)
            (300.0, 40.0, -10.0, 0.0),  # will pass 40 m abeam in 30 s
        ],
    )
    now = separation_push(obs, cfg, 100.0)
    assert np.allclose(predicted_separation_push(obs, cfg, 100.0, 0.0), now)  # horizon 0: the present distance
    ahead = predicted_separation_push(obs, cfg, 100.0, 10.0)
    # Within 10 s the head-on friend comes to 100 m: the push is still 0; within 15 s, to 50 m.
    assert np.allclose(ahead[0], 0.0, atol=1e-9)
    assert np.allclose(predicted_separation_push(obs, cfg, 100.0, 15.0)[0], [-0.5, 0.0])
    assert np.allclose(ahead[1], now[1]) and np.allclose(ahead[1], 0.0)  # opening: nothing
    assert np.allclose(ahead[2], now[2]) and ahead[2][0] < 0  # alongside: as the present distance
    # The passing friend's closest approach (40 m, 0.6 strength) pushes away from where it is now.
    far = predicted_separation_push(obs, cfg, 100.0, 40.0)[3]
    assert np.allclose(far, -0.6 * np.array([300.0, 40.0]) / np.hypot(300.0, 40.0))
    # The guard itself: horizon 0 is bit for bit the present-distance guard; a bad horizon is refused.
    actions = np.full((4, 2), 0.5, dtype=np.float32)
    assert np.array_equal(guard_actions(actions, obs, cfg, 100.0, 0.0), guard_actions(actions, obs, cfg, 100.0))
    for bad in (-1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match=r"horizon=.* is out of range: allowed \[0, inf\) seconds"):
            guard_actions(actions, obs, cfg, 100.0, bad)


def test_sparse_guard_takes_over_where_a_usv_sees_few_friends():
    cfg = HuntConfig()
    # Row 0 sees one friend 80 m ahead; row 1 that friend and two far ones (three in view).
    obs = _obs(cfg, [[(80.0, 0.0)], [(80.0, 0.0), (900.0, 0.0), (0.0, 900.0)]])
    actions = np.array([[0.5, 0.0], [0.5, 0.0]], dtype=np.float32)
    dense = guard_actions(actions, obs, cfg, 150.0)
    sparse = guard_actions(actions, obs, cfg, 50.0)  # 80 m is beyond 50 m: no push
    assert np.array_equal(sparse, actions) and not np.allclose(dense, actions)
    mixed = guard_actions(actions, obs, cfg, 150.0, 0.0, (50.0, 0.0, 3))
    assert np.array_equal(mixed[0], sparse[0]) and np.array_equal(mixed[1], dense[1])
    # Every USV sees at least K friends: bit for bit the one guard; apply_push is its core.
    assert np.array_equal(guard_actions(actions, obs, cfg, 150.0, 0.0, (50.0, 0.0, 1)), dense)
    assert np.array_equal(apply_push(actions, predicted_separation_push(obs, cfg, 150.0, 0.0)), dense)
    assert guard_label(150, 0, (50.0, 10.0, 8)) == "guard150_below8_guard50h10"
    for bad, match in (
        ((50.0, 0.0, 0), "min_friends=0 is out of range"),
        ((50.0, 0.0, 2.5), "min_friends=2.5 is out of range"),
        ((50.0, 0.0, float("nan")), "min_friends=nan is out of range"),
        ((-1.0, 0.0, 3), r"sparse separation=-1.0 is out of range"),
        ((50.0, -1.0, 3), r"sparse horizon=-1.0 is out of range"),
        ((50.0, 3), "must be \\(separation, horizon, min_friends\\)"),
        (8, "sparse=8 must be \\(separation, horizon, min_friends\\)"),  # a number, not a triple
    ):
        with pytest.raises(ValueError, match=match):
            guard_actions(actions, obs, cfg, 150.0, 0.0, bad)
    with pytest.raises(ValueError, match="--guard-sparse needs a guard"):
        check_guard_options(None, 0.0, (50.0, 10.0, 8))


def test_guard_keeps_a_collapsing_fleet_apart():
    """A fleet that steers every USV at its friends' centroid collides; the guard prevents most of it."""
    cfg = HuntConfig.from_scenario("6v3", t_max=120.0)

    def collapse(obs):
        fr, mask = obs["friends"][..., 1:3], obs["friends_mask"][..., None]
        centre = (fr * mask).sum(1) / np.maximum(mask.sum(1), 1.0)
        return centre / np.maximum(np.hypot(centre[:, 0], centre[:, 1]), 1e-6)[:, None]

    plain = evaluate(collapse, cfg, seeds=[0, 1])["metrics"]["collisions_per_episode"]["mean"]
    guarded = evaluate(add_separation_guard(collapse, cfg, 150.0), cfg, seeds=[0, 1])
    assert plain >= 3.0
    assert guarded["metrics"]["collisions_per_episode"]["mean"] <= plain / 3


def test_guarded_model_and_heuristic():
    cfg = HuntConfig.from_scenario("12v6")
    # No USV of this episode comes within 5 m of another (it has no collision): a 5 m guard never
    # acts, so the episode is the same to the last digit; a 250 m guard on top of the heuristic's own
    # 250 m push doubles it and changes the episode.
    heur = evaluate(HeuristicPolicy(cfg), cfg, seeds=[10000])["records"]
    assert heur[0]["collisions"] == 0
    guarded = evaluate(add_separation_guard(HeuristicPolicy(cfg), cfg, 5.0), cfg, seeds=[10000])["records"]
    assert guarded == heur
    doubled = evaluate(add_separation_guard(HeuristicPolicy(cfg), cfg, 250.0), cfg, seeds=[10000])["records"]
    assert doubled != heur
    model = add_separation_guard(load_model(pretrained_path(), cfg), cfg, 250.0)
    from usvhunt_sb3.envs.usv_hunt import USVHuntEnv
    from usvhunt_sb3.policies import stack_observations

    env = USVHuntEnv(cfg.replace(evader_memory=True))
    obs, _ = env.reset(seed=0)
    batch = stack_observations(obs, env.agents)
    actions, _ = model.predict(batch, state=None, episode_start=np.ones(len(env.agents), bool), deterministic=True)
    # The USVs start 100 m apart in a line: every one is pushed, and no action leaves the unit disc.
    assert actions.shape == (12, 2) and np.all(np.hypot(actions[:, 0], actions[:, 1]) <= 1.0 + 1e-6)
    with pytest.raises(TypeError, match="SB3 model or a callable"):
        add_separation_guard(42, cfg, 100.0)


def test_heuristic_oracle_guard_applies_to_learned_models_only(tmp_path, capsys):
    import pathlib
    import runpy

    script = pathlib.Path(__file__).resolve().parents[1] / "benchmarks" / "heuristic_oracle.py"
    main = runpy.run_path(str(script), run_name="bench_oracle")["main"]
    argv = ["--scenarios", "3v1", "--episodes", "1", "--out", str(tmp_path / "o.json")]
    plain = main(["--policies", "heuristic", *argv])
    recs = main(["--policies", "pretrained,heuristic", "--guard", "80", *argv])
    assert [r["method"] for r in recs] == ["pretrained+guard80", "heuristic"]
    assert recs[1]["episode_records"] == plain[0]["episode_records"]
    recs = main(["--policies", "pretrained", "--guard", "80", "--guard-horizon", "10", *argv])
    assert [r["method"] for r in recs] == ["pretrained+guard80h10"]
    with pytest.raises(SystemExit):
        main(["--policies", "pretrained", "--guard", "80", "--guard-horizon", "-1", *argv])
    assert "--guard-horizon" in capsys.readouterr().err
    with pytest.raises(SystemExit):  # a look-ahead without a guard is refused, not ignored
        main(["--policies", "pretrained", "--guard-horizon", "10", *argv])
    assert "needs a guard: give --guard R" in capsys.readouterr().err
    for bad in ("0", "-1", "nan"):
        with pytest.raises(SystemExit):
            main(["--policies", "pretrained", "--guard", bad, *argv])
        assert "--guard" in capsys.readouterr().err
    recs = main(["--policies", "pretrained", "--guard", "80", "--guard-sparse", "30:10:5", *argv])
    assert [r["method"] for r in recs] == ["pretrained+guard80_below5_guard30h10"]
    for bad, match in (("30:10", "is not R:T:K"), ("30:10:0", "min_friends=0 is out of range")):
        with pytest.raises(SystemExit):
            main(["--policies", "pretrained", "--guard", "80", "--guard-sparse", bad, *argv])
        assert match in capsys.readouterr().err
    with pytest.raises(SystemExit):  # with heuristics only the guard would change nothing: refused
        main(["--policies", "heuristic,random", "--guard", "80", *argv])
    assert "--guard applies to learned models only, and --policies lists none" in capsys.readouterr().err


def test_action_guard_vec_env_steps_with_the_guarded_actions():
    """The guard in the loop: the wrapped VecEnv plays exactly what a plain one plays when it is given
    ``guard_actions`` of the same observations, and not what it plays unguarded."""
    from usvhunt_sb3.policies.guard import ActionGuardVecEnv
    from usvhunt_sb3.vec_env import make_vec_env

    cfg = HuntConfig.from_scenario("6v3", t_max=30.0)
    sparse = (50.0, 10.0, 4)
    guarded = ActionGuardVecEnv(make_vec_env(cfg, n_envs=2, seed=3), cfg, 400.0, 0.0, sparse)
    plain, raw = make_vec_env(cfg, n_envs=2, seed=3), make_vec_env(cfg, n_envs=2, seed=3)
    rng = np.random.default_rng(0)
    obs_g, obs_p, obs_r = guarded.reset(), plain.reset(), raw.reset()
    changed = 0
    for _ in range(40):
        actions = rng.uniform(-1.0, 1.0, size=(guarded.num_envs, 2)).astype(np.float32)
        pushed = guard_actions(actions, obs_p, cfg, 400.0, 0.0, sparse)
        changed += int(np.any(pushed != actions))
        obs_g, _, dones_g, _ = guarded.step(actions)
        obs_p, _, dones_p, _ = plain.step(pushed)
        obs_r, _, _, _ = raw.step(actions)
        for key in obs_g:
            np.testing.assert_array_equal(obs_g[key], obs_p[key])
        np.testing.assert_array_equal(dones_g, dones_p)
    assert changed > 20  # the guard acted on most steps (USVs start within 400 m of each other)
    assert not np.array_equal(obs_g["self"], obs_r["self"])  # so the guarded fleet went elsewhere
    for env in (guarded, plain, raw):
        env.close()


def test_action_guard_vec_env_needs_a_reset_first():
    from usvhunt_sb3.policies.guard import ActionGuardVecEnv
    from usvhunt_sb3.vec_env import make_vec_env

    cfg = HuntConfig.from_scenario("3v1")
    env = ActionGuardVecEnv(make_vec_env(cfg, seed=0), cfg, 150.0)
    with pytest.raises(RuntimeError, match="reset"):
        env.step_async(np.zeros((env.num_envs, 2), dtype=np.float32))
    env.close()


@pytest.mark.parametrize(
    ("section", "message"),
    [
        ({"horizon": 10}, r"action_guard.separation is required"),
        ({"separation": 0}, r"action_guard.separation=0.0 is out of range: allowed \(0, inf\)"),
        ({"separation": "far"}, r"action_guard.separation must be a number"),
        ({"separation": 150, "horizon": -1}, r"action_guard.horizon=-1.0 is out of range"),
        ({"separation": 150, "sparse": [50, 10]}, r"action_guard.sparse=.* must be \(separation, horizon"),
        ({"separation": 150, "sparse": [50, 10, 0]}, r"action_guard.sparse min_friends=0 is out of range"),
        ({"separation": 150, "sparse": "50:10:11"}, r"action_guard.sparse must be \[separation"),
        ({"separation": 150, "radius": 3}, r"action_guard: unknown key\(s\) \['radius'\]"),
        (150, r"action_guard must be a mapping"),
    ],
)
def test_check_action_guard_names_the_field(section, message):
    from usvhunt_sb3.policies.guard import check_action_guard

    with pytest.raises(ValueError, match=message):
        check_action_guard(section)


def test_check_action_guard_fills_the_defaults():
    from usvhunt_sb3.policies.guard import check_action_guard

    assert check_action_guard(None) is None
    assert check_action_guard({"separation": 150}) == {"separation": 150.0, "horizon": 0.0, "sparse": None}
    full = check_action_guard({"separation": 150, "horizon": 2, "sparse": [50, 10, 11]})
    assert full == {"separation": 150.0, "horizon": 2.0, "sparse": [50.0, 10.0, 11]}
