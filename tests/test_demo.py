"""The demo command writes a GIF and a trajectory PNG of one seeded episode."""

from __future__ import annotations

import pytest
from PIL import Image

from usvhunt_sb3.demo import main, run_demo


def test_demo_heuristic_writes_gif_and_png(tmp_path):
    result = run_demo("heuristic", "3v1", seed=1, out=tmp_path, max_steps=12)
    gif = tmp_path / "heuristic_3v1_seed1.gif"
    assert gif.exists() and (tmp_path / "heuristic_3v1_seed1.png").exists()
    assert Image.open(gif).n_frames == result["frames"] == 13  # reset + 12 steps


def test_demo_cli_rejects_missing_checkpoint(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--model", str(tmp_path / "nope.zip"), "--out", str(tmp_path)])
    assert exc.value.code == 2
    assert "no such checkpoint" in capsys.readouterr().err


def test_demo_cli_names_the_flag_of_a_bad_value(tmp_path, capsys):
    bad = tmp_path / "config.yml"
    bad.write_text("n_steps: 128\n")
    cases = [
        (["--seed", "-2"], "--seed must be an integer >= 0, got -2"),
        (["--max-steps", "0"], "--max-steps must be an integer >= 1, got 0"),
        (["--model", str(bad)], "is not a checkpoint: not a .zip archive written by model.save()"),
    ]
    for args, message in cases:
        with pytest.raises(SystemExit) as exc:
            main([*args, "--out", str(tmp_path)])
        assert exc.value.code == 2
        assert message in capsys.readouterr().err
    assert not list(tmp_path.glob("*.png"))


def test_demo_cli_with_failures(tmp_path, capsys):
    args = ["--model", "heuristic", "--scenario", "3v1", "--failures", "1", "--max-steps", "5", "--out", str(tmp_path)]
    assert main(args) == 0
    assert (tmp_path / "heuristic_3v1_seed0_f1.png").exists()
    assert "wrote" in capsys.readouterr().out


def test_demo_cli_with_the_guard(tmp_path, capsys):
    args = ["--model", "pretrained", "--scenario", "3v1", "--max-steps", "4", "--out", str(tmp_path), "--size", "120"]
    assert main([*args, "--guard", "120"]) == 0
    assert (tmp_path / "dpomh_12v6_guard120_3v1_seed0.png").exists()
    for bad in ("0", "nan"):
        with pytest.raises(SystemExit):
            main([*args, "--guard", bad])
        assert "--guard" in capsys.readouterr().err
    assert main([*args, "--guard", "50", "--guard-horizon", "10"]) == 0
    assert (tmp_path / "dpomh_12v6_guard50h10_3v1_seed0.png").exists()
    with pytest.raises(SystemExit):
        main([*args, "--guard", "50", "--guard-horizon", "-2"])
    assert "--guard-horizon" in capsys.readouterr().err
    assert main([*args, "--guard", "150", "--guard-sparse", "50:10:8"]) == 0
    assert (tmp_path / "dpomh_12v6_guard150_below8_guard50h10_3v1_seed0.png").exists()
    with pytest.raises(SystemExit):  # a sparse guard needs the guard itself
        main([*args, "--guard-sparse", "50:10:8"])
    assert "--guard-sparse needs a guard" in capsys.readouterr().err


def test_demo_cli_with_env_kwargs(tmp_path, capsys):
    args = ["--model", "pretrained", "--scenario", "3v1", "--failures", "1", "--max-steps", "4", "--size", "120"]
    assert main([*args, "--out", str(tmp_path), "--env-kwargs", "evader_memory=true", "share_captures=true"]) == 0
    assert (tmp_path / "dpomh_12v6_3v1_seed0_f1_evader_memory-True_share_captures-True.png").exists()
    with pytest.raises(SystemExit):  # the news needs the memory: named in the error
        main([*args, "--out", str(tmp_path), "--env-kwargs", "share_captures=true"])
    assert "share_captures=true needs evader_memory=true" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main([*args, "--out", str(tmp_path), "--env-kwargs", "max_failures=2"])
    assert "--env-kwargs max_failures: set it with --failures" in capsys.readouterr().err
    with pytest.raises(ValueError, match="env_kwargs n_usvs: set it with the scenario argument"):
        run_demo("pretrained", "3v1", 0, tmp_path, env_kwargs={"n_usvs": 4})  # the API names its arguments


def test_demo_cli_with_the_handover(tmp_path, capsys):
    args = ["--scenario", "3v1", "--failures", "1", "--max-steps", "6", "--out", str(tmp_path), "--size", "120"]
    assert main(["--model", "pretrained", *args, "--guard", "150", "--handover", "2"]) == 0
    assert (tmp_path / "dpomh_12v6_guard150_handover2_3v1_seed0_f1.png").exists()
    with pytest.raises(SystemExit):  # the heuristic handing over to itself: refused, not ignored
        main(["--model", "heuristic", *args, "--handover", "2"])
    assert "--handover applies to learned models only" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["--model", "pretrained", *args, "--handover", "0"])
    assert "--handover=0 is out of range" in capsys.readouterr().err
    with pytest.raises(ValueError, match="handover applies to a learned policy"):
        run_demo("heuristic", "3v1", out=tmp_path, max_steps=2, handover=2)


