"""usvhunt_sb3.averaging: the mean of a run's checkpoints' weights."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch as th

from usvhunt_sb3.averaging import (
    average_checkpoints,
    average_state_dicts,
    main,
    normalised_weights,
    tail_checkpoints,
)


def test_average_state_dicts_means_floats_and_keeps_dtypes():
    a = {"w": th.tensor([1.0, 2.0]), "h": th.tensor([0.5], dtype=th.float16), "n": th.tensor(3)}
    b = {"w": th.tensor([3.0, 6.0]), "h": th.tensor([1.5], dtype=th.float16), "n": th.tensor(3)}
    out = average_state_dicts([a, b])
    assert th.equal(out["w"], th.tensor([2.0, 4.0]))
    assert out["h"].dtype == th.float16 and out["h"].item() == 1.0
    assert out["n"].item() == 3
    assert th.equal(a["w"], th.tensor([1.0, 2.0]))  # inputs untouched
    assert th.equal(average_state_dicts([a])["w"], a["w"])


@pytest.mark.parametrize(
    ("b", "match"),
    [
        ({"w": th.zeros(2), "x": th.zeros(1), "n": th.tensor(3)}, "other parameters"),
        ({"w": th.zeros(3), "n": th.tensor(3)}, r"w has shape \(3,\)"),
        ({"w": th.zeros(2), "n": th.tensor(4)}, "non-float tensor n differs"),
    ],
)
def test_average_state_dicts_refuses_networks_that_differ(b, match):
    with pytest.raises(ValueError, match=match):
        average_state_dicts([{"w": th.zeros(2), "n": th.tensor(3)}, b])
    with pytest.raises(ValueError, match="at least one"):
        average_state_dicts([])


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory, tiny_model):
    """A run directory with three checkpoints: one tiny model, then two copies with shifted weights."""
    from usvhunt_sb3.algos import DPOMHPPO

    root = tmp_path_factory.mktemp("run")
    (root / "checkpoints").mkdir()
    first = tiny_model(root / "checkpoints" / "rl_model_48_steps.zip")
    model = DPOMHPPO.load(first, device="cpu")
    for steps in (96, 144):  # cumulative: +0.3, then +0.6 over the first
        with th.no_grad():
            for p in model.policy.parameters():
                p.add_(0.3)
        model.save(root / "checkpoints" / f"rl_model_{steps}_steps.zip")
    for steps in (48, 96, 144):
        (root / "checkpoints" / f"rl_model_{steps}_steps.json").write_text(json.dumps({"num_timesteps": steps}))
    return root


def test_tail_checkpoints_takes_the_newest(run_dir):
    assert [p.name for p in tail_checkpoints(run_dir, 2)] == ["rl_model_96_steps.zip", "rl_model_144_steps.zip"]
    with pytest.raises(ValueError, match="3 complete checkpoints, fewer than last=4"):
        tail_checkpoints(run_dir, 4)
    with pytest.raises(ValueError, match="last=0 must be an integer >= 1"):
        tail_checkpoints(run_dir, 0)


def test_average_checkpoints_writes_the_mean_model_and_its_sources(run_dir, tmp_path):
    from usvhunt_sb3.algos import DPOMHPPO
    from usvhunt_sb3.vec_env import make_vec_env

    paths = tail_checkpoints(run_dir, 3)
    out = average_checkpoints(paths, tmp_path / "avg")
    assert out == tmp_path / "avg.zip"
    record = json.loads((tmp_path / "avg.json").read_text())
    assert record["averaged_from"] == [str(p) for p in paths] and record["num_timesteps"] == [48, 48, 48]
    avg = DPOMHPPO.load(out, device="cpu")
    middle = DPOMHPPO.load(paths[1], device="cpu")  # the weights were w, w + 0.3, w + 0.6: the mean is w + 0.3
    for (name, p), q in zip(avg.policy.state_dict().items(), middle.policy.state_dict().values(), strict=True):
        if th.is_floating_point(p):
            th.testing.assert_close(p, q, msg=name)
    assert not avg.policy.optimizer.state_dict()["state"]  # a fresh optimiser
    venv = make_vec_env("6v3", n_envs=1, seed=3, t_max=20.0)
    obs, start = venv.reset(), np.ones(venv.num_envs, dtype=bool)
    np.testing.assert_allclose(
        avg.predict(obs, episode_start=start, deterministic=True)[0],
        middle.predict(obs, episode_start=start, deterministic=True)[0],
        atol=1e-5,
    )
    venv.close()


def test_cli_from_a_run_directory_and_its_errors(run_dir, tmp_path, capsys):
    assert main([str(run_dir), "--last", "2", "--out", str(tmp_path / "a.zip")]) == 0
    assert "the mean of 2 checkpoints (rl_model_96_steps.zip, rl_model_144_steps.zip)" in capsys.readouterr().out
    assert (tmp_path / "a.zip").is_file()
    with pytest.raises(SystemExit):
        main([str(run_dir), "--last", "5", "--out", str(tmp_path / "b.zip")])
    assert "fewer than last=5" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main([str(tmp_path / "missing.zip"), "--out", str(tmp_path / "c.zip")])
    assert "not found" in capsys.readouterr().err
    with pytest.raises(SystemExit):  # --last with zips would be ignored: refused instead
        main([str(tmp_path / "a.zip"), "--last", "2", "--out", str(tmp_path / "d.zip")])
    assert "--last applies to one run directory" in capsys.readouterr().err
    with pytest.raises(SystemExit):  # a mistyped run directory is named as missing
        main([str(tmp_path / "nope_dir"), "--last", "3", "--out", str(tmp_path / "e.zip")])
    assert "no such run directory or checkpoint: " in capsys.readouterr().err


def test_weighted_mean_is_the_point_on_the_line(run_dir, tmp_path, capsys):
    from usvhunt_sb3.algos import DPOMHPPO

    first, _, last = tail_checkpoints(run_dir, 3)  # w and w + 0.6
    assert main([str(first), str(last), "--weights", "1", "3", "--out", str(tmp_path / "w.zip")]) == 0
    assert "the weighted mean of 2 checkpoints (rl_model_48_steps.zip x 0.25, rl_model_144_steps.zip x 0.75)" in (
        capsys.readouterr().out
    )
    assert json.loads((tmp_path / "w.json").read_text())["weights"] == [0.25, 0.75]
    mixed = DPOMHPPO.load(tmp_path / "w.zip", device="cpu").policy.state_dict()
    base = DPOMHPPO.load(first, device="cpu").policy.state_dict()
    shifted = [k for k, p in DPOMHPPO.load(last, device="cpu").policy.named_parameters()]
    for name in shifted:  # parameters moved by +0.6: a quarter of the way from `last` back is +0.45
        th.testing.assert_close(mixed[name], base[name] + 0.45, msg=name)


@pytest.mark.parametrize(
    ("weights", "match"),
    [
        ([1.0], "got 1 for 2 inputs"),
        ([1.0, -1.0], r"weights\[1\]=-1.0 must be a finite number >= 0"),
        ([float("nan"), 1.0], r"weights\[0\]=nan"),
        ([0.0, 0.0], "all are 0"),
    ],
)
def test_bad_weights_are_refused_by_name(weights, match):
    with pytest.raises(ValueError, match=match):
        normalised_weights(weights, 2)
    with pytest.raises(ValueError, match=match):  # before any checkpoint is read
        average_checkpoints(["missing_a.zip", "missing_b.zip"], "unused.zip", weights)


def test_equal_weights_by_default():
    assert normalised_weights(None, 4) == [0.25] * 4
    with pytest.raises(ValueError, match="count=0 must be an integer >= 1"):
        normalised_weights(None, 0)
    a, b = {"w": th.zeros(2)}, {"w": th.full((2,), 2.0)}
    th.testing.assert_close(average_state_dicts([a, b], [3, 1])["w"], th.full((2,), 0.5))


def test_pretrained_names_the_shipped_policy(tmp_path):
    from usvhunt_sb3.pretrained import pretrained_path

    out = average_checkpoints(["pretrained", pretrained_path()], tmp_path / "p.zip", [1, 3])
    assert json.loads((tmp_path / "p.json").read_text())["averaged_from"] == [str(pretrained_path())] * 2
    assert out.is_file()
