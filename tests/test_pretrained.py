"""The shipped 12v6 policy loads, runs at other fleet sizes and drives the demo."""

from __future__ import annotations

import numpy as np
import pytest

from usvhunt_sb3.demo import main
from usvhunt_sb3.evaluation import evaluate, load_model
from usvhunt_sb3.pretrained import available, pretrained_info, pretrained_path


def test_shipped_policy_is_small_and_documented():
    assert "dpomh_12v6" in available()
    path = pretrained_path()
    assert path.stat().st_size < 5 * 2**20  # "a few MB at most"
    info = pretrained_info()
    for key in ("command", "training", "evaluation"):
        assert key in info, key
    assert 0.0 <= info["evaluation"]["12v6"]["success_rate"] <= 1.0


def test_unknown_pretrained_name_is_a_clear_error():
    with pytest.raises(FileNotFoundError, match=r"no pretrained policy 'nope'.*shipped: \['dpomh_12v6'"):
        pretrained_path("nope")


@pytest.mark.parametrize("scenario", ["3v1", "24v12"])
def test_shipped_policy_runs_at_other_fleet_sizes(scenario):
    model = load_model(pretrained_path(), scenario)
    result = evaluate(model, scenario, episodes=1, t_max=8.0)
    assert result["episodes"] == 1 and np.isfinite(result["reward_per_step"])


def test_demo_defaults_to_the_shipped_policy(tmp_path, capsys):
    assert main(["--scenario", "3v1", "--max-steps", "4", "--out", str(tmp_path)]) == 0
    assert (tmp_path / "dpomh_12v6_3v1_seed0.gif").exists() and (tmp_path / "dpomh_12v6_3v1_seed0.png").exists()
    assert "wrote" in capsys.readouterr().out


def test_export_policy_drops_the_optimiser_state_and_acts_the_same(tmp_path):
    from usvhunt_sb3 import DPOMHPPO, make_vec_env
    from usvhunt_sb3.pretrained import export_policy

    env = make_vec_env("3v1", n_envs=1, seed=0, t_max=10.0)
    model = DPOMHPPO(env=env, n_steps=8, batch_size=24, n_epochs=1, seed=0, policy_kwargs={"lstm_hidden_size": 16})
    model.learn(24)  # Adam now holds moments for every weight
    model.save(tmp_path / "trained.zip")
    out = export_policy(tmp_path / "trained", tmp_path / "shipped.zip")
    assert out == tmp_path / "shipped.zip" and out.stat().st_size < (tmp_path / "trained.zip").stat().st_size
    shipped = DPOMHPPO.load(out)
    assert not shipped.policy.optimizer.state_dict()["state"]
    # the fresh optimiser keeps the policy's settings (Adam's eps), not torch's defaults
    assert model.policy.optimizer_kwargs.get("eps") == 1e-5
    assert shipped.policy.optimizer.param_groups[0]["eps"] == model.policy.optimizer.param_groups[0]["eps"] == 1e-5
    obs = env.reset()
    start = np.ones(3, dtype=bool)
    np.testing.assert_array_equal(
        shipped.predict(obs, episode_start=start, deterministic=True)[0],
        model.predict(obs, episode_start=start, deterministic=True)[0],
    )
    with pytest.raises(FileNotFoundError, match="checkpoint not found"):
        export_policy(tmp_path / "missing", tmp_path / "x.zip")
