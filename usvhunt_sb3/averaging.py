"""Average the weights of several checkpoints of one training run (tail averaging).

PPO's checkpoints of one run wander around a level rather than climb (docs/results.md, section
21: ten checkpoints of the shipped recipe at 0.74-0.90 success with no trend). The mean of the
last few checkpoints' weights is a cheap estimate of the centre they wander around, in the spirit
of stochastic weight averaging (Izmailov et al., 2018) and of Polyak averaging; it needs no
training and no evaluation to pick it, so it adds no selection bias. The checkpoints must come
from one run (or at least one initialisation): weights of independently trained networks do not
average into a working network. A model and its own continuation qualify too: the shipped policy is
the mean of two such tail averages (docs/results.md, section 28). ::

    python -m usvhunt_sb3.averaging logs/run/dpomh_dropout/usv_hunt-12v6_2 --last 3 --out logs/avg.zip
    python -m usvhunt_sb3.averaging a.zip b.zip c.zip --out logs/avg.zip
    python -m usvhunt_sb3.averaging a.zip pretrained --weights 3 1 --out logs/avg.zip

Every floating-point tensor of the policy's state dict (actor, critic, GRU, ``log_std``, and the
FEB's running input statistics, which barely move late in a run) is the arithmetic mean of the
inputs', or with ``--weights`` their weighted mean (a point on the line between two models rather
than its midpoint: the weights are normalised to sum to one); integer tensors must be equal. The
hyperparameters, observation space and timestep count are the last input's; the optimiser starts
fresh, as after :func:`usvhunt_sb3.pretrained.export_policy`. A JSON file next to the output names
the inputs and their weights.
"""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch

__all__ = ["normalised_weights", "average_state_dicts", "average_checkpoints", "tail_checkpoints", "main"]


def normalised_weights(weights: Sequence[float] | None, count: int) -> list[float]:
    """Mixing weights that sum to one: equal when ``weights`` is None.

    :param weights: one non-negative finite number per input, not all zero; or None.
    :param count: the number of inputs (at least 1).
    :return: ``count`` floats summing to one.
    :raises ValueError: if ``count`` < 1, the count differs, or a weight is negative, NaN,
        infinite, or all are 0.
    """
    if isinstance(count, bool) or not isinstance(count, int) or count < 1:
        raise ValueError(f"count={count!r} must be an integer >= 1 (the number of inputs)")
    if weights is None:
        return [1.0 / count] * count
    values = [float(w) for w in weights]
    if len(values) != count:
        raise ValueError(f"weights: got {len(values)} for {count} inputs; give one weight per input")
    for i, w in enumerate(values):
        if not math.isfinite(w) or w < 0:
            raise ValueError(f"weights[{i}]={w!r} must be a finite number >= 0")
    total = sum(values)
    if total <= 0:
        raise ValueError("weights: all are 0; at least one must be > 0")
    return [w / total for w in values]


def average_state_dicts(
    states: Sequence[dict[str, torch.Tensor]], weights: Sequence[float] | None = None
) -> dict[str, torch.Tensor]:
    """The element-wise (weighted) mean of state dicts with the same keys and shapes.

    :param states: one or more ``module.state_dict()``.
    :param weights: one non-negative weight per state dict, normalised to sum to one; None
        (default) for the plain mean.
    :return: a new state dict: floating-point tensors averaged (in float64, cast back), others
        copied from the first.
    :raises ValueError: if ``states`` is empty, the weights are malformed (see
        :func:`normalised_weights`), or keys, shapes or non-float values differ (named).
    """
    if not states:
        raise ValueError("average_state_dicts: need at least one state dict, got none")
    mix = normalised_weights(weights, len(states))
    first = states[0]
    for i, state in enumerate(states[1:], start=1):
        if state.keys() != first.keys():
            diff = sorted(set(state) ^ set(first))
            raise ValueError(f"input {i} has other parameters than input 0: {diff[:5]}")
        for key, value in state.items():
            if value.shape != first[key].shape:
                raise ValueError(f"input {i}: {key} has shape {tuple(value.shape)}, input 0 {tuple(first[key].shape)}")
            if not torch.is_floating_point(value) and not torch.equal(value, first[key]):
                raise ValueError(f"input {i}: the non-float tensor {key} differs from input 0's")
    averaged = {}
    for key, value in first.items():
        if torch.is_floating_point(value):
            total = sum(w * s[key].to(torch.float64) for w, s in zip(mix, states, strict=True))
            averaged[key] = total.to(value.dtype)
        else:
            averaged[key] = value.clone()
    return averaged