def test_demo_cli_reports_seconds_not_steps(tmp_path, capsys):
    args = ["--model", "heuristic", "--scenario", "3v1", "--max-steps", "6", "--out", str(tmp_path), "--size", "120"]
    assert main([*args, "--env-kwargs", "dt=0.5", "--no-progress"]) == 0
    assert "captured in 3 s;" in capsys.readouterr().out  # 6 steps of 0.5 s


def test_demo_refuses_an_evader_memory_the_model_contradicts(tmp_path):
    # The shipped policy observes the memory: it would play with it, under a "-False" file name.
    with pytest.raises(ValueError, match="evader_memory=False: this model observes the evader memory"):
        run_demo("pretrained", "3v1", out=tmp_path, max_steps=2, env_kwargs={"evader_memory": False})
    assert not list(tmp_path.glob("*"))


def test_demo_names_a_runs_model_by_its_run_folder(tmp_path):
    import shutil

    from usvhunt_sb3.pretrained import pretrained_path

    for run in ("dpomh/usv_hunt-12v6_0", "dpomh/usv_hunt-12v6_1", "il/usv_hunt-12v6_0"):
        (tmp_path / run).mkdir(parents=True)
        shutil.copy(pretrained_path(), tmp_path / run / "model.zip")
        run_demo(str(tmp_path / run / "model.zip"), "3v1", out=tmp_path / "out", max_steps=1, size=120)
        run_demo(str(tmp_path / run), "3v1", out=tmp_path / "dirs", max_steps=1, size=120)  # the run folder
    names = sorted(p.name for p in (tmp_path / "out").glob("*.png"))
    assert names == [
        "dpomh_usv_hunt-12v6_0_model_3v1_seed0.png",
        "dpomh_usv_hunt-12v6_1_model_3v1_seed0.png",
        "il_usv_hunt-12v6_0_model_3v1_seed0.png",
    ]
    assert sorted(p.name for p in (tmp_path / "dirs").glob("*.png")) == names


def test_demo_cli_names_the_flag_of_more_bad_values(tmp_path, capsys):
    cases = [
        (["--scenario", "3v1", "--failures", "5"], "--failures must be in [0, 3] (the USVs of 3v1), got 5"),
        (["--frame-every", "0"], "--frame-every must be an integer >= 1, got 0"),
        (["--size", "10"], "--size must be an integer >= 64, got 10"),
        (["--model", "heuristic", "--guard", "150"], "--guard applies to a learned model, not to --model heuristic"),
    ]
    for args, message in cases:
        with pytest.raises(SystemExit) as exc:
            main([*args, "--out", str(tmp_path)])
        assert exc.value.code == 2
        assert message in capsys.readouterr().err
    with pytest.raises(ValueError, match="guard applies to a learned policy"):
        run_demo("heuristic", "3v1", out=tmp_path, max_steps=2, guard=150.0)
    assert not list(tmp_path.glob("*.png"))


def test_demo_plays_evaluates_episode_for_a_random_actor_too(tmp_path):
    # The random actor draws from a stream of its own, not from the world's default_rng(seed).
    from usvhunt_sb3.config import HuntConfig
    from usvhunt_sb3.evaluation import evaluate

    demo = run_demo("random", "3v1", seed=5, out=tmp_path, env_kwargs={"t_max": 20}, size=100)
    record = evaluate("random", HuntConfig.from_scenario("3v1", t_max=20), seeds=[5])["records"][0]
    assert demo["reward_per_step"] == record["reward_per_step"]
    assert demo["reward_terms_per_step"]["guide"] == record["reward_guide_per_step"]


def test_demo_cli_names_an_out_that_is_a_file(tmp_path, capsys):
    (tmp_path / "f").write_text("x")
    with pytest.raises(SystemExit) as exc:
        main(["--model", "heuristic", "--scenario", "3v1", "--max-steps", "1", "--out", str(tmp_path / "f")])
    assert exc.value.code == 2 and "--out" in capsys.readouterr().err
