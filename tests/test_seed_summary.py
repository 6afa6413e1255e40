"""benchmarks/seed_summary.py: mean +- CI over training seeds from heuristic_oracle JSON files."""

from __future__ import annotations

import json
import math
import pathlib
import runpy

import pytest

SCRIPT = pathlib.Path(__file__).resolve().parents[1] / "benchmarks" / "seed_summary.py"
MOD = runpy.run_path(str(SCRIPT), run_name="bench_seed_summary")


def _rec(method: str, success: float, base: int, episodes: int = 100, scenario: str = "12v6", failures: int = 0):
    return {
        "method": method,
        "scenario": scenario,
        "failures": failures,
        "episodes": episodes,
        "eval_seeds": [base, base + episodes - 1],
        "success_rate": success,
    }


def test_seeds_are_averaged_over_their_blocks_then_summarised():
    records = [
        _rec("s0", 0.40, 10000),
        _rec("s0", 0.50, 30000),
        _rec("s0", 0.50, 30000),  # the same block in a second file counts once
        _rec("s1", 0.30, 10000),
        _rec("s2", 0.60, 10000, episodes=50),
        _rec("heuristic", 0.80, 10000),
        _rec("s0", 0.10, 10000, failures=6),
    ]
    rows = MOD["summarise_seeds"](records, ["success_rate"], exclude=["heuristic"])
    nominal, failing = rows
    assert (nominal["failures"], failing["failures"]) == (0, 6)
    assert nominal["policies"] == ["s0", "s1", "s2"] and nominal["episodes"] == [200, 100, 50]
    stats = nominal["success_rate"]
    assert stats["per_seed"] == pytest.approx([0.45, 0.30, 0.60])
    assert stats["mean"] == pytest.approx(0.45)
    assert stats["ci95_half_width"] == pytest.approx(4.303 * 0.15 / math.sqrt(3), rel=1e-3)
    assert failing["success_rate"]["n"] == 1 and math.isnan(failing["success_rate"]["ci95_half_width"])
    table = MOD["markdown"](rows, ["success_rate"])
    assert "0.45 +- 0.37 (0.45 / 0.30 / 0.60)" in table and "n/a" in table
    with pytest.raises(ValueError, match="no metric 'collisions'"):
        MOD["summarise_seeds"](records, ["collisions"])
    with pytest.raises(ValueError, match="no policy left"):
        MOD["summarise_seeds"](records[-2:-1], ["success_rate"], exclude=["heuristic"])


def test_command_line_reads_files_and_refuses_bad_ones(tmp_path, capsys):
    good = tmp_path / "a.json"
    good.write_text(json.dumps({"records": [_rec("s0", 0.4, 10000), _rec("s1", 0.6, 10000)]}))
    out = tmp_path / "rows.json"
    rows = MOD["main"]([str(good), "--metrics", "success_rate", "--out", str(out)])
    assert rows[0]["success_rate"]["mean"] == pytest.approx(0.5)
    assert json.loads(out.read_text())["rows"][0]["policies"] == ["s0", "s1"]
    assert "| 12v6 | 0 | 2 | 100 |" in capsys.readouterr().out
    bad = tmp_path / "b.json"
    bad.write_text("{not json")
    for argv in ([str(bad)], [str(tmp_path / "missing.json")]):
        with pytest.raises(SystemExit):
            MOD["main"](argv)


def _full(method: str, success: float, time: float, base: int, episodes: int = 100) -> dict:
    return {**_rec(method, success, base, episodes), "completion_time_s": time}


