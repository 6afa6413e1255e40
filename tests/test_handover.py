"""The hunt handover: the heuristic's action for USVs that see an evader and few friends."""

from __future__ import annotations

import pathlib
import runpy

import numpy as np
import pytest

from usvhunt_sb3.config import HuntConfig
from usvhunt_sb3.evaluation import evaluate, load_model
from usvhunt_sb3.policies import HeuristicPolicy
from usvhunt_sb3.policies.handover import add_hunt_handover, check_min_friends, handover_label, handover_rows
from usvhunt_sb3.pretrained import pretrained_path


def _masks(evaders: list[int], friends: list[int], m: int = 3, k: int = 5) -> dict[str, np.ndarray]:
    """Observations of B USVs that see ``evaders[i]`` evaders and ``friends[i]`` friends (masks only)."""
    ev = np.zeros((len(evaders), m), dtype=np.float32)
    fr = np.zeros((len(friends), k), dtype=np.float32)
    for i, (e, f) in enumerate(zip(evaders, friends, strict=True)):
        ev[i, :e], fr[i, :f] = 1.0, 1.0
    return {"evaders_mask": ev, "friends_mask": fr}


def test_handover_rows_need_an_evader_in_view_and_few_friends():
    obs = _masks(evaders=[0, 1, 1, 2, 0], friends=[0, 0, 3, 4, 5])
    assert handover_rows(obs, 4).tolist() == [False, True, True, False, False]
    assert handover_rows(obs, 5).tolist() == [False, True, True, True, False]
    assert handover_rows(obs, 1).tolist() == [False, True, False, False, False]  # only alone
    assert handover_label(11) == "handover11"


@pytest.mark.parametrize("bad", [0, -3, 1.5, float("nan"), float("inf"), "11", True, None])
def test_min_friends_out_of_range_is_refused_by_name(bad):
    with pytest.raises(ValueError, match=r"min_friends=.* is out of range: allowed integers >= 1"):
        check_min_friends(bad)
    with pytest.raises(ValueError, match="min_friends"):
        add_hunt_handover(lambda obs: np.zeros((1, 2)), HuntConfig(), bad)
    assert check_min_friends(11.0) == 11


class _Recorder(HeuristicPolicy):
    """A heuristic that counts its calls and returns a marker action per row."""

    def __init__(self, config: HuntConfig) -> None:
        super().__init__(config)
        self.calls = self.resets = 0

    def __call__(self, obs, episode_start=None):
        self.calls += 1
        return np.full((len(obs["evaders_mask"]), 2), 0.5, dtype=np.float32)

    def reset(self, mask=None):
        self.resets += 1
        super().reset(mask)


def test_callable_takes_the_heuristic_on_its_rows_only_and_the_heuristic_steps_on_every_call():
    cfg = HuntConfig()
    heur = _Recorder(cfg)
    policy = add_hunt_handover(lambda obs: np.full((4, 2), -0.25, dtype=np.float32), cfg, 3, heur)
    obs = _masks(evaders=[1, 0, 1, 0], friends=[1, 1, 3, 0])
    # The last USV has failed (its observation is all zeros); the second is at rest but sees a friend.
    obs["self"] = np.array([[1.0], [0.0], [1.0], [0.0]], dtype=np.float32)
    out = policy(obs)
    assert out.dtype == np.float32
    assert out.tolist() == [[0.5, 0.5], [-0.25, -0.25], [-0.25, -0.25], [-0.25, -0.25]]
    assert policy.handover.share == pytest.approx(1 / 3)  # 1 of the 3 active USVs
    out = policy(_masks(evaders=[0, 0, 0, 0], friends=[0, 0, 0, 0]) | {"self": np.ones((4, 1), np.float32)})
    assert np.all(out == -0.25) and heur.calls == 2  # not taken, but stepped: its memory follows the episode
    assert policy.handover.share == pytest.approx(1 / 7)  # 1 of 3 + 4 active USV-steps
    policy.reset()
    assert heur.resets >= 1
    with pytest.raises(TypeError, match="SB3 model or a callable"):
        add_hunt_handover(42, cfg, 11)
    with pytest.raises(TypeError, match="HeuristicPolicy"):
        add_hunt_handover(lambda obs: obs, cfg, 11, heuristic=lambda obs: obs)


