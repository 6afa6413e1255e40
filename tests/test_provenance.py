"""Results JSON: written with the run's provenance, read back by the summary scripts."""

from __future__ import annotations

import pytest

from usvhunt_sb3.provenance import read_records, write_results


def test_records_round_trip_in_file_order_with_provenance(tmp_path):
    a = write_results(tmp_path / "sub" / "a.json", records=[{"method": "x"}])
    b = write_results(tmp_path / "b.json", records=[{"method": "y"}, {"method": "z"}])
    assert [r["method"] for r in read_records([a, str(b)])] == ["x", "y", "z"]
    assert "git_commit" in a.read_text() and "versions" in a.read_text()


def test_unreadable_files_are_named(tmp_path):
    with pytest.raises(FileNotFoundError, match="missing.json'. no such file"):
        read_records([tmp_path / "missing.json"])
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(ValueError, match="bad.json'. not a results JSON"):
        read_records([bad])
    rows = write_results(tmp_path / "rows.json", rows=[])  # a summary file, not an evaluation
    with pytest.raises(ValueError, match="rows.json'. not a results JSON with 'records'"):
        read_records([rows])


def _run_git(cwd, *args):
    import subprocess

    subprocess.run(
        ["git", "-c", "user.name=t", "-c", "user.email=t@t", *args], cwd=cwd, check=True, capture_output=True
    )


def _commit_seen_by(package_parent) -> str:
    import os
    import subprocess
    import sys

    code = "from usvhunt_sb3.provenance import git_commit; print(git_commit())"
    env = {**os.environ, "PYTHONPATH": str(package_parent)}
    # cwd: `python -c` puts it first on sys.path, before PYTHONPATH
    run = subprocess.run(
        [sys.executable, "-c", code], env=env, cwd=package_parent, capture_output=True, text=True, check=True
    )
    return run.stdout.strip()


def test_the_commit_is_that_of_the_tree_the_package_came_from(tmp_path):
    import shutil
    from pathlib import Path

    import usvhunt_sb3

    package = Path(usvhunt_sb3.__file__).parent
    ignore = shutil.ignore_patterns("__pycache__", "*.zip")
    # A copy inside another repository: that repository's commit is not the package's.
    outer = tmp_path / "outer"
    (outer / "sub").mkdir(parents=True)
    _run_git(outer, "init", "-q")
    (outer / "README").write_text("x")
    _run_git(outer, "add", "README")
    _run_git(outer, "commit", "-qm", "x")
    shutil.copytree(package, outer / "sub" / "usvhunt_sb3", ignore=ignore)
    assert _commit_seen_by(outer / "sub") == "None"
    # Its own checkout: the commit, then -dirty with a new (untracked) script beside the package.
    tree = tmp_path / "tree"
    shutil.copytree(package, tree / "usvhunt_sb3", ignore=ignore)
    (tree / "benchmarks").mkdir()
    _run_git(tree, "init", "-q")
    _run_git(tree, "add", ".")
    _run_git(tree, "commit", "-qm", "x")
    clean = _commit_seen_by(tree)
    assert len(clean) == 40 and not clean.endswith("-dirty")
    (tree / "benchmarks" / "new.py").write_text("")
    assert _commit_seen_by(tree) == clean + "-dirty"


def test_tensorboard_files_are_ordered_by_the_time_in_their_names(tmp_path):
    import os

    from torch.utils.tensorboard import SummaryWriter

    from usvhunt_sb3.plots import read_tensorboard

    for session, (start, value) in enumerate(((1000, 0.9), (2000, 0.3))):
        folder = tmp_path / f"s{session}"
        writer = SummaryWriter(str(folder))
        writer.add_scalar("hunt/fleet_reward", value, 3)  # a step the resumed session logged again
        writer.close()
        (path,) = folder.glob("events.out.tfevents.*")
        parts = path.name.split(".")
        parts[3] = str(start)
        renamed = path.with_name(".".join(parts))
        path.rename(renamed)
        os.utime(renamed, (3000 - start, 3000 - start))  # a copy reversed the modification times
    assert read_tensorboard(tmp_path, ["hunt/fleet_reward"]) == {"hunt/fleet_reward": [(3, pytest.approx(0.3))]}
