"""benchmarks/failure_anatomy.py: lost evaders against rings that never close."""

from __future__ import annotations

import json
import pathlib
import runpy

import numpy as np
import pytest

from usvhunt_sb3.config import HuntConfig

SCRIPT = pathlib.Path(__file__).resolve().parents[1] / "benchmarks" / "failure_anatomy.py"
MOD = runpy.run_path(str(SCRIPT), run_name="bench_failure_anatomy")


def _flee_east(obs):
    """Every USV heads east at full speed: the fleet leaves every evader behind."""
    return np.tile(np.array([1.0, 0.0], np.float32), (len(obs["self"]), 1))


def test_a_fleet_that_runs_away_loses_every_evader():
    config = HuntConfig(n_usvs=3, n_evaders=1, t_max=300.0)
    result = MOD["anatomy"](_flee_east, config, seeds=[0, 1])
    assert result["success_rate"] == 0.0 and result["failures"] == 2
    assert result["free_per_failure"] == 1.0 and result["lost_share"] == 1.0
    assert 0.0 < result["seen_share"] < 0.5  # seen at the start only
    assert result["hunters_in_view"] is None  # no evader left in view
    assert result["blind_speed"] == pytest.approx(1.0)
    assert result["blind_share"] > 0.5
    assert [e["seed"] for e in result["episodes"]] == [0, 1]
    # At the end all three USVs are away from the evader, by far more than d_obs (300 s at up to 10 m/s).
    assert result["away_per_failure"] == 3.0 and result["away_distance_m"] > 1000.0
    assert result["all_away_share"] == 1.0 and all(e["all_away"] for e in result["episodes"])
    # The fleet left its start for 300 s east; the evader stayed much nearer the start than to it.
    assert result["free_from_fleet_m"] > 1000.0 and result["free_from_start_m"] < result["free_from_fleet_m"] - 500.0


def test_same_seeds_same_anatomy():
    config = HuntConfig(n_usvs=3, n_evaders=1, t_max=60.0)
    first = MOD["anatomy"]("heuristic", config, seeds=[5, 6])
    assert first == MOD["anatomy"]("heuristic", config, seeds=[5, 6])
    assert 0.0 <= first["success_rate"] <= 1.0


def test_script_writes_a_record_per_policy(tmp_path, capsys):
    out = tmp_path / "fa.json"
    argv = ["--scenario", "3v1", "--episodes", "2", "--policies", "heuristic,heuristic:gain=0.05", "--out", str(out)]
    assert MOD["main"](argv) == 0
    data = json.loads(out.read_text())
    assert [r["policy"] for r in data["records"]] == ["heuristic", "heuristic:gain=0.05"]
    assert all(len(r["episodes"]) == 2 for r in data["records"])
    assert "blind speed" in capsys.readouterr().out


@pytest.mark.parametrize(
    "bad, message",
    [(["--episodes", "0"], "--episodes must be >= 1"), (["--policies", "nope"], "unknown policy 'nope'")],
)
def test_bad_arguments_are_named(bad, message, capsys):
    with pytest.raises(SystemExit):
        MOD["main"](["--scenario", "3v1", *bad])
    assert message in capsys.readouterr().err


def test_memory_counts_ghosts_and_empty_memory_sets():
    plain = MOD["anatomy"]("heuristic", HuntConfig(n_usvs=3, n_evaders=1, t_max=60.0), seeds=[5])
    assert plain["ghost_share"] is None and plain["blind_empty_share"] is None  # no memory in this world
    assert plain["blind_empty_speed"] is None
    # A broken fleet captures evaders out of some USVs' view: they keep ghosts, until the news clears them.
    shares = {}
    for news in (False, True):
        world = HuntConfig(n_usvs=6, n_evaders=3, t_max=200.0, max_failures=3, evader_memory=True, share_captures=news)
        shares[news] = MOD["anatomy"]("heuristic", world, seeds=[0, 1])["ghost_share"]
    assert shares[False] > 0.05 and shares[True] < 0.01  # the news travels one hop per step: not quite 0
    config = HuntConfig(n_usvs=3, n_evaders=1, t_max=300.0, evader_memory=True)
    result = MOD["anatomy"](_flee_east, config, seeds=[0])
    # Running east, the fleet keeps its one evader in memory (dead-reckoned behind it, never passed)...
    assert result["ghost_share"] == 0.0  # ...and it is never captured, so never a ghost
    assert result["blind_empty_share"] < 0.5


def test_script_takes_world_overrides_and_the_guard(tmp_path, capsys, tiny_model):
    out = tmp_path / "fa.json"
    argv = ["--scenario", "3v1", "--episodes", "1", "--policies", "pretrained", "--out", str(out)]
    argv += ["--guard", "150", "--guard-sparse", "50:10:11", "--env-kwargs", "t_max=20", "share_captures=true"]
    argv += ["evader_memory=true"]
    assert MOD["main"](argv) == 0
    record = json.loads(out.read_text())["records"][0]
    assert record["policy"] == "pretrained+guard150_below11_guard50h10"
    assert record["ghost_share"] is not None and record["episodes"][0]["seed"] == 20000
    for bad, message in (
        (["--env-kwargs", "max_failures=2"], "--env-kwargs max_failures: set it with --failures"),
        (["--env-kwargs", "share_captures=true"], "share_captures=true needs evader_memory=true"),
        (["--guard-sparse", "50:10:11"], "--guard-sparse needs a guard"),
        (["--env-kwargs", "t_max"], "--env-kwargs: "),
        (["--policies", "heuristic", "--guard", "150"], "--guard applies to learned models only"),
    ):
        with pytest.raises(SystemExit):
            MOD["main"](["--scenario", "3v1", "--episodes", "1", *bad])
        assert message in capsys.readouterr().err
    # A model without the memory in a relay world: refused by name before any episode is played.
    plain = tiny_model(tmp_path / "plain.zip")
    with pytest.raises(SystemExit):
        MOD["main"](
            ["--scenario", "3v1", "--policies", f"heuristic,{plain}", "--env-kwargs", "evader_memory=true"]
            + ["share_sightings=true"]
        )
    assert f"--policies {plain}: share_sightings=true relays sightings" in capsys.readouterr().err


def test_script_takes_the_handover(tmp_path, capsys):
    out = tmp_path / "fa.json"
    argv = ["--scenario", "6v3", "--episodes", "1", "--failures", "3", "--policies", "pretrained", "--out", str(out)]
    argv += ["--guard", "150", "--handover", "5", "--env-kwargs", "t_max=30"]
    assert MOD["main"](argv) == 0
    record = json.loads(out.read_text())["records"][0]
    assert record["policy"] == "pretrained+guard150+handover5"
    assert 0.0 < record["handover_share"] <= 1.0
    for bad, message in (
        (["--policies", "heuristic", "--handover", "5"], "--handover applies to learned models only"),
        (["--policies", "pretrained", "--handover", "0"], "--handover=0 is out of range"),
        (["--policies", "pretrained", "--handover-heuristic", "heuristic:gain=0.1"], "needs --handover K"),
    ):
        with pytest.raises(SystemExit):
            MOD["main"](["--scenario", "3v1", "--episodes", "1", *bad])
        assert message in capsys.readouterr().err
