"""benchmarks/paired_diff.py: paired differences across separate heuristic_oracle runs."""

from __future__ import annotations

import json
import pathlib
import runpy

import pytest

SCRIPT = pathlib.Path(__file__).resolve().parents[1] / "benchmarks" / "paired_diff.py"
MOD = runpy.run_path(str(SCRIPT), run_name="bench_paired_diff")


def _rec(method: str, wins: list[bool], base: int = 20000, failures: int = 0, scenario: str = "12v6"):
    episodes = [
        {
            "seed": base + k,
            "is_success": w,
            "completion_time_s": 200.0 if w else 400.0,
            "collisions": k % 2,
            "reward_per_step": 0.01 if w else 0.0,
        }
        for k, w in enumerate(wins)
    ]
    return {"method": method, "scenario": scenario, "failures": failures, "episode_records": episodes}


def test_policies_are_paired_per_block_of_seeds():
    records = [
        _rec("pretrained", [True, False, False, True]),
        _rec("logs/new/model.zip", [True, True, False, True]),
        _rec("logs/new/model.zip", [True, True, True, True], base=30000),  # no baseline on these seeds
        _rec("pretrained", [False, False, False, False], failures=6),
        _rec("logs/new/model.zip", [True, False, True, False], failures=6),
    ]
    rows = MOD["paired_rows"](records, "pretrained")
    assert [(r["failures"], r["eval_seeds"]) for r in rows] == [(0, [20000, 20003]), (6, [20000, 20003])]
    nominal, failing = rows
    assert nominal["method"] == "logs/new/model.zip" and nominal["episodes"] == 4
    assert nominal["is_success"]["mean"] == pytest.approx(0.25)
    assert nominal["completion_time_s"]["mean"] == pytest.approx(-50.0)
    assert nominal["collisions"]["mean"] == 0.0
    assert nominal["reward_per_step"]["mean"] == pytest.approx(0.0025)
    assert failing["is_success"]["mean"] == pytest.approx(0.5)
    # a unique substring names the baseline too; then the shipped policy is "the other"
    assert MOD["paired_rows"](records, "new/model")[0]["method"] == "pretrained"


def test_pool_adds_one_row_per_scenario_over_its_blocks(tmp_path, capsys):
    records = [
        _rec("pretrained", [True, False]),
        _rec("new", [True, True]),
        _rec("pretrained", [False, False], base=30000),
        _rec("new", [True, False], base=30000),
        _rec("pretrained", [True], failures=6),  # one block only: no pooled row
        _rec("new", [False], failures=6),
    ]
    assert len(MOD["paired_rows"](records, "pretrained")) == 3
    rows = MOD["paired_rows"](records, "pretrained", pool=True)
    assert len(rows) == 4
    pooled = rows[-1]
    assert (pooled["failures"], pooled["blocks"], pooled["episodes"], pooled["eval_seeds"]) == (0, 2, 4, [])
    assert pooled["is_success"]["mean"] == pytest.approx(0.5)  # +1 and +1 over four pairs
    assert pooled["completion_time_s"]["mean"] == pytest.approx(-100.0)
    path = tmp_path / "r.json"
    path.write_text(json.dumps({"records": records}))
    MOD["main"]([str(path), "--baseline", "pretrained", "--pool"])
    assert "12v6 failures 0 seeds of 2 blocks pooled (4 episodes)" in capsys.readouterr().out
    # the same policy under two paths: --alias makes its blocks one policy's
    records[3]["method"] = "copy/of/new"
    path.write_text(json.dumps({"records": records}))
    rows = MOD["main"]([str(path), "--baseline", "pretrained", "--pool"])
    assert not any(r.get("blocks") for r in rows)  # new and its copy each on one block: nothing to pool
    rows = MOD["main"]([str(path), "--baseline", "pretrained", "--pool", "--alias", "copy/of/new=new"])
    assert rows[-1]["blocks"] == 2 and rows[-1]["method"] == "new"
    with pytest.raises(SystemExit):
        MOD["main"]([str(path), "--baseline", "pretrained", "--alias", "nonsense"])
    assert "expected OLD=NEW" in capsys.readouterr().err


