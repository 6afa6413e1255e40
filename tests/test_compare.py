"""Tests of the method comparison (usvhunt_sb3.compare, benchmarks/compare.py) at smoke size."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import pytest
import torch as th

from usvhunt_sb3 import compare
from usvhunt_sb3.compare import EXPERIMENTS, METHODS, PRESETS, _target_hyperparams, build_settings, main, plan_jobs

ALL_METHODS = "dpomh,il,hist,minimap,heuristic,random"
REQUIRED = {
    "experiment": str,
    "method": str,
    "scenario": str,
    "seed": int,
    "timesteps": int,
    "episodes": int,
    "success_rate": float,
    "completion_time_s": float,
    "reward_per_step": float,
    "collisions_per_episode": float,
    "failures": int,
    "command": str,
    "package_version": str,
}


def smoke_args(out: Path, *extra: str, methods: str = ALL_METHODS) -> list[str]:
    return ["--preset", "smoke", "--methods", methods, "--out", str(out), "--no-progress", *extra]


def results(out: Path) -> dict:
    return json.loads((out / "results.json").read_text())


@pytest.fixture(scope="module")
def smoke_out(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One end-to-end smoke comparison of all six methods, shared (copy it before changing it)."""
    before = th.get_num_threads()
    th.set_num_threads(1)
    out = tmp_path_factory.mktemp("cmp") / "smoke"
    try:
        assert main(smoke_args(out)) == 0
    finally:
        th.set_num_threads(before)
    return out


def copy_of(smoke_out: Path, tmp_path: Path) -> Path:
    out = tmp_path / "out"
    shutil.copytree(smoke_out, out)
    return out


# ---------------------------------------------------------------------------------- end to end
def test_smoke_writes_every_output(smoke_out: Path) -> None:
    for name in ("results.json", "records.csv", "summary.csv", "results.md", "curves.csv", "compare.log"):
        assert (smoke_out / name).is_file(), name
    pngs = list((smoke_out / "plots").glob("*.png"))
    assert pngs and all(p.stat().st_size > 1000 for p in pngs)
    for method in ("dpomh", "il", "hist", "minimap"):
        run = smoke_out / "runs" / method / "usv_hunt-3v1_0"
        assert (run / "model.zip").is_file() and (run / "config.yml").is_file()
        assert list((run / "tb").rglob("events.out.tfevents.*")), f"{method}: no TensorBoard log"


def test_smoke_records_have_the_results_keys(smoke_out: Path) -> None:
    doc = results(smoke_out)
    assert doc["complete"] is True and doc["failed"] == []
    assert doc["package_version"] and "--preset smoke" in doc["command"]
    records = doc["records"]
    assert sorted(r["method"] for r in records) == sorted(ALL_METHODS.split(","))
    for record in records:
        for key, kind in REQUIRED.items():
            assert isinstance(record[key], kind), (record["method"], key, record[key])
        assert record["experiment"] == "training" and record["scenario"] == "3v1" and record["episodes"] == 2
        assert 0.0 <= record["success_rate"] <= 1.0
        assert 0.0 < record["completion_time_s"] <= 30.0
        assert math.isfinite(record["reward_per_step"])
        assert record["timesteps"] == (0 if METHODS[record["method"]].algo is None else 192)
    assert len(doc["summary"]) == 6
    assert {"reward_per_step_ci95_low", "reward_per_step_ci95_high", "n_seeds"} <= set(doc["summary"][0])
    header = (smoke_out / "records.csv").read_text().splitlines()[0].split(",")
    assert {"method", "scenario", "seed", "timesteps", "episodes", "success_rate", "reward_per_step"} <= set(header)


def test_smoke_markdown_table_lists_every_method(smoke_out: Path) -> None:
    md = (smoke_out / "results.md").read_text()
    assert "| method | scenario |" in md
    for method in ALL_METHODS.split(","):
        assert f"| {method} | 3v1 |" in md
    from importlib.metadata import version

    # The header names the versions that produced the numbers.
    assert f"stable-baselines3 {version('stable-baselines3')}" in md
    assert f"sb3-contrib {version('sb3-contrib')}" in md


