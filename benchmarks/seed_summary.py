"""Mean +- 95 % CI over training seeds, from the JSON files of ``heuristic_oracle.py``.

::

    python benchmarks/heuristic_oracle.py --policies logs/s0/model.zip,logs/s1/model.zip,logs/s2/model.zip \\
        --out results/seeds_10000.json
    python benchmarks/seed_summary.py results/seeds_10000.json results/seeds_30000.json

Each policy (a record's ``method``: a checkpoint path, or ``pretrained``) counts as one training
seed. A policy evaluated on several blocks of episodes (``--seed-base``, or several files) gets the
episode-weighted mean of its blocks; each block counts once, however many files repeat it. Records
are grouped by scenario and number of failures; within a group the seeds' values get the Student-t
interval of their mean (with 3 seeds t = 4.30: the interval is wide, as it should be). The
scripted policies (``heuristic``, ``random``) are not training seeds and are left out unless
``--exclude`` says otherwise.
"""

from __future__ import annotations

import argparse
from collections.abc import Mapping, Sequence
from typing import Any

from usvhunt_sb3.evaluation import confidence_interval
from usvhunt_sb3.provenance import read_records

DEFAULT_METRICS = ("success_rate", "completion_time_s", "collisions_per_episode", "reward_per_step")


def summarise_seeds(
    records: Sequence[Mapping[str, Any]], metrics: Sequence[str] = DEFAULT_METRICS, exclude: Sequence[str] = ()
) -> list[dict[str, Any]]:
    """Group records by (scenario, failures), average each policy over its blocks, then over policies.

    :param records: ``records`` of heuristic_oracle JSON files (``method``, ``scenario``,
        ``failures``, ``episodes``, ``eval_seeds`` and the metrics).
    :param metrics: record fields to summarise.
    :param exclude: policies (``method`` values) to leave out.
    :return: one row per group: ``scenario``, ``failures``, ``policies``, ``episodes`` (per policy),
        and per metric ``{"per_seed": [...], **confidence_interval(...)}``.
    :raises ValueError: if a record lacks a metric or no policy is left.
    """
    blocks: dict[tuple[str, int], dict[str, dict[tuple, Mapping[str, Any]]]] = {}
    for rec in records:
        if rec["method"] in exclude:
            continue
        for metric in metrics:
            if metric not in rec:
                raise ValueError(f"record of {rec['method']!r} has no metric {metric!r}; it has {sorted(rec)}")
        group = blocks.setdefault((str(rec["scenario"]), int(rec.get("failures", 0))), {})
        # The same block of seeds twice (the same run written to two files) counts once.
        group.setdefault(rec["method"], {})[tuple(rec.get("eval_seeds") or ())] = rec
    if not blocks:
        raise ValueError("no policy left to summarise (all records excluded?)")
    rows = []
    for (scenario, failures), policies in sorted(blocks.items()):
        row: dict[str, Any] = {"scenario": scenario, "failures": failures, "policies": list(policies)}
        row["episodes"] = [sum(int(r["episodes"]) for r in per.values()) for per in policies.values()]
        for metric in metrics:
            values = [
                sum(float(r[metric]) * int(r["episodes"]) for r in per.values()) / n
                for per, n in zip(policies.values(), row["episodes"], strict=True)
            ]
            row[metric] = {"per_seed": values, **confidence_interval(values)}
        rows.append(row)
    return rows


def markdown(rows: Sequence[Mapping[str, Any]], metrics: Sequence[str]) -> str:
    """The rows as a Markdown table: per-seed values, then mean +- half-width (n seeds)."""
    lines = ["| scenario | failures | seeds | episodes / seed | " + " | ".join(metrics) + " |"]
    lines.append("|" + "---|" * (4 + len(metrics)))
    for row in rows:
        cells = []
        for metric in metrics:
            s = row[metric]
            digits = 4 if abs(s["mean"]) < 0.1 and metric == "reward_per_step" else 2
            per = " / ".join(f"{v:.{digits}f}" for v in s["per_seed"])
            half = "n/a" if s["n"] < 2 else f"{s['ci95_half_width']:.{digits}f}"
            cells.append(f"{s['mean']:.{digits}f} +- {half} ({per})")
        episodes = "/".join(str(e) for e in sorted(set(row["episodes"])))
        head = f"| {row['scenario']} | {row['failures']} | {len(row['policies'])} | {episodes} | "
        lines.append(head + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> list[dict[str, Any]]:
    """Print the table (and write JSON with ``--out``); return the rows.

    :param argv: command-line arguments (default: ``sys.argv[1:]``).
    """
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("files", nargs="+", help="JSON files written by heuristic_oracle.py")
    parser.add_argument("--metrics", default=",".join(DEFAULT_METRICS), help="comma-separated record fields")
    parser.add_argument("--exclude", default="heuristic,random", help="comma-separated policies to leave out")
    parser.add_argument("--out", default=None, help="also write the rows as JSON here")
    args = parser.parse_args(argv)
    try:
        records = read_records(args.files)
    except (FileNotFoundError, ValueError) as err:
        parser.error(str(err))
    metrics = [m.strip() for m in args.metrics.split(",") if m.strip()]
    exclude = [p.strip() for p in args.exclude.split(",") if p.strip()]
    try:
        rows = summarise_seeds(records, metrics, exclude)
    except ValueError as err:
        parser.error(str(err))
    print(markdown(rows, metrics))
    if args.out:
        from usvhunt_sb3.provenance import write_results

        write_results(args.out, rows=rows, inputs=[str(f) for f in args.files])
    return rows


if __name__ == "__main__":
    main()
