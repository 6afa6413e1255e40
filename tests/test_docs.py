"""docs/results.md: its list of sections stays in step with its numbered headings."""

from __future__ import annotations

import pathlib
import re

RESULTS = pathlib.Path(__file__).resolve().parents[1] / "docs" / "results.md"


def _github_anchor(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation but ``-`` and ``_`` dropped, spaces to ``-``."""
    return re.sub(r"[^\w\- ]", "", heading.lower()).replace(" ", "-")


def test_results_list_of_sections_matches_the_numbered_headings():
    text = RESULTS.read_text(encoding="utf-8")
    headings = [f"{n}. {title}" for n, title in re.findall(r"^## (\d+)\. (.+)$", text, flags=re.M)]
    listed = re.findall(r"^- \[(\d+\. .+)\]\(#([^)]+)\)$", text, flags=re.M)
    assert len(headings) > 40
    assert [title for title, _ in listed] == headings, "docs/results.md: update the **Sections** list"
    assert [anchor for _, anchor in listed] == [_github_anchor(h) for h in headings]
    numbers = [int(h.split(".")[0]) for h in headings]
    assert numbers == sorted(numbers) and len(set(numbers)) == len(numbers)