def test_rerun_skips_finished_runs(smoke_out: Path, tmp_path: Path) -> None:
    out = copy_of(smoke_out, tmp_path)
    record = out / "records" / "dpomh" / "3v1_seed0__3v1_f0.json"
    model = out / "runs" / "dpomh" / "usv_hunt-3v1_0" / "model.zip"
    stamps = (record.stat().st_mtime_ns, model.stat().st_mtime_ns)
    assert main(smoke_args(out)) == 0
    stats = results(out)["stats"]
    assert stats == {"trained": 0, "train_skipped": 4, "evaluated": 0, "eval_skipped": 6, "failed": 0}
    assert (record.stat().st_mtime_ns, model.stat().st_mtime_ns) == stamps
    # A changed evaluation setting redoes the evaluations, not the trainings.
    assert main(smoke_args(out, "--episodes", "3")) == 0
    stats = results(out)["stats"]
    assert (stats["trained"], stats["evaluated"]) == (0, 6)
    assert all(r["episodes"] == 3 for r in results(out)["records"])


def test_guard_evaluates_the_same_models_into_their_own_files(smoke_out: Path, tmp_path: Path) -> None:
    out = copy_of(smoke_out, tmp_path)
    plain = (out / "results.md").read_text()
    # 1000 m: every friend repels at the 100 m start spacing, so a guarded episode must differ.
    assert main(smoke_args(out, "--guard", "1000", methods="dpomh,heuristic")) == 0
    doc = json.loads((out / "results_guard1000.json").read_text())
    assert doc["stats"]["trained"] == 0 and doc["stats"]["train_skipped"] == 1 and doc["failed"] == []
    guards = {r["method"]: r["guard"] for r in doc["records"]}
    assert guards == {"dpomh": 1000.0, "heuristic": None}  # scripted methods run unguarded
    for name in ("records_guard1000.csv", "summary_guard1000.csv", "results_guard1000.md"):
        assert (out / name).is_file(), name
    assert "Separation guard 1000 m" in (out / "results_guard1000.md").read_text()
    assert (out / "results.md").read_text() == plain  # the unguarded report is left as it was

    def episodes(method: str, train: str, suffix: str) -> list:
        path = out / "records" / method / f"{train}_seed0__3v1_f0{suffix}.json"
        return json.loads(path.read_text())["episodes"]

    assert episodes("dpomh", "3v1", "_guard1000") != episodes("dpomh", "3v1", "")
    assert episodes("heuristic", "scripted", "_guard1000") == episodes("heuristic", "scripted", "")
    # Rerunning reuses the guarded records; the unguarded ones are still valid for a plain rerun.
    assert main(smoke_args(out, "--guard", "1000", methods="dpomh,heuristic")) == 0
    assert json.loads((out / "results_guard1000.json").read_text())["stats"]["evaluated"] == 0
    assert main(smoke_args(out, methods="dpomh,heuristic")) == 0
    assert results(out)["stats"]["evaluated"] == 0


def test_sparse_guard_takes_over_for_usvs_that_see_few_friends(smoke_out: Path, tmp_path: Path) -> None:
    out = copy_of(smoke_out, tmp_path)
    # 3v1: a USV sees at most 2 friends, so with K = 3 the sparse guard (1000 m) is every USV's guard
    # and the episodes must be those of a plain 1000 m guard; the 1 m main guard never acts.
    assert main(smoke_args(out, "--guard", "1000", methods="dpomh")) == 0
    assert main(smoke_args(out, "--guard", "1", "--guard-sparse", "1000:0:3", methods="dpomh")) == 0
    doc = json.loads((out / "results_guard1_below3_guard1000.json").read_text())
    assert doc["failed"] == [] and doc["stats"]["train_skipped"] == 1
    assert [(r["guard"], r["guard_sparse"]) for r in doc["records"]] == [(1.0, [1000.0, 0.0, 3])]
    assert "fewer than 3 friends gets the guard of 1000 m" in (out / "results_guard1_below3_guard1000.md").read_text()

    def episodes(suffix: str) -> list:
        return json.loads((out / "records" / "dpomh" / f"3v1_seed0__3v1_f0{suffix}.json").read_text())["episodes"]

    assert episodes("_guard1_below3_guard1000") == episodes("_guard1000")
    assert episodes("_guard1_below3_guard1000") != episodes("")


