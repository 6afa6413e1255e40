"""benchmarks/checkpoint_curve.py: every checkpoint of a run evaluated on the same seeds."""

from __future__ import annotations

import json
import pathlib
import runpy
import shutil
import time

import pytest

SCRIPT = pathlib.Path(__file__).resolve().parents[1] / "benchmarks" / "checkpoint_curve.py"
MOD = runpy.run_path(str(SCRIPT), run_name="bench_checkpoint_curve")


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory, tiny_model) -> pathlib.Path:
    """A run directory like train's: a warm start, two checkpoints (one short 6v3 model), a TB log."""
    root = tmp_path_factory.mktemp("run") / "dpomh" / "usv_hunt-6v3_0"
    (root / "checkpoints").mkdir(parents=True)
    tiny_model(root / "pretrained.zip")
    (root / "pretrain.json").write_text(json.dumps({"env_steps": 480, "wall_time_s": 12.5}))
    for steps in (96, 48):  # written out of order: the curve sorts by timesteps
        shutil.copy(root / "pretrained.zip", root / "checkpoints" / f"rl_model_{steps}_steps.zip")
        state = {"num_timesteps": steps, **({"ppo_wall_s": 7.5} if steps == 96 else {})}  # 48: an older checkpoint
        (root / "checkpoints" / f"rl_model_{steps}_steps.json").write_text(json.dumps(state))
    (root / "checkpoints" / "rl_model_144_steps.zip").write_bytes(b"")  # incomplete: no .json, left out
    tb = root / "tb" / "dpomh_1"
    tb.mkdir(parents=True)
    (tb / f"events.out.tfevents.{int(time.time()) - 100}.host.1.0").write_bytes(b"")
    return root


def test_curve_in_training_order_then_resumed_from_its_json(run_dir, tmp_path, monkeypatch, capsys):
    out, png = tmp_path / "curve.json", tmp_path / "curve.png"
    argv = [str(run_dir), "--scenario", "6v3", "--episodes", "1", "--threshold", "0", "--no-progress"]
    rows = MOD["main"]([*argv, "--out", str(out), "--plot", str(png)])
    order = [("warm start", 0), ("checkpoint", 48), ("checkpoint", 96)]
    assert [(r["label"], r["ppo_timesteps"]) for r in rows] == order
    assert rows[0]["ppo_wall_s"] is None
    assert 90.0 <= rows[1]["ppo_wall_s"] < 3600.0  # no ppo_wall_s: from the TB file's time stamp
    assert rows[2]["ppo_wall_s"] == 7.5  # the checkpoint's own
    # the same weights on the same seed: the same episode (deterministic evaluation)
    assert len({(r["success_rate"], r["completion_time_s"], r["reward_per_step"]) for r in rows}) == 1
    saved = json.loads(out.read_text())
    assert saved["first_reaching"]["label"] == "warm start"
    assert saved["warm_start"] == {"env_steps": 480, "wall_time_s": 12.5}
    assert png.stat().st_size > 0
    assert "first success >= 0.00: warm start at 0 PPO timesteps" in capsys.readouterr().out

    def no_evaluation(*args, **kwargs):
        raise AssertionError("a cached checkpoint was evaluated again")

    monkeypatch.setitem(MOD["main"].__globals__, "evaluate", no_evaluation)
    assert MOD["main"]([*argv, "--out", str(out)]) == rows  # everything cached
    with pytest.raises(AssertionError, match="evaluated again"):  # other settings: not reused
        MOD["main"]([*argv, "--out", str(out), "--seed-base", "20000"])


def test_first_reaching_and_bad_inputs(tmp_path, capsys):
    rows = [{"success_rate": s} for s in (0.5, 0.8, 0.9)]
    assert MOD["first_reaching"](rows, 0.8) is rows[1] and MOD["first_reaching"](rows, 0.95) is None
    with pytest.raises(SystemExit):
        MOD["main"]([str(tmp_path), "--out", str(tmp_path / "c.json")])
    assert "no checkpoints" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        MOD["main"]([str(tmp_path), "--threshold", "1.5"])
    assert "--threshold=1.5 is out of range: allowed [0, 1]" in capsys.readouterr().err
    (tmp_path / "pretrained.zip").write_bytes(b"")
    bad = tmp_path / "bad.json"
    bad.write_text("{")
    with pytest.raises(SystemExit):
        MOD["main"]([str(tmp_path), "--out", str(bad)])
    assert "is not valid JSON" in capsys.readouterr().err


def test_plot_of_several_curves(tmp_path):
    from PIL import Image

    from usvhunt_sb3.plots import plot_checkpoint_curve

    def curve(shift: float) -> list[dict]:
        return [
            {
                "ppo_timesteps": t,
                "success_rate": s,
                "success_ci95": [s - 0.1, s + 0.05],
                "completion_time_s": 300 - t / 1e4,
            }
            for t, s in ((0, 0.5 + shift), (1000, 0.7 + shift))
        ]

    out = plot_checkpoint_curve({"10000+": curve(0.0), "20000+": curve(0.1)}, tmp_path / "c.png", threshold=0.8)
    assert out.is_file() and Image.open(out).size[0] > 500
    assert plot_checkpoint_curve({}, tmp_path / "none.png") is None and not (tmp_path / "none.png").exists()