def test_gaps_are_paired_by_seed_on_common_blocks_only():
    records = [
        _full("a0", 0.90, 250.0, 10000),
        _full("a0", 0.70, 270.0, 20000),  # b0 did not play 20000+: not in a0's gap
        _full("b0", 0.80, 260.0, 10000),
        _full("a1", 0.85, 255.0, 10000),
        _full("b1", 0.95, 245.0, 10000),
        _full("a2", 0.60, 300.0, 10000),
        _full("b2", 0.50, 320.0, 10000),
    ]
    pairs = [("a0", "b0"), ("a1", "b1"), ("a2", "b2")]
    (row,) = MOD["seed_gaps"](records, pairs, ["success_rate", "completion_time_s"])
    assert row["episodes"] == [100, 100, 100]
    assert row["success_rate"]["per_seed"] == pytest.approx([0.10, -0.10, 0.10])
    assert row["success_rate"]["mean"] == pytest.approx(0.10 / 3)
    assert row["completion_time_s"]["per_seed"] == pytest.approx([-10.0, 10.0, -20.0])
    sd = float(__import__("numpy").std([-10.0, 10.0, -20.0], ddof=1))
    assert row["completion_time_s"]["ci95_half_width"] == pytest.approx(4.303 * sd / math.sqrt(3), rel=1e-3)
    with pytest.raises(ValueError, match="no record of policy 'c0'"):
        MOD["seed_gaps"](records, [("a0", "c0")], ["success_rate"])
    with pytest.raises(ValueError, match="no scenario where every pair"):
        MOD["seed_gaps"]([_full("a0", 0.9, 250.0, 20000), _full("b0", 0.8, 260.0, 10000)], [("a0", "b0")])


def test_command_line_gap(tmp_path, capsys):
    f = tmp_path / "a.json"
    f.write_text(json.dumps({"records": [_full("a0", 0.9, 250.0, 10000), _full("b0", 0.7, 280.0, 10000)]}))
    out = tmp_path / "rows.json"
    MOD["main"]([str(f), "--metrics", "success_rate,completion_time_s", "--gap", "a0=b0", "--out", str(out)])
    text = capsys.readouterr().out
    assert "paired by training seed" in text and "0.20 +- n/a (0.20)" in text and "-30.00 +- n/a" in text
    assert json.loads(out.read_text())["gaps"][0]["success_rate"]["per_seed"] == pytest.approx([0.2])
    # each side of the gap gets its own table, not one row pooling both recipes
    assert "reference side of --gap (1 policies)" in text and "other side of --gap (1 policies)" in text
    assert "0.90 +- n/a (0.90)" in text and "0.70 +- n/a (0.70)" in text
    saved = json.loads(out.read_text())
    assert saved["reference_rows"][0]["policies"] == ["a0"] and saved["other_rows"][0]["policies"] == ["b0"]
    assert saved["rows"][0]["policies"] == ["a0", "b0"]  # the pooled rows stay in the JSON
    for bad in ("a0", "a0=", "a0=zz"):
        with pytest.raises(SystemExit):
            MOD["main"]([str(f), "--gap", bad])
    capsys.readouterr()
    with pytest.raises(SystemExit):
        MOD["main"]([str(f), "--metrics", "success_rate", "--gap", "a0=zz"])
    assert "no record of policy 'zz'" in capsys.readouterr().err


def test_command_line_gap_sides_count_each_recipe_s_seeds(tmp_path, capsys):
    f = tmp_path / "a.json"
    recs = [_full("a0", 0.9, 250.0, 10000), _full("b0", 0.7, 280.0, 10000)]
    recs += [_full("a1", 0.8, 260.0, 10000), _full("b1", 0.6, 290.0, 10000)]
    f.write_text(json.dumps({"records": recs}))
    MOD["main"]([str(f), "--metrics", "success_rate", "--gap", "a0=b0", "--gap", "a1=b1"])
    lines = capsys.readouterr().out.splitlines()
    ref = lines[lines.index("reference side of --gap (2 policies):") + 4]
    other = lines[lines.index("other side of --gap (2 policies):") + 4]
    assert "| 12v6 | 0 | 2 | 100 | 0.85 +- " in ref and "(0.90 / 0.80)" in ref
    assert "| 12v6 | 0 | 2 | 100 | 0.65 +- " in other and "(0.70 / 0.60)" in other
    assert not any("| 4 |" in line for line in lines)  # no row pools the four policies


