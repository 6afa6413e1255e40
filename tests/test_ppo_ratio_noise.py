"""benchmarks/ppo_ratio_noise.py: PPO's first ratio with dropout on and off, on one rollout."""

from __future__ import annotations

import json
import pathlib
import runpy

from usvhunt_sb3.algos import DPOMHPPO
from usvhunt_sb3.config import HuntConfig
from usvhunt_sb3.vec_env import make_vec_env

SCRIPT = pathlib.Path(__file__).resolve().parents[1] / "benchmarks" / "ppo_ratio_noise.py"
MOD = runpy.run_path(str(SCRIPT), run_name="bench_ppo_ratio_noise")


def _model(dropout: float, **world) -> DPOMHPPO:
    return DPOMHPPO(
        env=make_vec_env(HuntConfig(n_usvs=3, n_evaders=1, t_max=20.0, **world), n_envs=2, seed=0),
        n_steps=16,
        batch_size=96,
        seed=0,
        # a narrow policy, so that dropout's shift of the mean shows; no standardiser (its
        # statistics move in train mode too)
        policy_kwargs=dict(
            log_std_init=-4.0,
            lstm_hidden_size=8,
            pre_rnn_arch=[8],
            features_extractor_kwargs=dict(embed_dim=8, dropout=dropout, standardize=False),
        ),
    )


def test_dropout_moves_the_first_ratio_and_nothing_else_does():
    noisy = MOD["ratio_noise"](_model(0.5), clip_range=0.05)
    assert noisy["rows"] == 96 and noisy["failed_share"] == 0.0
    assert noisy["dropout_on"]["clip_fraction"] > 0.2 and noisy["dropout_on"]["approx_kl"] > 0
    off = noisy["dropout_off"]  # the rollout's own ratio, 1 up to the sequence kernel's rounding
    assert off["clip_fraction"] == 0.0 and off["zero_gradient_share"] == 0.0
    assert off["mean_abs_ratio_minus_1"] < 1e-6 and abs(off["approx_kl"]) < 1e-9
    plain = MOD["ratio_noise"](_model(0.0), clip_range=0.05)
    assert plain["dropout_on"] == plain["dropout_off"] and plain["dropout_on"]["clip_fraction"] == 0.0
    broken = MOD["ratio_noise"](_model(0.0, max_failures=2, failure_interval=3.0), clip_range=0.05)
    assert 0.0 < broken["failed_share"] < 1.0


def test_command_line_writes_the_record(tmp_path, tiny_model):
    path = tiny_model(tmp_path / "tiny.zip")
    out = tmp_path / "r.json"
    args = ["--policy", str(path), "--scenario", "6v3", "--n-steps", "8", "--out", str(out)]
    assert MOD["main"](args) == 0
    record = json.loads(out.read_text())
    assert record["rows"] == 8 * 6 and set(record["dropout_on"]) == set(record["dropout_off"])
