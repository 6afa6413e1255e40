"""Paired differences between policies evaluated in separate runs of ``heuristic_oracle.py``.

``heuristic_oracle.py`` prints paired differences for the policies of one run; a model trained
later is evaluated in a run of its own. As long as both runs used the same seeds, the episodes
can still be paired: this script reads any number of its JSON files and, for every block of
episodes (scenario, failures, seeds) that holds the baseline, prints each other policy minus the
baseline, episode by episode (95 % t-interval, ``usvhunt_sb3.evaluation.paired_difference``)::

    python benchmarks/heuristic_oracle.py --policies pretrained --seed-base 20000 --out results/a.json
    python benchmarks/heuristic_oracle.py --policies logs/new/model.zip --seed-base 20000 --out results/b.json
    python benchmarks/paired_diff.py results/a.json results/b.json --baseline pretrained

``--pool`` adds, per scenario and failure count, every shared block's episodes pooled into one
interval (e.g. five blocks of 100 seeds: 500 pairs). ``--alias OLD=NEW`` reads records of ``OLD``
as ``NEW``: the same policy evaluated under two paths (a copy, an export) counts as one.

``--rates`` prints each policy's own success rate pooled over every block it played (per scenario
and failure count; a repeated block counts once), with the 95 % Wilson interval
(``usvhunt_sb3.evaluation.proportion_interval``), and its mean completion time; it needs no
baseline, e.g. a rule over many fresh blocks::

    python benchmarks/paired_diff.py results/s38/rule_f6_*.json --rates

``--baseline`` is a record's ``method`` (``pretrained``, ``heuristic`` or a checkpoint path as it
was given); a unique substring of it also works. Files written before the JSON kept every episode
(no ``episode_records``) cannot be paired and are named in the error.
"""

from __future__ import annotations

import argparse
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from usvhunt_sb3.evaluation import (
    PAIRED_FIELDS,
    check_disjoint_blocks,
    format_paired,
    paired_difference,
    proportion_interval,
)
from usvhunt_sb3.provenance import read_records, write_results


def _block(rec: Mapping[str, Any]) -> tuple[str, int, tuple[int, ...]]:
    return str(rec["scenario"]), int(rec.get("failures", 0)), tuple(r["seed"] for r in rec["episode_records"])


def _check_episodes(records: Sequence[Mapping[str, Any]]) -> None:
    check_disjoint_blocks(records)
    for rec in records:
        if "episode_records" not in rec:
            raise ValueError(
                f"record of {rec.get('method')!r} ({rec.get('scenario')}) has no episode_records: "
                "rerun heuristic_oracle.py to pair or pool it"
            )