def test_gap_projects_the_seeds_that_would_resolve_it(tmp_path, capsys):
    # gaps +0.10 / +0.20 / +0.30 in success: mean 0.2, sd 0.1; t(2) * 0.1 / sqrt(3) = 0.248 > 0.2,
    # t(3) * 0.1 / sqrt(4) = 0.159 < 0.2: four pairs would resolve it if mean and spread held
    recs = []
    for k, gap in enumerate((0.10, 0.20, 0.30)):
        ref = {**_full(f"a{k}", 0.6 + gap, 250.0, 10000), "collisions_per_episode": 0.1}
        recs += [ref, {**_full(f"b{k}", 0.6, 250.0 + 10 * k, 10000), "collisions_per_episode": 0.1}]
    f = tmp_path / "a.json"
    f.write_text(json.dumps({"records": recs}))
    out = tmp_path / "rows.json"
    gaps = " ".join(f"--gap a{k}=b{k}" for k in range(3)).split()
    MOD["main"](
        [str(f), "--metrics", "success_rate,completion_time_s,collisions_per_episode", *gaps, "--out", str(out)]
    )
    text = capsys.readouterr().out
    assert "(3 pairs now): success_rate 4, completion_time_s" in text
    assert "collisions_per_episode never (zero mean)" in text
    saved = json.loads(out.read_text())["gaps"][0]
    assert saved["success_rate"]["seeds_to_resolve"] == 4
    # completion gaps 0 / -10 / -20 s: mean -10, sd 10: t(5) 2.571 * 10 / sqrt(6) = 10.5, t(6) ... / sqrt(7) = 9.25
    assert saved["completion_time_s"]["seeds_to_resolve"] == 7


def _episodes(method: str, base: int, times: list[float]) -> dict:
    eps = [{"seed": base + k, "is_success": 1.0, "completion_time_s": t} for k, t in enumerate(times)]
    return {**_full(method, 1.0, sum(times) / len(times), base, len(times)), "episode_records": eps}


def test_pool_pairs_every_pair_s_episodes_into_one_interval(tmp_path, capsys):
    # two pairs of two episodes: per-episode gaps -10, -20 (pair 0) and +0, -10 (pair 1): pooled mean -10
    recs = [_episodes("a0", 10000, [240.0, 230.0]), _episodes("b0", 10000, [250.0, 250.0])]
    recs += [_episodes("a1", 10000, [250.0, 240.0]), _episodes("b1", 10000, [250.0, 250.0])]
    rows = MOD["pooled_gaps"](recs, [("a0", "b0"), ("a1", "b1")], ["completion_time_s", "success_rate"])
    assert rows[0]["episodes"] == 4
    assert rows[0]["completion_time_s"]["mean"] == pytest.approx(-10.0)
    assert rows[0]["completion_time_s"]["std"] == pytest.approx(math.sqrt(200 / 3))
    assert rows[0]["success_rate"]["mean"] == 0.0  # success_rate reads the episodes' is_success
    gaps = MOD["seed_gaps"](recs, [("a0", "b0"), ("a1", "b1")], ["completion_time_s", "success_rate"])
    assert MOD["pooled_gaps"](recs, [("a0", "b0"), ("a1", "b1")], ["completion_time_s", "success_rate"], gaps) == rows
    f = tmp_path / "a.json"
    f.write_text(json.dumps({"records": recs}))
    args = [str(f), "--metrics", "completion_time_s", "--gap", "a0=b0", "--gap", "a1=b1"]
    out = tmp_path / "rows.json"
    MOD["main"]([*args, "--pool", "--out", str(out)])
    assert "(4 episodes): completion_time_s -10.00 [" in capsys.readouterr().out
    assert json.loads(out.read_text())["pooled_gaps"][0]["episodes"] == 4
    with pytest.raises(SystemExit):  # --pool without --gap
        MOD["main"]([str(f), "--pool"])
    assert "--pool needs --gap" in capsys.readouterr().err
    bare = [{k: v for k, v in r.items() if k != "episode_records"} for r in recs]
    f.write_text(json.dumps({"records": bare}))
    with pytest.raises(SystemExit):
        MOD["main"]([*args, "--pool"])
    assert "has no episode_records" in capsys.readouterr().err
    shifted = recs[:1] + [_episodes("b0", 10000, [250.0, 250.0])]
    shifted[1]["episode_records"][1]["seed"] = 20000  # not the same episodes
    with pytest.raises(ValueError, match="different episodes"):
        MOD["pooled_gaps"](shifted, [("a0", "b0")], ["completion_time_s"])


