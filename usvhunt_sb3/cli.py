"""Command-line flags shared by the scripts that play a world: ``--env-kwargs`` and the guard's.

``python -m usvhunt_sb3.demo``, ``benchmarks/heuristic_oracle.py`` and
``benchmarks/failure_anatomy.py`` take the same world overrides and separation-guard options (the
first two also the hunt handover's); this module adds them to a parser and checks them in one
place, so that the scripts word their errors alike::

    parser = argparse.ArgumentParser()
    add_world_arguments(parser)
    add_guard_arguments(parser)
    args = parser.parse_args()
    env_kwargs = parse_world_and_guard(parser, args, {"max_failures": "--failures"})
"""

from __future__ import annotations

import argparse
from collections.abc import Mapping
from typing import Any

from .config import refuse_owned_overrides
from .policies.guard import check_guard_options, parse_sparse_guard

__all__ = [
    "add_guard_arguments",
    "add_handover_arguments",
    "add_world_arguments",
    "parse_handover",
    "parse_world_and_guard",
]


def add_world_arguments(
    parser: argparse.ArgumentParser, example: str = "evader_memory=true share_captures=true"
) -> None:
    """Add ``--env-kwargs KEY=VALUE ...``: :class:`~usvhunt_sb3.config.HuntConfig` overrides (YAML values).

    :param parser: the script's parser.
    :param example: overrides shown in the help text.
    """
    parser.add_argument(
        "--env-kwargs",
        nargs="+",
        default=[],
        metavar="KEY=VALUE",
        help=f"HuntConfig overrides of the world (YAML values), e.g. {example}",
    )


def add_guard_arguments(parser: argparse.ArgumentParser, whom: str = "learned models") -> None:
    """Add ``--guard R``, ``--guard-horizon T`` and ``--guard-sparse R:T:K`` (the separation guard).

    :param parser: the script's parser.
    :param whom: what the guard is applied to, for the help text.
    """
    parser.add_argument(
        "--guard",
        type=float,
        default=None,
        metavar="R",
        help=f"add the separation guard (push from friends closer than R m; not learned) to {whom}",
    )
    parser.add_argument(
        "--guard-horizon",
        type=float,
        default=0.0,
        metavar="T",
        help="the guard's look-ahead: friends count at their closest within T s (default 0: as they are)",
    )
    parser.add_argument(
        "--guard-sparse",
        type=parse_sparse_guard,
        default=None,
        metavar="R:T:K",
        help="a USV that sees fewer than K friends gets the guard of R m with a T s look-ahead instead",
    )


def parse_world_and_guard(
    parser: argparse.ArgumentParser,
    args: argparse.Namespace,
    owners: Mapping[str, str],
    *,
    learned: bool = True,
) -> dict[str, Any]:
    """Check the flags of :func:`add_world_arguments` and :func:`add_guard_arguments`; exit on a bad one.

    :param parser: the parser whose ``error`` reports a bad flag (exit status 2), naming it.
    :param args: the parsed arguments, with ``env_kwargs``, ``guard``, ``guard_horizon`` and
        ``guard_sparse``.
    :param owners: overrides that another flag sets, with that flag, e.g. ``{"max_failures":
        "--failures"}`` (see :func:`usvhunt_sb3.config.refuse_owned_overrides`).
    :param learned: whether ``--policies`` lists a learned model. The benchmark scripts add the
        guard to learned models only, so ``--guard`` without one is refused: it would change
        nothing while the record's settings name it.
    :return: the world overrides, parsed.
    """
    from .zoo import parse_overrides

    if args.guard is not None and not learned:
        parser.error("--guard applies to learned models only, and --policies lists none")

    try:
        env_kwargs = parse_overrides(args.env_kwargs)
    except ValueError as err:
        parser.error(f"--env-kwargs: {err}")
    try:
        check_guard_options(args.guard, args.guard_horizon, args.guard_sparse)
        refuse_owned_overrides(env_kwargs, owners, label="--env-kwargs")
    except ValueError as err:
        parser.error(str(err))
    return env_kwargs


def add_handover_arguments(parser: argparse.ArgumentParser, whom: str = "a learned model's USV") -> None:
    """Add ``--handover K`` and ``--handover-heuristic SPEC`` (:mod:`usvhunt_sb3.policies.handover`).

    :param parser: the script's parser.
    :param whom: who hands over, for the help text.
    """
    parser.add_argument(
        "--handover",
        type=int,
        default=None,
        metavar="K",
        help=f"{whom} that sees an evader and fewer than K friends takes the heuristic's action (not learned)",
    )
    parser.add_argument(
        "--handover-heuristic",
        default="heuristic",
        metavar="SPEC",
        help="the heuristic --handover hands over to (default: %(default)s; e.g. heuristic:pack_memory=1)",
    )


def parse_handover(
    parser: argparse.ArgumentParser, args: argparse.Namespace, *, learned: bool = True
) -> dict[str, float] | None:
    """Check the flags of :func:`add_handover_arguments`; exit on a bad one, naming it.

    :param parser: the parser whose ``error`` reports a bad flag (exit status 2).
    :param args: the parsed arguments, with ``handover`` and ``handover_heuristic``.
    :param learned: whether a learned model plays (the handover applies to learned models only).
    :return: None without ``--handover``; else the heuristic's keyword arguments (``{}`` for the default).
    """
    from .policies.handover import check_min_friends
    from .policies.scripted import parse_heuristic_spec

    if args.handover is None:
        if args.handover_heuristic != "heuristic":
            parser.error("--handover-heuristic needs --handover K")
        return None
    if not learned:  # it would change nothing, while the record names it
        parser.error("--handover applies to learned models only, and no learned model plays")
    try:
        check_min_friends(args.handover, "--handover")
        kwargs = parse_heuristic_spec(args.handover_heuristic)
    except ValueError as err:
        parser.error(str(err))
    if kwargs is None:
        parser.error(f"--handover-heuristic={args.handover_heuristic!r} must be heuristic or heuristic:NAME=VALUE:...")
    return kwargs