def tail_checkpoints(run_dir: str | Path, last: int) -> list[Path]:
    """The ``last`` newest complete checkpoints of a run directory, oldest first.

    :param run_dir: a run directory of :mod:`usvhunt_sb3.train` (its ``checkpoints`` folder).
    :param last: how many; at least 1.
    :raises ValueError: if ``last`` < 1 or the run has fewer checkpoints (it names how many).
    """
    from .train import list_checkpoints

    if not isinstance(last, int) or isinstance(last, bool) or last < 1:
        raise ValueError(f"last={last!r} must be an integer >= 1")
    found = [path for path, _ in list_checkpoints(run_dir)]
    if len(found) < last:
        raise ValueError(
            f"{run_dir} has {len(found)} complete checkpoints, fewer than last={last} "
            "(train keeps the 3 newest unless --keep-checkpoints says otherwise)"
        )
    return found[-last:]


def average_checkpoints(paths: Sequence[str | Path], out: str | Path, weights: Sequence[float] | None = None) -> Path:
    """Write a model whose policy weights are the (weighted) mean of the given checkpoints'.

    :param paths: saved :class:`~usvhunt_sb3.algos.DPOMHPPO` models of one run (zip or path
        without ``.zip``; ``"pretrained"``: the shipped policy, as for ``train --init-from``); at
        least one.
    :param out: the zip to write; ``<out>.json`` next to it records the inputs and weights.
    :param weights: one non-negative weight per path, normalised to sum to one; None for equal.
    :return: the path written.
    :raises ValueError: if ``paths`` is empty, the weights are malformed or the networks differ
        in shape.
    :raises FileNotFoundError: if a checkpoint does not exist.
    """
    from .algos import DPOMHPPO
    from .evaluation import resolve_checkpoint  # a checkpoint, or "pretrained" for the shipped policy
    from .pretrained import fresh_optimiser

    if not paths:
        raise ValueError("average_checkpoints: paths is empty; give at least one checkpoint")
    mix = normalised_weights(weights, len(paths))  # before loading anything: fail fast
    zips = [resolve_checkpoint(p) for p in paths]
    models = [DPOMHPPO.load(z, device="cpu") for z in zips]
    try:
        averaged = average_state_dicts([m.policy.state_dict() for m in models], mix)
    except ValueError as err:
        raise ValueError(f"cannot average {[str(z) for z in zips]}: {err}") from None
    model = models[-1]
    model.policy.load_state_dict(averaged)
    fresh_optimiser(model)  # the last input's Adam moments belong to its own weights, not to the mean
    out = Path(out)
    if out.suffix != ".zip":
        out = out.with_suffix(out.suffix + ".zip")
    out.parent.mkdir(parents=True, exist_ok=True)
    model.save(out)
    record: dict[str, Any] = {
        "averaged_from": [str(z) for z in zips],
        "num_timesteps": [int(m.num_timesteps) for m in models],
        "weights": mix,
    }
    out.with_suffix(".json").write_text(json.dumps(record, indent=2) + "\n")
    return out


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m usvhunt_sb3.averaging",
        description="Average the policy weights of checkpoints of one run into one model.",
    )
    parser.add_argument(
        "inputs",
        nargs="+",
        help="a run directory (with --last) or checkpoint zips of one run ('pretrained': the shipped one)",
    )
    parser.add_argument("--last", type=int, default=None, help="with a run directory: its newest K checkpoints (3)")
    parser.add_argument("--out", required=True, help="the zip to write")
    parser.add_argument(
        "--weights",
        type=float,
        nargs="+",
        default=None,
        help="one non-negative weight per input, normalised to sum to 1 (default: equal)",
    )
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Command line: ``python -m usvhunt_sb3.averaging RUN_DIR --last 3 --out avg.zip``.

    :param argv: arguments (default: ``sys.argv[1:]``).
    :return: the exit status.
    """
    parser = _parser()
    args = parser.parse_args(argv)
    if len(args.inputs) == 1 and Path(args.inputs[0]).is_dir():
        try:
            paths: list[Path] = tail_checkpoints(args.inputs[0], 3 if args.last is None else args.last)
        except ValueError as err:
            parser.error(str(err))
    elif args.last is not None:
        missing = [p for p in args.inputs if p != "pretrained" and not Path(p).exists()]
        if missing:
            parser.error(f"no such run directory or checkpoint: {', '.join(map(repr, missing))}")
        parser.error("--last applies to one run directory; with checkpoint zips, every zip given is averaged")
    else:
        paths = [Path(p) for p in args.inputs]
    try:
        mix = normalised_weights(args.weights, len(paths))
        written = average_checkpoints(paths, args.out, mix)
    except (ValueError, FileNotFoundError) as err:
        parser.error(str(err))
    if args.weights is None:
        print(f"wrote {written}: the mean of {len(paths)} checkpoints ({', '.join(p.name for p in paths)})")
    else:
        parts = ", ".join(f"{p.name} x {w:.3g}" for p, w in zip(paths, mix, strict=True))
        print(f"wrote {written}: the weighted mean of {len(paths)} checkpoints ({parts})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