def test_handover_on_the_shipped_policy_is_deterministic_and_hands_over_with_a_broken_fleet():
    cfg = HuntConfig.from_scenario("12v6", max_failures=6)
    plain = evaluate(load_model(pretrained_path(), cfg), cfg, seeds=[540002])["records"]
    runs = []
    for _ in range(2):
        model = add_hunt_handover(load_model(pretrained_path(), cfg), cfg, 11)
        runs.append(evaluate(model, cfg, seeds=[540002])["records"])
        assert 0.0 < model.handover.share < 1.0
    assert runs[0] == runs[1]  # same seed, same episode
    assert runs[0] != plain  # the heuristic did act


def test_heuristic_oracle_handover_flags(tmp_path, capsys):
    script = pathlib.Path(__file__).resolve().parents[1] / "benchmarks" / "heuristic_oracle.py"
    main = runpy.run_path(str(script), run_name="bench_oracle")["main"]
    argv = ["--scenarios", "3v1", "--episodes", "1", "--out", str(tmp_path / "o.json")]
    recs = main(["--policies", "pretrained,heuristic", "--guard", "80", "--handover", "2", *argv])
    assert [r["method"] for r in recs] == ["pretrained+guard80+handover2", "heuristic"]
    assert 0.0 <= recs[0]["handover_share"] <= 1.0 and "handover_share" not in recs[1]
    recs = main(["--policies", "pretrained", "--handover", "2", "--handover-heuristic", "heuristic:gain=0.1", *argv])
    assert [r["method"] for r in recs] == ["pretrained+handover2(heuristic:gain=0.1)"]
    for flags, message in (
        (
            ["--policies", "heuristic", "--handover", "2"],
            "--handover applies to learned models only, and no learned model plays",
        ),
        (["--policies", "pretrained", "--handover", "0"], "--handover=0 is out of range"),
        (["--policies", "pretrained", "--handover-heuristic", "heuristic:gain=0.1"], "needs --handover K"),
        (["--policies", "pretrained", "--handover", "2", "--handover-heuristic", "random"], "must be heuristic"),
        (["--policies", "pretrained", "--handover", "2", "--handover-heuristic", "heuristic:nope=1"], "nope"),
    ):
        with pytest.raises(SystemExit):
            main([*flags, *argv])
        assert message in capsys.readouterr().err


def test_handover_vec_env_steps_with_the_heuristic_on_the_handed_over_rows():
    """The handover in the loop plays exactly what a plain VecEnv plays when given the handover's
    choice of the same observations (a twin heuristic stepping alongside), and not the raw actions."""
    from usvhunt_sb3.contract import is_critic_key
    from usvhunt_sb3.policies.handover import HandoverVecEnv, _Handover
    from usvhunt_sb3.vec_env import make_vec_env

    # Evaders in view from the start; a short radio range, so that some USVs see fewer than 3 friends.
    cfg = HuntConfig.from_scenario("6v3", t_max=30.0, d_obs=3000.0, d_comm=300.0)
    looped = HandoverVecEnv(make_vec_env(cfg, n_envs=2, seed=3), cfg, 3)
    plain, raw = make_vec_env(cfg, n_envs=2, seed=3), make_vec_env(cfg, n_envs=2, seed=3)
    twin = _Handover(cfg, 3, None)
    rng = np.random.default_rng(0)
    obs_l, obs_p, obs_r = looped.reset(), plain.reset(), raw.reset()
    starts = np.ones(plain.num_envs, dtype=bool)
    for _ in range(40):
        actions = rng.uniform(-1.0, 1.0, size=(looped.num_envs, 2)).astype(np.float32)
        chosen = twin.choose(actions, {k: v for k, v in obs_p.items() if not is_critic_key(k)}, starts)
        obs_l, _, dones_l, _ = looped.step(actions)
        obs_p, _, dones_p, _ = plain.step(chosen)
        obs_r, _, _, _ = raw.step(actions)
        starts = dones_p.astype(bool)
        for key in obs_l:
            np.testing.assert_array_equal(obs_l[key], obs_p[key])
        np.testing.assert_array_equal(dones_l, dones_p)
    assert looped.handover.taken == twin.taken > 0 and 0.0 < looped.handover.share < 1.0
    assert not np.array_equal(obs_l["self"], obs_r["self"])  # the heuristic's rows went elsewhere
    with pytest.raises(RuntimeError, match="reset"):
        HandoverVecEnv(make_vec_env(cfg, seed=0), cfg, 5).step_async(np.zeros((6, 2), dtype=np.float32))
    with pytest.raises(ValueError, match=r"min_friends=0 is out of range"):
        HandoverVecEnv(raw, cfg, 0)
    for env in (looped, plain, raw):
        env.close()
