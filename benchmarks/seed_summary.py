"""Mean +- 95 % CI over training seeds, from the JSON files of ``heuristic_oracle.py``.

::

    python benchmarks/heuristic_oracle.py --policies logs/s0/model.zip,logs/s1/model.zip,logs/s2/model.zip \\
        --out results/seeds_10000.json
    python benchmarks/seed_summary.py results/seeds_10000.json results/seeds_30000.json
    # the gap of one recipe over another, paired by training seed (one --gap per seed):
    python benchmarks/seed_summary.py results/*.json --gap logs/a0/model.zip=logs/b0/model.zip \\
        --gap logs/a1/model.zip=logs/b1/model.zip --gap logs/a2/model.zip=logs/b2/model.zip

Each policy (a record's ``method``: a checkpoint path, or ``pretrained``) counts as one training
seed. A policy evaluated on several blocks of episodes (``--seed-base``, or several files) gets the
episode-weighted mean of its blocks; each block counts once, however many files repeat it. Records
are grouped by scenario and number of failures; within a group the seeds' values get the Student-t
interval of their mean (with 3 seeds t = 4.30: the interval is wide, as it should be). The
scripted policies (``heuristic``, ``random``) are not training seeds and are left out unless
``--exclude`` says otherwise.

With ``--gap REF=OTHER`` (once per training seed) it also prints the gap REF minus OTHER of every
metric, per pair on the blocks of episodes that both policies played (the same scenario, failures
and evaluation seeds, so the worlds are the same), then the mean and Student-t interval of the
pairs' gaps: the issue's "gap as mean +- CI over seeds". A scenario (with its failures) where some
pair played no common block is left out of the gaps; if none is left, that is an error. With
``--gap`` the first table is split in two, the references' seeds and the others' seeds, instead
of pooling both recipes' policies into one row (policies named in no pair are left out of it).
Last, for planning, it prints how many pairs of seeds would resolve each gap (a Student-t interval
that excludes zero) if the gap's mean and spread held: a projection, not a measurement. ``--pool``
(with ``--gap``) adds every pair's episodes, paired by evaluation seed, pooled into one interval:
narrower, because it ignores the spread between training seeds; a supplement, not the issue's test.
"""

from __future__ import annotations

import argparse
from collections.abc import Mapping, Sequence
from typing import Any

from usvhunt_sb3.evaluation import (
    METRICS,
    check_disjoint_blocks,
    confidence_interval,
    paired_values,
    samples_to_resolve,
)
from usvhunt_sb3.provenance import read_records

DEFAULT_METRICS = ("success_rate", "completion_time_s", "collisions_per_episode", "reward_per_step")


def _per_policy(records: Sequence[Mapping[str, Any]]) -> dict[tuple[str, int], dict[str, dict[tuple, Any]]]:
    """``{(scenario, failures): {method: {eval_seeds: record}}}``; a block written twice counts once.

    :raises ValueError: if a policy has two different blocks that share seeds (see
        :func:`~usvhunt_sb3.evaluation.check_disjoint_blocks`).
    """
    check_disjoint_blocks(records)
    blocks: dict[tuple[str, int], dict[str, dict[tuple, Mapping[str, Any]]]] = {}
    for rec in records:
        group = blocks.setdefault((str(rec["scenario"]), int(rec.get("failures", 0))), {})
        group.setdefault(rec["method"], {})[_block_key(rec)] = rec
    return blocks


def _block_key(rec: Mapping[str, Any]) -> tuple:
    """A record's block: its ``eval_seeds`` (first, last), else its episodes' first and last seed
    (older records lack the former; keyed by an empty tuple, a policy's blocks collapsed into one)."""
    seeds = list(rec.get("eval_seeds") or ())
    if not seeds:
        played = [e.get("seed") for e in rec.get("episode_records") or ()]
        seeds = [played[0], played[-1]] if played else []
    if not seeds or any(s is None for s in seeds):
        raise ValueError(
            f"record of {rec['method']!r} ({rec.get('scenario')}, {rec.get('failures', 0)} failing) names no "
            "evaluation seeds (eval_seeds or the episodes' seed): its block cannot be told from another"
        )
    return tuple(int(s) for s in seeds)