def test_more_timesteps_continue_training_and_other_hyperparams_are_refused(smoke_out: Path, tmp_path: Path) -> None:
    out = copy_of(smoke_out, tmp_path)
    assert main(smoke_args(out, "--timesteps", "240", methods="dpomh,heuristic")) == 0
    doc = results(out)
    assert (doc["stats"]["trained"], doc["stats"]["eval_skipped"]) == (1, 1)  # heuristic's evaluation is reused
    assert [r["timesteps"] for r in doc["records"] if r["method"] == "dpomh"] == [240]
    # The continued run's training time includes the first invocation's, not only the last 48 timesteps'.
    marker = json.loads((out / "runs" / "dpomh" / "usv_hunt-3v1_0" / "compare_train.json").read_text())
    first = json.loads((smoke_out / "runs" / "dpomh" / "usv_hunt-3v1_0" / "compare_train.json").read_text())
    assert marker["earlier_train_time_s"] == pytest.approx(first["train_time_s"])
    assert marker["train_time_s"] > first["train_time_s"]
    # The run folder holds a run with other hyperparameters: reported, not silently reused or overwritten.
    assert main(smoke_args(out, "--hyperparams", "n_epochs=2", methods="dpomh")) == 1
    (failure,) = results(out)["failed"]
    assert failure["stage"] == "train" and "another --out" in failure["error"]


def test_a_run_made_with_another_default_teacher_is_not_reused(tmp_path: Path) -> None:
    """A finished run whose recorded teacher is not today's default is refused, not mixed in."""
    import yaml

    out = tmp_path / "out"
    args = smoke_args(out, "--hyperparams", "bc_coef=1.0", methods="dpomh")
    assert main(args) == 0
    config = out / "runs" / "dpomh" / "usv_hunt-3v1_0" / "config.yml"
    record = yaml.safe_load(config.read_text())
    assert record["teacher_params"]["join_weight"] == 0.0
    assert main(args) == 0 and results(out)["stats"]["train_skipped"] == 1  # the same teacher: reused
    record["teacher_params"]["join_weight"] = 150.0  # as a version with the old default recorded it
    config.write_text(yaml.safe_dump(record, sort_keys=False))
    assert main(args) == 1
    (failure,) = results(out)["failed"]
    assert failure["stage"] == "train" and "another teacher (join_weight: recorded 150.0, now 0.0" in failure["error"]
    assert "use another --out, with --hyperparams teacher_kwargs.join_weight=150" in failure["error"]