def test_overlapping_blocks_of_one_policy_are_refused():
    recs = [_full("a0", 1.0, 200.0, 10000, 100), _full("a0", 0.5, 300.0, 10000, 50)]
    with pytest.raises(ValueError, match=r"overlapping blocks of seeds, 10000..10049 \(50 episodes\) and 10000..10099"):
        MOD["summarise_seeds"](recs, ["success_rate"])
    assert MOD["summarise_seeds"]([recs[0], _full("a0", 0.5, 300.0, 10100, 50)], ["success_rate"])  # disjoint


def test_a_pair_given_twice_is_refused():
    records = [_full("a", 0.5, 100.0, 10000), _full("b", 0.4, 110.0, 10000)]
    with pytest.raises(ValueError, match=r"--gap pairs given more than once: \['a=b'\]"):
        MOD["seed_gaps"](records, [("a", "b"), ("a", "b")], ("success_rate",))


def test_blocks_without_eval_seeds_are_told_apart_by_their_episodes():
    def old(method: str, success: float, base: int) -> dict:
        rec = {**_rec(method, success, base), "episode_records": [{"seed": base + k} for k in range(100)]}
        del rec["eval_seeds"]
        return rec

    rows = MOD["summarise_seeds"]([old("s0", 0.2, 10000), old("s0", 0.6, 20000)], ("success_rate",))
    assert rows[0]["episodes"] == [200] and rows[0]["success_rate"]["mean"] == pytest.approx(0.4)
    nameless = _rec("s0", 0.2, 10000)
    del nameless["eval_seeds"]
    with pytest.raises(ValueError, match="names no evaluation seeds"):
        MOD["summarise_seeds"]([nameless], ("success_rate",))


def test_variants_of_an_excluded_policy_are_excluded():
    records = [_rec(name, 0.9, 10000) for name in ("heuristic:group_radius=2.5", "heuristic+guard150", "s0")]
    records.append(_rec("heuristics_student", 0.5, 10000))  # another name that starts alike is kept
    rows = MOD["summarise_seeds"](records, ("success_rate",), exclude=("heuristic", "random"))
    assert rows[0]["policies"] == ["s0", "heuristics_student"]


def test_an_exclude_that_matches_no_policy_is_refused(tmp_path, capsys):
    # --exclude replaces the default: a typo would count heuristic and random as two training seeds.
    f = tmp_path / "r.json"
    records = [_rec("heuristic", 0.9, 10000), _rec("s0", 0.4, 10000), _rec("s1", 0.6, 10000)]
    f.write_text(json.dumps({"records": records}))
    with pytest.raises(SystemExit):
        MOD["main"]([str(f), "--metrics", "success_rate", "--exclude", "heuristc"])
    assert "--exclude heuristc matches no policy in the files" in capsys.readouterr().err
    rows = MOD["main"]([str(f), "--metrics", "success_rate", "--exclude", "heuristic"])
    assert rows[0]["policies"] == ["s0", "s1"]
