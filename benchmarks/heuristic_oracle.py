r"""Yardsticks: how well do the scripted (and any saved) policies hunt?

The heuristic uses only what a USV observes; with the default parameters it must capture
every evader in at least 80 % of 12v6 episodes before T_max, and random must almost never do
so (issue: the environment). This script measures policies on the fixed evaluation seeds used
for every method (``usvhunt_sb3.evaluation.eval_seeds``), prints a table and writes JSON::

    python benchmarks/heuristic_oracle.py --scenarios 12v6 --episodes 100
    python benchmarks/heuristic_oracle.py --policies pretrained,heuristic --scenarios 12v6,24v12,48v24
    python benchmarks/heuristic_oracle.py --policies pretrained,heuristic --failures 6   # robustness

``--policies`` takes ``heuristic``, ``random``, ``pretrained`` (the shipped DPOMH-PPO policy) and
checkpoint paths; a model trained at one fleet size is loaded for each scenario's. With two or
more policies, each after the first is also compared with the first on the same seeds (paired
difference of success, completion time and collisions, 95 % t-interval); the JSON keeps every
episode (``episode_records``), so that ``benchmarks/paired_diff.py`` can pair policies evaluated in
separate runs. ``--seed-base`` moves the episodes to other seeds, e.g. to choose between candidate
models on seeds that the final evaluation (10000 + k) does not use::

    python benchmarks/heuristic_oracle.py --policies logs/a/model.zip,logs/b/model.zip --seed-base 20000

``heuristic:NAME=VALUE:...`` is the heuristic with other parameters (``HeuristicPolicy``'s), e.g.
against its earlier default on the same seeds::

    python benchmarks/heuristic_oracle.py --policies heuristic:group_radius=2.5,heuristic \
        --seed-base 70000 --episodes 200

``--action-gain G`` is a diagnostic, not a policy: every learned model's deterministic action is
multiplied by G before the world clips it (the heading is unchanged, the commanded speed
``min(1, |a|)`` grows), to ask whether a student that commands less speed than its teacher would
hunt better faster; its records are named ``NAME*G``::

    python benchmarks/heuristic_oracle.py --policies pretrained --action-gain 1.5 --seed-base 20000

``--guard R`` runs every learned model with the separation guard of
``usvhunt_sb3.policies.guard`` (the heuristic's push away from friends closer than R metres, added
to its actions; not learned), records named ``NAME+guardR``::

    python benchmarks/heuristic_oracle.py --policies pretrained,heuristic --guard 150 --seed-base 20000

``--guard-sparse R:T:K`` switches, per USV and step, to the guard of R m with a T s look-ahead
where the USV sees fewer than K friends (a broken fleet), e.g. ``--guard 150 --guard-sparse
50:10:11`` for 12v6 (docs/results.md, section 32).

``--handover K`` gives a USV of a learned model that sees an evader and fewer than K friends the
heuristic's action (``usvhunt_sb3.policies.handover``; the policy searches, the heuristic closes
the ring where the fleet is thin; not learned), records named ``NAME+...+handoverK``;
``--handover-heuristic heuristic:NAME=VALUE:...`` hands over to another heuristic::

    python benchmarks/heuristic_oracle.py --policies pretrained --guard 150 --guard-sparse 50:10:11 \
        --handover 11 --failures 6 --seed-base 540000

``--env-kwargs KEY=VALUE ...`` changes every world's parameters (``HuntConfig`` fields, YAML values;
the fleet size comes from ``--scenarios`` and the failures from ``--failures``), e.g. to ask what a
heuristic that sees everything, or has twice the time, would make of a broken fleet; records carry
``env_kwargs`` and are named ``NAME@KEY=VALUE,...`` and ``paired_diff.py`` pairs them with the
default world's by seed. The same seeds start from the same state where the keys do not change the
spawn (ranges, ``t_max``, ``difficulty``); ``d_cap`` and the ``spawn_*`` keys change the start state,
so such pairs share the seed only::

    python benchmarks/heuristic_oracle.py --policies heuristic --failures 6 --env-kwargs d_obs=1e6 d_comm=1e6
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

import numpy as np

from usvhunt_sb3.cli import (
    add_guard_arguments,
    add_handover_arguments,
    add_world_arguments,
    parse_handover,
    parse_world_and_guard,
)
from usvhunt_sb3.config import HuntConfig
from usvhunt_sb3.evaluation import (
    EVAL_SEED_BASE,
    PAIRED_FIELDS,
    eval_seeds,
    evaluate,
    format_paired,
    load_model,
    paired_difference,
)
from usvhunt_sb3.policies.guard import add_separation_guard, guard_label
from usvhunt_sb3.policies.handover import add_hunt_handover, handover_label
from usvhunt_sb3.policies.scripted import HeuristicPolicy, parse_policy_specs
from usvhunt_sb3.pretrained import pretrained_path
from usvhunt_sb3.provenance import write_results

METRICS = ("success_rate", "completion_time_s", "reward_per_step", "collisions_per_episode", "captures_per_episode")


def scale_actions(model: Any, gain: float) -> Any:
    """Make ``model.predict`` return its actions times ``gain`` (the diagnostic ``--action-gain``).

    :param model: an SB3 model; changed in place (its ``predict`` only).
    :param gain: the factor, > 0.
    :return: the same model.
    """
    original = model.predict

    def predict(*args: Any, **kwargs: Any) -> tuple[np.ndarray, Any]:
        actions, state = original(*args, **kwargs)
        return np.asarray(actions) * gain, state

    model.predict = predict
    return model


def main(argv: list[str] | None = None) -> list[dict]:
    """Run the scripted policies and return the result records.

    :param argv: command-line arguments (default: ``sys.argv[1:]``).
    """
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenarios", default="12v6", help="comma-separated NvM list (default: 12v6)")
    parser.add_argument(
        "--policies",
        default="heuristic,random",
        help="comma-separated: heuristic, random, pretrained, checkpoint paths",
    )
    parser.add_argument("--episodes", type=int, default=100, help="episodes per scenario and policy")
    parser.add_argument("--failures", type=int, default=0, help="max_failures (one USV every 15 s)")
    parser.add_argument(
        "--seed-base", type=int, default=EVAL_SEED_BASE, help=f"episode k uses seed base + k (default {EVAL_SEED_BASE})"
    )
    parser.add_argument(
        "--action-gain", type=float, default=1.0, help="multiply learned models' actions (a diagnostic; default 1)"
    )
    add_guard_arguments(parser)
    add_handover_arguments(parser)
    parser.add_argument(
        "--torch-threads",
        type=int,
        default=1,
        help="torch.set_num_threads (default: %(default)s; more threads do not speed up these small networks)",
    )
    add_world_arguments(parser, example="d_obs=1e6 t_max=800")
    parser.add_argument("--out", default="results/heuristic_oracle.json", help="JSON output path")
    parser.add_argument(
        "--progress", action=argparse.BooleanOptionalAction, default=True, help="progress bar (default: on)"
    )
    args = parser.parse_args(argv)
    if args.torch_threads < 1:
        parser.error(f"--torch-threads={args.torch_threads} must be >= 1")
    if not (np.isfinite(args.action_gain) and args.action_gain > 0):
        parser.error(f"--action-gain={args.action_gain} is out of range: allowed (0, inf)")
    if args.episodes < 1:
        parser.error(f"--episodes={args.episodes} must be >= 1")
    if args.seed_base < 0:
        parser.error(f"--seed-base={args.seed_base} must be >= 0")
    try:
        heuristics = parse_policy_specs(args.policies, names=("random", "pretrained"), paths=True)
    except ValueError as err:
        parser.error(str(err))
    policies = list(heuristics)
    learned = any(heuristics[name] is None and name != "random" for name in policies)
    if args.action_gain != 1.0 and not learned:  # it would change nothing, while the record names it
        parser.error("--action-gain applies to learned models only, and --policies lists none")
    handover_kwargs = parse_handover(parser, args, learned=learned)
    owners = {"n_usvs": "--scenarios", "n_evaders": "--scenarios", "max_failures": "--failures"}
    env_kwargs = parse_world_and_guard(parser, args, owners, learned=learned)
    scenarios = [scenario.strip() for scenario in args.scenarios.split(",")]
    try:  # every world before the first episode, so that a bad value fails at once, by name
        configs = [HuntConfig.from_scenario(s, max_failures=args.failures, **env_kwargs) for s in scenarios]
    except (TypeError, ValueError) as err:
        parser.error(f"--scenarios / --env-kwargs: {err}")
    seeds = eval_seeds(args.episodes, base=args.seed_base)
    if Path(args.out).is_dir():
        parser.error(f"--out {args.out} is a directory; give the path of the JSON file to write")
    for name in policies:  # every checkpoint before the first episode: a bad one fails at once, by name
        if heuristics[name] is None and name not in ("random", "pretrained"):
            try:
                load_model(name, configs[0])
            except (ValueError, FileNotFoundError) as err:
                parser.error(f"--policies {name}: {err}")
    import torch

    # One thread: as fast alone on 2 cores, and two evaluations side by side do not thrash.
    torch.set_num_threads(args.torch_threads)

    records = []
    for config in configs:
        first = None
        for name in policies:
            start = time.perf_counter()
            policy = name
            if heuristics[name] is not None:
                policy = HeuristicPolicy(config, **heuristics[name])
            elif name == "pretrained":
                policy = load_model(pretrained_path(), config)
            elif name != "random":
                policy = load_model(name, config)
            method = name
            if args.action_gain != 1.0 and heuristics[name] is None and name != "random":
                policy, method = scale_actions(policy, args.action_gain), f"{name}*{args.action_gain:g}"
            if args.guard is not None and heuristics[name] is None and name != "random":
                policy = add_separation_guard(policy, config, args.guard, args.guard_horizon, args.guard_sparse)
                method += "+" + guard_label(args.guard, args.guard_horizon, args.guard_sparse)
            if handover_kwargs is not None and heuristics[name] is None and name != "random":
                to = HeuristicPolicy(config, **handover_kwargs)
                policy = add_hunt_handover(policy, config, args.handover, to)
                method += "+" + handover_label(args.handover)
                if args.handover_heuristic != "heuristic":
                    method += "(" + args.handover_heuristic + ")"
            if env_kwargs:  # another world: its own name, so that paired_diff.py can pair it with the default one
                method += "@" + ",".join(f"{key}={value}" for key, value in env_kwargs.items())
            result = evaluate(policy, config, seeds=seeds, progress=args.progress)
            rec = {
                "method": method,
                "scenario": config.scenario,
                "seed": None,
                "timesteps": 0,
                "episodes": args.episodes,
                "failures": args.failures,
                "env_kwargs": env_kwargs,
                "eval_seeds": [seeds[0], seeds[-1]],
                "seconds": time.perf_counter() - start,
            }
            for key in METRICS:
                rec[key] = result["metrics"][key]["mean"]
                rec[key + "_ci95"] = result["metrics"][key]["ci95_half_width"]
            if handover_kwargs is not None and hasattr(policy, "handover"):
                rec["handover"] = {"min_friends": args.handover, "heuristic": args.handover_heuristic}
                rec["handover_share"] = policy.handover.share
            rec["reward_terms_per_step"] = {
                key.removeprefix("reward_").removesuffix("_per_step"): stats["mean"]
                for key, stats in result["reward_terms"].items()
            }
            print(
                f"{config.scenario:>6} {method:>9} (failures {args.failures}): success {rec['success_rate']:.2f} "
                f"+- {rec['success_rate_ci95']:.2f}, completion {rec['completion_time_s']:.0f} s, "
                f"reward/step {rec['reward_per_step']:.4f}, collisions {rec['collisions_per_episode']:.2f}"
            )
            terms = ", ".join(f"{term} {value:+.4f}" for term, value in rec["reward_terms_per_step"].items())
            print(f"{'':>6} {'':>9} reward/step by term: {terms}")
            if "handover_share" in rec:
                print(f"{'':>6} {'':>9} the heuristic's share of active USV-steps: {rec['handover_share']:.3f}")
            if first is None:
                first = (method, result["records"])
            else:
                paired = {key: paired_difference(first[1], result["records"], key) for key, _ in PAIRED_FIELDS}
                rec["paired_vs"] = {"policy": first[0], **paired}
                diffs = ", ".join(f"{label} {format_paired(key, paired[key])}" for key, label in PAIRED_FIELDS)
                print(f"{'':>6} {'':>9} minus {first[0]}, same seeds: {diffs}")
            rec["episode_records"] = result["records"]
            records.append(rec)
            write_results(args.out, records=records)  # after every policy: a crash keeps what was played
    return records


if __name__ == "__main__":
    main()