def test_failing_run_is_reported_and_the_others_go_on(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    def broken_train(*args, **kwargs):
        raise RuntimeError("simulated divergence")

    monkeypatch.setattr(compare, "train", broken_train)
    out = tmp_path / "out"
    assert main(smoke_args(out, methods="il,heuristic,random")) == 1
    doc = results(out)
    assert [(f["method"], f["stage"]) for f in doc["failed"]] == [("il", "train")]
    assert "simulated divergence" in doc["failed"][0]["error"]
    trace = Path(doc["failed"][0]["traceback"])
    assert trace.is_file() and "RuntimeError: simulated divergence" in trace.read_text()
    assert sorted(r["method"] for r in doc["records"]) == ["heuristic", "random"]
    assert "## Failed runs" in (out / "results.md").read_text()


def test_generalization_and_robustness_reuse_the_models(smoke_out: Path, tmp_path: Path) -> None:
    out = copy_of(smoke_out, tmp_path)
    args = smoke_args(out, "--experiment", "generalization,robustness", methods="dpomh,heuristic")
    assert main(args) == 0
    doc = results(out)
    assert doc["stats"]["trained"] == 0
    gen = [r for r in doc["summary"] if r["experiment"] == "generalization"]
    assert {(r["method"], r["scenario"]) for r in gen} == {
        (m, s) for m in ("dpomh", "heuristic") for s in ("3v1", "6v2")
    }
    assert all(r["train_scenario"] == "3v1" for r in gen if r["method"] == "dpomh")
    rob = [r for r in doc["records"] if r["experiment"] == "robustness"]
    assert sorted((r["method"], r["failures"]) for r in rob) == [
        ("dpomh", 0),
        ("dpomh", 1),
        ("heuristic", 0),
        ("heuristic", 1),
    ]
    for r in rob:
        assert "efficiency" in r and r["failure_interval"] == (10.0 if r["failures"] else None)
        if r["failures"] == 0 and r["reward_per_step"] > 0:
            assert r["efficiency"] == pytest.approx(1.0)
    # The training results of the first invocation stay in the same results file.
    assert "training" in doc["experiments"] and any(r["experiment"] == "training" for r in doc["records"])
    assert (out / "plots" / "generalization.png").is_file() and (out / "plots" / "robustness.png").is_file()


# ---------------------------------------------------------------------------------- settings
def test_presets_and_plans() -> None:
    assert set(PRESETS) == {"smoke", "quick", "warm", "mid", "paper"}
    warm = build_settings("warm", methods="dpomh,il,hist,minimap", out="unused")
    assert warm.seeds == (0, 1, 2) and warm.episodes >= 50
    for algo in warm.methods:  # every trained method gets the same warm start and BC term, validated
        hp = _target_hyperparams(warm, algo, "12v6")
        assert hp["pretrain"]["steps"] == 1000 and hp["pretrain"]["dagger_rounds"] == 1
        assert hp["bc_coef"] == 1.0 and hp["curriculum"] is None and hp["n_timesteps"] == warm.timesteps
    mid = build_settings("mid", methods="dpomh,hist", out="unused")  # the tuned recipe, smaller, with the memory
    assert mid.env_kwargs == {"evader_memory": True} and mid.episodes >= 100 and mid.seeds == (0, 1, 2)
    assert _target_hyperparams(mid, "hist", "12v6")["pretrain"]["dagger_rounds"] == 2
    # The command line's env_kwargs are merged over the preset's, not instead of them.
    both = build_settings("mid", out="unused", env_kwargs={"t_max": 300.0})
    assert both.world_kwargs() == {"evader_memory": True, "t_max": 300.0}
    off = build_settings("mid", out="unused", env_kwargs={"evader_memory": False})
    assert off.env_kwargs == {"evader_memory": False}
    assert build_settings("smoke", out="x").methods == tuple(ALL_METHODS.split(","))  # no ablation by default
    abl = build_settings("smoke", methods="dpomh,ablations", out="x")
    assert abl.methods == ("dpomh", "dpomh_nocmp", "dpomh_nocap", "dpomh_dropout", "dpomh_half", "dpomh_double")
    assert all(METHODS[m].algo == m for m in abl.methods)  # each is a registered training algo
    ext = build_settings("smoke", methods="dpomh,dpomh_relational", out="x")  # extensions: named explicitly
    assert ext.methods == ("dpomh", "dpomh_relational") and METHODS["dpomh_relational"].algo == "dpomh_relational"
    quick = build_settings("quick", out="unused")
    assert quick.scenarios == ("12v6",) and quick.episodes == 20 and quick.experiments == ("training",)
    paper = build_settings("paper", methods="dpomh", experiments="all", out="unused")
    assert paper.seeds == (0, 1, 2) and paper.scenarios[0] == "6v3" and paper.scenarios[-1] == "24v12"
    assert paper.experiments == EXPERIMENTS
    s = build_settings("smoke", methods="heuristic,dpomh", experiments="all", out="x", seeds="0,1", timesteps="2e3")
    assert s.timesteps == 2000
    jobs = plan_jobs(s, "robustness")
    assert [(j.method, j.seed, len(j.evals)) for j in jobs] == [("heuristic", 0, 2), ("dpomh", 0, 2), ("dpomh", 1, 2)]
    gen = plan_jobs(s, "generalization")
    assert {e.scenario for j in gen for e in j.evals} == {"3v1", "6v2"}


def test_dry_run_prints_the_plan(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    assert main(smoke_args(tmp_path / "out", "--dry-run", "--experiment", "all")) == 0
    text = capsys.readouterr().out
    assert "robustness: " in text and "dpomh" in text
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--methods", "dpomh,ppo"], "valid methods: dpomh, il, hist, minimap, heuristic, random"),
        (["--preset", "huge"], "valid presets: smoke, quick, warm, mid, paper"),
        (["--experiment", "speed"], "valid experiments: training, scaling, generalization, robustness or 'all'"),
        (["--scenarios", "12x6"], "scenarios: scenario '12x6' is not of the form 'NvM'"),
        (["--generalization-scenarios", "24v"], "generalization_scenarios:"),
        (["--seeds", "0,a"], "seeds: expected an integer >= 0"),
        (["--episodes", "0"], "episodes: expected an integer >= 1"),
        (["--t-max", "-5"], "t_max: expected a number > 0"),
        (["--experiment", "robustness", "--max-failures", "9"], "max_failures: 9 exceeds the 3 USVs"),
        (["--hyperparams", "n_stepz=3"], "n_stepz"),
        (["--guard", "-5"], "guard: expected a number > 0"),
        (["--guard", "100", "--guard-horizon", "-1"], "guard_horizon=-1.0 is out of range: allowed [0, inf)"),
        (["--guard-horizon", "5"], "guard_horizon: needs a guard (--guard R)"),
        (["--guard", "150", "--guard-sparse", "50:10"], "is not R:T:K"),
        (["--guard-sparse", "50:10:11"], "guard_sparse: needs a guard (--guard R)"),
        (["--guard", "150", "--guard-sparse", "50:10:0"], "min_friends=0 is out of range: allowed integers >= 1"),
        (["--guard", "150", "--guard-sparse=-1:10:11"], "guard_sparse separation"),
        (["--device", "foo"], "device: 'foo' is not a torch device"),
    ],
)
def test_bad_arguments_name_the_field(args: list[str], message: str, capsys: pytest.CaptureFixture) -> None:
    with pytest.raises(SystemExit) as exit_info:
        main(["--preset", "smoke", "--out", "unused", "--dry-run", *args])
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err