def pooled_rates(records: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """Each policy's success rate over every block of episodes it played, per scenario and failures.

    :param records: ``records`` of heuristic_oracle JSON files, with ``episode_records``.
    :return: one row per (scenario, failures, policy), sorted so: ``scenario``, ``failures``,
        ``method``, ``blocks``, ``episodes``, ``is_success`` (:func:`proportion_interval` of the
        pooled episodes: ``mean``, ``ci95_low``, ``ci95_high``, ...) and ``completion_time_s`` (mean).
    :raises ValueError: if a record has no per-episode records, or there are no records.
    """
    if not records:
        raise ValueError("no records to pool")
    _check_episodes(records)
    groups: dict[tuple[str, int, str], dict[tuple, Mapping[str, Any]]] = {}
    for rec in records:
        block = _block(rec)
        groups.setdefault((block[0], block[1], str(rec["method"])), {})[block] = rec  # a repeated block counts once
    rows = []
    for (scenario, failures, method), blocks in sorted(groups.items()):
        episodes = [ep for rec in blocks.values() for ep in rec["episode_records"]]
        rows.append(
            {
                "scenario": scenario,
                "failures": failures,
                "method": method,
                "blocks": len(blocks),
                "episodes": len(episodes),
                "is_success": proportion_interval([float(bool(ep["is_success"])) for ep in episodes]),
                "completion_time_s": float(np.mean([ep["completion_time_s"] for ep in episodes])),
            }
        )
    return rows


def paired_rows(records: Sequence[Mapping[str, Any]], baseline: str, pool: bool = False) -> list[dict[str, Any]]:
    """Pair every policy with the baseline on each block of episodes they share.

    :param records: ``records`` of heuristic_oracle JSON files, with ``episode_records``.
    :param baseline: the baseline's ``method``, or a substring matching exactly one method.
    :param pool: also add, per scenario, failures and policy met on two blocks or more, a row of
        every shared episode pooled (``eval_seeds`` empty, ``blocks`` the number pooled).
    :return: one row per (block, other policy): ``scenario``, ``failures``, ``eval_seeds``,
        ``baseline``, ``method``, ``episodes`` and per field ``confidence_interval`` of the differences.
    :raises ValueError: if a record has no per-episode records, the baseline matches no method or
        several, or no other policy shares a block with it.
    """
    _check_episodes(records)
    methods = sorted({str(r["method"]) for r in records})
    matches = [m for m in methods if m == baseline] or [m for m in methods if baseline in m]
    if len(matches) != 1:
        raise ValueError(f"--baseline {baseline!r} matches {len(matches)} of the policies {methods}; need exactly one")
    base = matches[0]
    by_block: dict[tuple, dict[str, Mapping[str, Any]]] = {}
    for rec in records:
        by_block.setdefault(_block(rec), {})[str(rec["method"])] = rec  # a repeated block counts once
    rows = []
    pooled: dict[tuple[str, int, str], list[tuple[Mapping[str, Any], Mapping[str, Any]]]] = {}
    for block, policies in by_block.items():
        if base not in policies:
            continue
        for method, rec in policies.items():
            if method == base:
                continue
            pooled.setdefault((block[0], block[1], method), []).append((policies[base], rec))
            row: dict[str, Any] = {
                "scenario": block[0],
                "failures": block[1],
                "eval_seeds": [block[2][0], block[2][-1]] if block[2] else [],
                "baseline": base,
                "method": method,
                "episodes": len(block[2]),
            }
            for field, _ in PAIRED_FIELDS:
                row[field] = paired_difference(policies[base]["episode_records"], rec["episode_records"], field)
            rows.append(row)
    if not rows:
        raise ValueError(f"no other policy was evaluated on the same seeds as {base!r}")
    for (scenario, failures, method), pairs in pooled.items() if pool else ():
        if len(pairs) < 2:
            continue
        base_eps = [ep for b, _ in pairs for ep in b["episode_records"]]
        other_eps = [ep for _, o in pairs for ep in o["episode_records"]]
        row = {"scenario": scenario, "failures": failures, "eval_seeds": [], "blocks": len(pairs)}
        row.update(baseline=base, method=method, episodes=len(base_eps))
        for field, _ in PAIRED_FIELDS:
            row[field] = paired_difference(base_eps, other_eps, field)
        rows.append(row)
    return rows


def main(argv: list[str] | None = None) -> list[dict[str, Any]]:
    """Print the paired differences and pooled rates (and write JSON with ``--out``); return the rows.

    :param argv: command-line arguments (default: ``sys.argv[1:]``).
    :return: with ``--rates`` the rows of :func:`pooled_rates` first, then those of :func:`paired_rows`.
    """
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("files", nargs="+", help="JSON files written by heuristic_oracle.py")
    parser.add_argument("--baseline", default=None, help="the policy the others are compared with")
    parser.add_argument("--out", default=None, help="also write the rows as JSON here")
    parser.add_argument("--pool", action="store_true", help="also pool each policy's blocks of a scenario")
    parser.add_argument(
        "--rates", action="store_true", help="print each policy's success rate over all its blocks (Wilson interval)"
    )
    parser.add_argument(
        "--alias", action="append", default=[], metavar="OLD=NEW", help="read policy OLD as NEW (repeatable)"
    )
    args = parser.parse_args(argv)
    if args.baseline is None and not args.rates:
        parser.error("give --baseline (paired differences) or --rates (each policy's pooled success), or both")
    aliases = {}
    for item in args.alias:
        old, sep, new = item.partition("=")
        if not sep or not old or not new:
            parser.error(f"--alias {item!r}: expected OLD=NEW, two method names")
        aliases[old] = new
    try:
        records = read_records(args.files)
    except (FileNotFoundError, ValueError) as err:
        parser.error(str(err))
    records = [{**r, "method": aliases.get(str(r["method"]), r["method"])} for r in records]
    try:
        rates = pooled_rates(records) if args.rates else []
        rows = paired_rows(records, args.baseline, pool=args.pool) if args.baseline is not None else []
    except ValueError as err:
        parser.error(str(err))
    for rate in rates:
        ci = rate["is_success"]
        print(
            f"{rate['scenario']} failures {rate['failures']}: {rate['method']}: success {ci['mean']:.3f} "
            f"[{ci['ci95_low']:.3f}, {ci['ci95_high']:.3f}] over {rate['episodes']} episodes of {rate['blocks']} "
            f"blocks, completion {rate['completion_time_s']:.1f} s"
        )
    header = None
    for row in rows:
        seeds = "-".join(str(s) for s in row["eval_seeds"]) or f"of {row['blocks']} blocks pooled"
        block = f"{row['scenario']} failures {row['failures']} seeds {seeds} ({row['episodes']} episodes)"
        if block != header:
            print(block)
            header = block
        print(f"  {row['method']} minus {row['baseline']}:")
        for field, label in PAIRED_FIELDS:
            print(f"    {label:15s} {format_paired(field, row[field])}")
    if args.out:
        write_results(args.out, rows=rows, rates=rates, inputs=[str(f) for f in args.files])
    return rates + rows


if __name__ == "__main__":
    main()