def _is_excluded(method: str, exclude: Sequence[str]) -> bool:
    """``method`` is an excluded name or a variant of one (``heuristic:k=v``, ``heuristic@...``,
    ``heuristic+guard...``)."""
    return any(method == name or method.startswith((f"{name}:", f"{name}@", f"{name}+")) for name in exclude)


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
    kept = [rec for rec in records if not _is_excluded(rec["method"], exclude)]
    for rec in kept:
        for metric in metrics:
            if metric not in rec:
                raise ValueError(f"record of {rec['method']!r} has no metric {metric!r}; it has {sorted(rec)}")
    blocks = _per_policy(kept)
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


def seed_gaps(
    records: Sequence[Mapping[str, Any]], pairs: Sequence[tuple[str, str]], metrics: Sequence[str] = DEFAULT_METRICS
) -> list[dict[str, Any]]:
    """Gap ``reference - other`` of each metric, per pair of policies (one pair per training seed).

    Each pair is compared on the blocks of episodes both played (matched by ``eval_seeds``),
    episode-weighted; the pairs' gaps get the Student-t interval of their mean.

    :param records: ``records`` of heuristic_oracle JSON files.
    :param pairs: ``(reference, other)`` policy names (records' ``method``), one per training seed.
    :param metrics: record fields to compare.
    :return: one row per (scenario, failures) that every pair played: ``scenario``, ``failures``,
        ``pairs``, ``episodes`` (common episodes per pair), and per metric
        ``{"per_seed": [...], **confidence_interval(...), "seeds_to_resolve": n}`` of the gaps, where
        ``n`` is :func:`~usvhunt_sb3.evaluation.samples_to_resolve` of the gaps' mean and spread
        (``None`` for one pair, a zero mean, or more than 1000 seeds).
    :raises ValueError: if ``pairs`` is empty, a policy has no record, a record lacks a metric, or
        no (scenario, failures) has a common block for every pair.
    """
    if not pairs:
        raise ValueError("seed_gaps needs at least one (reference, other) pair")
    repeated = sorted({f"{a}={b}" for a, b in pairs if list(pairs).count((a, b)) > 1})
    if repeated:
        # The same pair twice would count as a second training seed (and its episodes twice).
        raise ValueError(f"--gap pairs given more than once: {repeated}")
    blocks = _per_policy(records)
    known = {method for group in blocks.values() for method in group}
    for name in {p for pair in pairs for p in pair}:
        if name not in known:
            raise ValueError(f"no record of policy {name!r}; the files have {sorted(known)}")
    rows = []
    for (scenario, failures), policies in sorted(blocks.items()):
        gaps: dict[str, list[float]] = {metric: [] for metric in metrics}
        episodes = []
        for ref, other in pairs:
            common = sorted(set(policies.get(ref, {})) & set(policies.get(other, {})))
            if not common:
                break
            n = sum(int(policies[ref][b]["episodes"]) for b in common)
            for metric in metrics:
                side = []
                for name in (ref, other):
                    recs = [policies[name][b] for b in common]
                    if any(metric not in r for r in recs):
                        raise ValueError(f"record of {name!r} has no metric {metric!r}")
                    side.append(sum(float(r[metric]) * int(r["episodes"]) for r in recs) / n)
                gaps[metric].append(side[0] - side[1])
            episodes.append(n)
        else:
            row: dict[str, Any] = {"scenario": scenario, "failures": failures, "pairs": [list(p) for p in pairs]}
            row["episodes"] = episodes
            for metric in metrics:
                stats = confidence_interval(gaps[metric])
                # A planning projection: seeds a gap with this mean and spread would need to be resolved.
                needed = samples_to_resolve(stats["mean"], stats["std"]) if stats["n"] > 1 else None
                row[metric] = {"per_seed": gaps[metric], **stats, "seeds_to_resolve": needed}
            rows.append(row)
    if not rows:
        raise ValueError("no scenario where every pair played a common block of evaluation seeds")
    return rows