def test_build_settings_errors() -> None:
    with pytest.raises(ValueError, match="valid presets"):
        build_settings("medium")
    with pytest.raises(ValueError, match="unknown setting"):
        build_settings("smoke", out="x", timestep=5)


@pytest.mark.slow
def test_workers_run_trainings_in_parallel(tmp_path: Path) -> None:
    out = tmp_path / "out"
    assert main(smoke_args(out, "--workers", "2", methods="dpomh,il,heuristic")) == 0
    doc = results(out)
    assert doc["stats"]["trained"] == 2 and doc["failed"] == []
    assert sorted(r["method"] for r in doc["records"]) == ["dpomh", "heuristic", "il"]


@pytest.mark.slow
@pytest.mark.parametrize("how", ["terminal_ctrl_c", "sigint_to_main_only", "sigterm_with_sigint_ignored"])
def test_ctrl_c_with_workers_checkpoints_the_running_runs_only(tmp_path: Path, how: str) -> None:
    """Ctrl-C with --workers 2 and six queued runs: the two running runs are interrupted, no other
    run starts, and the command ends with status 130 (resume with the same --out). SIGTERM does the
    same, also in a process that ignores SIGINT (as `nohup ... &` from a script starts it)."""
    import os
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "out"
    root = Path(__file__).resolve().parents[1]
    args = ["--methods", "dpomh,il", "--seeds", "0,1,2", "--workers", "2", "--timesteps", "200000"]
    proc = subprocess.Popen(
        [sys.executable, str(root / "benchmarks" / "compare.py"), *smoke_args(out, *args, methods="dpomh,il")],
        cwd=root,
        start_new_session=True,  # its own process group, as a terminal would give it
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        # A terminal's Ctrl-C reaches a process whose SIGINT is the default; a test runner started in
        # the background (`nohup pytest &` from a script) ignores SIGINT, and children inherit that.
        preexec_fn=lambda: signal.signal(
            signal.SIGINT, signal.SIG_IGN if how.startswith("sigterm") else signal.SIG_DFL
        ),
    )
    try:
        deadline = time.monotonic() + 240
        while len(list((out / "runs").glob("*/*/tb"))) < 2:  # both runs are setting up PPO
            assert proc.poll() is None and time.monotonic() < deadline, "the runs did not start"
            time.sleep(0.5)
        time.sleep(10)  # into their first rollouts (smoke PPO runs ~100 steps/s; a run takes minutes)
        if how == "terminal_ctrl_c":
            os.killpg(proc.pid, signal.SIGINT)
        elif how == "sigint_to_main_only":
            proc.send_signal(signal.SIGINT)
        else:
            proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=120) == 130
    finally:
        try:  # the whole group: workers outlive a main process that died of the signal
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    runs = sorted(p.parent.name for p in (out / "runs").glob("*/*/config.yml"))
    assert len(runs) == 2, runs  # the four queued runs never started
    for run in (out / "runs").glob("*/*/"):
        assert not (run / "model.zip").exists()  # interrupted, not finished (train's checkpoint on Ctrl-C: test_train)