def test_bad_inputs_fail_by_name(tmp_path, capsys):
    records = [_rec("pretrained", [True]), _rec("a/model.zip", [False]), _rec("b/model.zip", [True])]
    with pytest.raises(ValueError, match="matches 2 of the policies"):
        MOD["paired_rows"](records, "model.zip")
    with pytest.raises(ValueError, match="matches 0"):
        MOD["paired_rows"](records, "heuristic")
    with pytest.raises(ValueError, match="no other policy was evaluated on the same seeds"):
        MOD["paired_rows"]([_rec("pretrained", [True]), _rec("a", [True], base=1)], "pretrained")
    old = {"method": "pretrained", "scenario": "12v6", "success_rate": 0.5}
    with pytest.raises(ValueError, match="no episode_records"):
        MOD["paired_rows"]([old], "pretrained")
    good = tmp_path / "a.json"
    good.write_text(json.dumps({"records": records}))
    out = tmp_path / "rows.json"
    rows = MOD["main"]([str(good), "--baseline", "pretrained", "--out", str(out)])
    assert len(rows) == 2 and len(json.loads(out.read_text())["rows"]) == 2
    printed = capsys.readouterr().out
    assert "a/model.zip minus pretrained" in printed
    assert "reward / step   -0.0100" in printed  # 4 decimals: the per-step reward is small
    with pytest.raises(SystemExit):
        MOD["main"]([str(tmp_path / "missing.json"), "--baseline", "pretrained"])
    assert "no such file" in capsys.readouterr().err


def test_rates_pool_each_policys_own_blocks_with_the_wilson_interval(tmp_path, capsys):
    from usvhunt_sb3.evaluation import proportion_interval

    records = [
        _rec("rule", [True, False, True, True], failures=6),
        _rec("rule", [False, False, True, False], base=30000, failures=6),
        _rec("rule", [False, False, True, False], base=30000, failures=6),  # the same block again: counted once
        _rec("rule", [True, True], base=40000),  # whole fleets: a group of its own
        _rec("other", [True, True, True, True], failures=6),
    ]
    rates = MOD["pooled_rates"](records)
    assert [(r["failures"], r["method"], r["blocks"], r["episodes"]) for r in rates] == [
        (0, "rule", 1, 2),
        (6, "other", 1, 4),
        (6, "rule", 2, 8),
    ]
    rule = rates[-1]
    assert rule["is_success"] == proportion_interval([1, 0, 1, 1, 0, 0, 1, 0])
    assert rule["is_success"]["ci95_low"] < 0.5 < rule["is_success"]["ci95_high"]
    assert rule["completion_time_s"] == pytest.approx((4 * 200.0 + 4 * 400.0) / 8)
    path = tmp_path / "r.json"
    path.write_text(json.dumps({"records": records}))
    rows = MOD["main"]([str(path), "--rates"])  # no baseline needed
    assert rows == rates
    printed = capsys.readouterr().out
    assert "12v6 failures 6: rule: success 0.500 [" in printed and "over 8 episodes of 2 blocks" in printed
    rows = MOD["main"]([str(path), "--rates", "--baseline", "rule"])  # both: the rates first
    assert rows[: len(rates)] == rates and rows[-1]["method"] == "other"
    with pytest.raises(SystemExit):
        MOD["main"]([str(path)])
    assert "give --baseline (paired differences) or --rates" in capsys.readouterr().err
    with pytest.raises(ValueError, match="no episode_records"):
        MOD["pooled_rates"]([{"method": "rule", "scenario": "12v6"}])


def test_overlapping_blocks_of_one_policy_are_refused():
    # 50 and 100 episodes from one --seed-base: the first 50 would count twice
    short, long = _rec("a", [True] * 2), _rec("a", [True, False, False, False])
    base = _rec("b", [True, False, False, False])
    for fn, args in ((MOD["pooled_rates"], ()), (MOD["paired_rows"], ("b",))):
        with pytest.raises(ValueError, match=r"'a' \(12v6, failures 0\) has two overlapping blocks of seeds"):
            fn([short, long, base], *args)
    same = MOD["pooled_rates"]([long, dict(long), base])  # the same block read twice counts once
    assert [r["episodes"] for r in same] == [4, 4]
    # disjoint blocks and other failure counts are fine
    assert MOD["pooled_rates"]([long, _rec("a", [True] * 4, base=30000), _rec("a", [True], failures=6)])