def pooled_gaps(
    records: Sequence[Mapping[str, Any]],
    pairs: Sequence[tuple[str, str]],
    metrics: Sequence[str] = DEFAULT_METRICS,
    gaps: Sequence[Mapping[str, Any]] | None = None,
) -> list[dict[str, Any]]:
    """Gap ``reference - other`` over every paired episode of every pair, pooled into one interval.

    The episodes of all pairs' common blocks are paired by evaluation seed and their differences
    get one Student-t interval. It is narrower than :func:`seed_gaps`'s interval over seeds because
    it ignores how much a training seed moves the result: a supplement to that, not a substitute.

    :param records: ``records`` of heuristic_oracle JSON files, with ``episode_records``.
    :param pairs: ``(reference, other)`` policy names, one per training seed.
    :param metrics: aggregate metrics; each maps to its per-episode field by
        :data:`usvhunt_sb3.evaluation.METRICS` (e.g. ``success_rate`` -> ``is_success``).
    :param gaps: the rows :func:`seed_gaps` already returned for these arguments, if the caller has
        them (they name the scenarios to pool); computed here when ``None``.
    :return: one row per (scenario, failures) of :func:`seed_gaps`: ``scenario``, ``failures``,
        ``episodes`` (pooled pairs) and per metric :func:`~usvhunt_sb3.evaluation.confidence_interval`.
    :raises ValueError: as :func:`seed_gaps`, or if a record has no ``episode_records`` or its
        episodes' seeds differ from its partner's.
    """
    rows = []
    blocks = _per_policy(records)
    for gap in seed_gaps(records, pairs, metrics) if gaps is None else gaps:
        policies = blocks[(gap["scenario"], gap["failures"])]
        diffs: dict[str, list[float]] = {metric: [] for metric in metrics}
        for ref, other in pairs:
            for block in sorted(set(policies[ref]) & set(policies[other])):
                eps = []
                for name in (ref, other):
                    rec = policies[name][block]
                    if not rec.get("episode_records"):
                        raise ValueError(f"record of {name!r} on {list(block)} has no episode_records to pool")
                    eps.append(rec["episode_records"])
                for metric in metrics:
                    try:  # reference minus other: the other side is paired_values' baseline
                        diffs[metric] += paired_values(eps[1], eps[0], METRICS.get(metric, metric))
                    except ValueError as err:
                        raise ValueError(f"{ref!r} and {other!r} on {list(block)}: {err}") from err
        row: dict[str, Any] = {"scenario": gap["scenario"], "failures": gap["failures"]}
        row["episodes"] = len(diffs[metrics[0]]) if metrics else 0
        for metric in metrics:
            row[metric] = confidence_interval(diffs[metric])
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


def _needed(stats: Mapping[str, Any]) -> str:
    if stats["n"] < 2:
        return "n/a (one pair)"
    if stats["mean"] == 0.0:
        return "never (zero mean)"
    n = stats.get("seeds_to_resolve")
    return "> 1000" if n is None else str(n)


def _interval(stats: Mapping[str, Any], metric: str) -> str:
    digits = 4 if metric == "reward_per_step" else 2
    return f"{stats['mean']:+.{digits}f} [{stats['ci95_low']:+.{digits}f}, {stats['ci95_high']:+.{digits}f}]"


def _parse_pair(text: str) -> tuple[str, str]:
    ref, sep, other = text.partition("=")
    if not sep or not ref or not other:
        raise ValueError(f"--gap wants REFERENCE=OTHER (two policy names), got {text!r}")
    return ref, other