def test_guard_sparse_is_read_from_a_string_or_a_sequence() -> None:
    kw = {"methods": "dpomh", "out": "x", "guard": 150}
    assert build_settings("smoke", guard_sparse="50:10:11", **kw).guard_sparse == (50.0, 10.0, 11)
    assert build_settings("smoke", guard_sparse=[50, 10, 11], **kw).suffix == "_guard150_below11_guard50h10"
    for bad, message in (("50:10", "guard_sparse: '50:10' is not R:T:K"), (11, "guard_sparse=11 must be")):
        with pytest.raises(ValueError, match=message):
            build_settings("smoke", guard_sparse=bad, **kw)


def test_seed_gaps_pair_by_seed() -> None:
    from usvhunt_sb3.compare import GAP_METRICS, seed_gaps

    settings = build_settings("smoke", methods="dpomh,il,heuristic", seeds="0,1,2", out="x")

    def rec(method: str, seed: int, value: float) -> dict:
        train = None if method == "heuristic" else "3v1"  # scripted methods have no training scenario
        base = {"experiment": "training", "train_scenario": train, "scenario": "3v1", "failures": 0}
        return {**base, "method": method, "seed": seed, **{m: value for m in GAP_METRICS}}

    records = [rec("dpomh", s, v) for s, v in ((0, 1.0), (1, 2.0), (2, 4.0))]
    records += [rec("il", s, v) for s, v in ((0, 0.5), (1, 1.0), (2, 1.0))]  # il seed 1 matches dpomh seed 1
    records += [rec("heuristic", 0, 3.0)]
    gaps = {g["method"]: g for g in seed_gaps(settings, records)}
    assert set(gaps) == {"il", "heuristic"} and gaps["il"]["reference"] == "dpomh"
    # paired differences 0.5, 1.0, 3.0: mean 1.5, sample std 1.3229, t(2) = 4.303
    assert gaps["il"]["reward_per_step_gap"] == pytest.approx(1.5)
    assert gaps["il"]["reward_per_step_gap_ci95_half_width"] == pytest.approx(4.303 * 1.3229 / 3**0.5, rel=1e-3)
    assert gaps["heuristic"]["n_seeds"] == 3 and gaps["heuristic"]["success_rate_gap"] == pytest.approx(-2 / 3)
    one = seed_gaps(settings, [r for r in records if r["seed"] == 0])
    assert {g["method"]: g["n_seeds"] for g in one} == {"il": 1, "heuristic": 1}
    assert all(g["reward_per_step_gap_ci95_half_width"] is None for g in one)


