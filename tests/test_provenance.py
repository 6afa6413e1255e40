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