def main(argv: list[str] | None = None) -> list[dict[str, Any]]:
    """Print the table (and write JSON with ``--out``); return the rows.

    :param argv: command-line arguments (default: ``sys.argv[1:]``).
    """
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("files", nargs="+", help="JSON files written by heuristic_oracle.py")
    parser.add_argument("--metrics", default=",".join(DEFAULT_METRICS), help="comma-separated record fields")
    parser.add_argument("--exclude", default="heuristic,random", help="comma-separated policies to leave out")
    parser.add_argument(
        "--gap",
        action="append",
        default=[],
        metavar="REF=OTHER",
        help="also print the gap REF minus OTHER paired by training seed; once per seed",
    )
    parser.add_argument(
        "--pool",
        action="store_true",
        help="with --gap: also pool every pair's paired episodes into one interval (ignores the seeds' spread)",
    )
    parser.add_argument("--out", default=None, help="also write the rows (and gaps) as JSON here")
    args = parser.parse_args(argv)
    if args.pool and not args.gap:
        parser.error("--pool needs --gap: it pools the paired episodes of the --gap pairs")
    try:
        records = read_records(args.files)
    except (FileNotFoundError, ValueError) as err:
        parser.error(str(err))
    metrics = [m.strip() for m in args.metrics.split(",") if m.strip()]
    exclude = [p.strip() for p in args.exclude.split(",") if p.strip()]
    if args.exclude != parser.get_default("exclude"):  # a typo would count the scripted policies as seeds
        unmatched = [n for n in exclude if not any(_is_excluded(r["method"], [n]) for r in records)]
        if unmatched:
            methods = sorted({r["method"] for r in records})
            parser.error(f"--exclude {','.join(unmatched)} matches no policy in the files; their policies: {methods}")
    try:
        pairs = [_parse_pair(g) for g in args.gap]
        rows = summarise_seeds(records, metrics, exclude)
    except ValueError as err:
        parser.error(str(err))
    gaps: list[dict[str, Any]] = []
    pooled: list[dict[str, Any]] = []
    sides: dict[str, list[dict[str, Any]]] = {}
    if pairs:
        try:  # first, so that an unknown policy gets the error that names the files' policies
            gaps = seed_gaps(records, pairs, metrics)
        except ValueError as err:
            parser.error(str(err))
        # Two recipes pooled into one row would read as one recipe's seeds: summarise each side.
        for side, names in (("reference", {p[0] for p in pairs}), ("other", {p[1] for p in pairs})):
            try:
                sides[side] = summarise_seeds([r for r in records if r["method"] in names], metrics)
            except ValueError as err:
                parser.error(f"--gap {side} side: {err}")
            print(f"{side} side of --gap ({len(names)} policies):\n")
            print(markdown(sides[side], metrics) + "\n")
        print("reference minus other, paired by training seed (mean +- 95 % CI over the pairs):\n")
        print(markdown([{**g, "policies": g["pairs"]} for g in gaps], metrics))
        print("\nseeds that would resolve each gap if its mean and spread held (a projection, not a measurement):")
        for g in gaps:
            needed = ", ".join(f"{m} {_needed(g[m])}" for m in metrics)
            print(f"  {g['scenario']} failures {g['failures']} ({len(g['pairs'])} pairs now): {needed}")
        if args.pool:
            try:
                pooled = pooled_gaps(records, pairs, metrics, gaps=gaps)
            except ValueError as err:
                parser.error(f"--pool: {err}")
            print("\nreference minus other, every pair's episodes pooled (ignores the spread between seeds):")
            for row in pooled:
                cells = ", ".join(f"{m} {_interval(row[m], m)}" for m in metrics)
                print(f"  {row['scenario']} failures {row['failures']} ({row['episodes']} episodes): {cells}")
    else:
        print(markdown(rows, metrics))
    if args.out:
        from usvhunt_sb3.provenance import write_results

        write_results(
            args.out,
            rows=rows,
            gaps=gaps,
            pooled_gaps=pooled,
            reference_rows=sides.get("reference", []),
            other_rows=sides.get("other", []),
            inputs=[str(f) for f in args.files],
        )
    return rows


if __name__ == "__main__":
    main()