def test_results_of_an_older_version_are_reused_when_only_new_defaults_differ() -> None:
    # A folder written before pretrain.bucket existed stores a pretrain section without it.
    current = compare._json_safe(
        compare.to_plain(compare.validate_hyperparams({"pretrain": {"steps": 10}, "n_steps": 16}, "usv_hunt-3v1"))
    )
    older = json.loads(json.dumps(current))
    del older["pretrain"]["bucket"]
    assert compare._same_hyperparams(older, current, "usv_hunt-3v1")
    changed = json.loads(json.dumps(older))
    changed["pretrain"]["steps"] = 11
    assert not compare._same_hyperparams(changed, current, "usv_hunt-3v1")
    assert not compare._same_hyperparams({"pretrain": {"stepz": 1}}, current, "usv_hunt-3v1")  # invalid: no match
    assert not compare._same_hyperparams(None, current, "usv_hunt-3v1")
    key = {"method": "dpomh", "train_scenario": "3v1", "episodes": 5, "hyperparams": current}
    assert compare._same_eval_key({**key, "hyperparams": older}, key)
    assert not compare._same_eval_key({**key, "hyperparams": older, "episodes": 6}, key)
    assert not compare._same_eval_key({**key, "hyperparams": changed}, key)
    scripted = {**key, "hyperparams": None}
    assert compare._same_eval_key(dict(scripted), scripted) and not compare._same_eval_key(key, scripted)


def test_a_rerun_reports_the_records_of_an_older_version_it_reuses(smoke_out: Path, tmp_path: Path) -> None:
    # A folder written before teacher_kwargs existed: its stored keys lack it (today's default is {}).
    out = copy_of(smoke_out, tmp_path)
    for path in [*(out / "records").rglob("*.json"), *(out / "runs").rglob("compare_train.json")]:
        data = json.loads(path.read_text())
        hp = (data["key"] if "key" in data else data)["hyperparams"]
        if hp is not None:
            del hp["teacher_kwargs"]
        path.write_text(json.dumps(data))
    assert main(smoke_args(out)) == 0
    doc = results(out)
    assert doc["stats"] == {"trained": 0, "train_skipped": 4, "evaluated": 0, "eval_skipped": 6, "failed": 0}
    # Skipped as matching, so reported: before, they were neither redone nor in the tables.
    assert sorted(r["method"] for r in doc["records"]) == sorted(ALL_METHODS.split(","))
    assert len(doc["summary"]) == 6


def test_train_time_adds_up_over_an_interrupted_session(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from stable_baselines3.common.callbacks import BaseCallback

    class Interrupt(BaseCallback):
        def _on_step(self) -> bool:
            if self.num_timesteps >= 100:
                raise KeyboardInterrupt
            return True

    real_train = compare.train
    settings = build_settings("smoke", methods="dpomh", out=tmp_path / "out", experiments="training")
    run_dir = tmp_path / "out" / "runs" / "dpomh" / "usv_hunt-3v1_0"
    monkeypatch.setattr(compare, "train", lambda **kw: real_train(callback=Interrupt(), **kw))
    with pytest.raises(KeyboardInterrupt):
        compare.run_comparison(settings)
    spent = json.loads((run_dir / "compare_train_spent.json").read_text())["train_time_s"]
    assert spent > 0.0 and not (run_dir / "compare_train.json").exists()
    monkeypatch.setattr(compare, "train", real_train)
    compare.run_comparison(settings)
    info = json.loads((run_dir / "compare_train.json").read_text())
    assert info["earlier_train_time_s"] == spent and info["train_time_s"] > spent  # both sessions count
    assert not (run_dir / "compare_train_spent.json").exists()


def test_env_kwargs_that_other_settings_own_are_refused() -> None:
    for key, value, owner in (
        ("n_evaders", 2, "the scenarios"),
        ("max_failures", 2, "--max-failures"),  # it would also reach the 0-failure evaluations
        ("failure_interval", 5.0, "--failure-interval"),
        ("failures_uniform", True, "--max-failures"),  # a drawn cap would mislabel the robustness tables
        ("t_max", 50.0, "--t-max"),  # the smoke preset sets t_max
    ):
        with pytest.raises(ValueError, match=f"env_kwargs {key}: set it with {owner}"):
            build_settings("smoke", out="unused", env_kwargs={key: value})
    assert build_settings("mid", out="unused", env_kwargs={"t_max": 300.0}).world_kwargs()["t_max"] == 300.0


def test_markdown_states_the_worlds_t_max() -> None:
    from usvhunt_sb3.compare import render_markdown

    def header(settings) -> str:
        return render_markdown(settings, [], [], {"versions": {}})

    assert "t_max 200 s" in header(build_settings("quick", out="unused", env_kwargs={"t_max": 200.0}))
    assert "t_max 30 s" in header(build_settings("smoke", out="unused"))
    assert "t_max 400 s" in header(build_settings("quick", out="unused"))


@pytest.mark.parametrize(
    ("methods", "hyperparams", "message"),
    [
        # what only the constructors check, caught before the first method trains
        ("dpomh,hist", {"policy_kwargs": {"lstm_hidden_size": 0}}, "dpomh on 3v1: .*lstm_hidden_size must be"),
        ("dpomh,hist", {"policy_kwargs": {"features_extractor_kwargs": {"dropout": 0.1}}}, "hist on 3v1: .*'dropout'"),
        # an override for every method that would turn il into dpomh
        ("dpomh,il", {"policy_kwargs": {"centralised_critic": True}}, "il on 3v1: .*il is defined by"),
    ],
)
def test_settings_that_would_fail_or_change_a_method_fail_before_training(methods, hyperparams, message) -> None:
    with pytest.raises(ValueError, match=message):
        build_settings("smoke", methods=methods, out="unused", hyperparams=hyperparams)


def test_a_failure_interval_of_part_steps_fails_before_training() -> None:
    with pytest.raises(ValueError, match=r"robustness worlds \(3v1\): failure_interval=2.5 must be a whole number"):
        build_settings("smoke", methods="heuristic", out="unused", experiments="robustness", failure_interval=2.5)


def test_efficiency_divides_by_the_no_failure_value_of_the_same_seeds():
    from usvhunt_sb3.compare import _fill_efficiency

    def row(failures: int, reward: float, **seed) -> dict:
        base = {"experiment": "robustness", "method": "dpomh", "train_scenario": "12v6", "scenario": "12v6"}
        return {**base, "failures": failures, "reward_per_step": reward, **seed}

    # every seed keeps 90 % of its reward; only seed 0 has its failure run
    per_seed = [row(0, 0.30, seed=0), row(0, 0.10, seed=1), row(0, 0.10, seed=2), row(3, 0.27, seed=0)]
    _fill_efficiency(per_seed)
    assert per_seed[3]["efficiency"] == pytest.approx(0.9)
    summary = [row(0, 0.5 / 3, seeds=[0, 1, 2]), row(3, 0.27, seeds=[0])]
    _fill_efficiency(summary)
    assert summary[1]["efficiency"] is None  # not 0.27 / 0.167 = 1.62: other seeds
    same = [row(0, 0.2, seeds=[0, 1]), row(3, 0.18, seeds=[0, 1])]
    _fill_efficiency(same)
    assert same[1]["efficiency"] == pytest.approx(0.9)
