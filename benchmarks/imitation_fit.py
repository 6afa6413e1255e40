"""Behaviour-cloning fit: padding encoded or skipped, and length buckets, side by side in one run.

Records the heuristic on a scenario (default 12v6, 4 worlds, the tuned recipe's network from
``zoo_configs/dpomh_tuned.yml``, with ``--method``'s encoder), then times
:func:`usvhunt_sb3.imitation.fit` epochs, alternating, each from the same initial weights, in three
variants:

- ``padded``: random minibatches whose padding is encoded too (``skip_padding=False``, the fit
  before 2026-12-17);
- ``random``: the same minibatches, only their real steps encoded (the default);
- ``bucketed``: minibatches of similar episode lengths (``bucket=True``), real steps only.

Prints the CPU time per epoch, the padded share of the minibatch steps, the ratios, and each
variant's BC loss after its epochs (measured on the training recording; a speed-up that learns
worse would show there), and with ``--held-out N`` its BC and value losses on N steps of teacher
play in other worlds (:func:`usvhunt_sb3.imitation.evaluate_bc`).

Usage::

    python benchmarks/imitation_fit.py                          # 2000 teacher steps, 2 x 2 epochs
    python benchmarks/imitation_fit.py --method minimap         # the minimap baseline's network
    python benchmarks/imitation_fit.py --held-out 500           # and each fit on unseen worlds
    python benchmarks/imitation_fit.py --steps 400 --epochs 1   # smoke run

Results: a table on stdout and a JSON record (``--out``, default ``results/imitation_fit.json``).
"""

from __future__ import annotations

import argparse
import copy
import time
from typing import Any

from usvhunt_sb3.provenance import write_results


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark; see the module docstring.

    :param argv: command-line arguments (default: ``sys.argv``).
    :return: exit status.
    """
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenario", default="12v6", help="NvM (default: 12v6)")
    parser.add_argument(
        "--method", default="dpomh", help="whose network: a registered algo, e.g. dpomh, il, hist, minimap"
    )
    parser.add_argument("--n-envs", type=int, default=4, help="world copies (default: 4)")
    parser.add_argument("--steps", type=int, default=2000, help="VecEnv steps of teacher play (default: 2000)")
    parser.add_argument("--epochs", type=int, default=2, help="fit epochs per timing (default: 2)")
    parser.add_argument(
        "--held-out",
        type=int,
        default=0,
        help="VecEnv steps of teacher play on other worlds to measure each fit on (default: 0, none)",
    )
    parser.add_argument("--repeats", type=int, default=2, help="alternating timings per variant (default: 2)")
    parser.add_argument("--seed", type=int, default=0, help="seed (default: 0)")
    parser.add_argument("--torch-threads", type=int, default=1, help="torch CPU threads (default: 1)")
    parser.add_argument("--out", default="results/imitation_fit.json", help="JSON output")
    args = parser.parse_args(argv)
    if args.held_out < 0:
        parser.error(f"--held-out must be >= 0, got {args.held_out}")
    for name in ("n_envs", "steps", "epochs", "repeats", "torch_threads"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")

    import torch as th

    from usvhunt_sb3.config import HuntConfig, parse_scenario
    from usvhunt_sb3.imitation import collect, evaluate_bc, fit
    from usvhunt_sb3.policies.scripted import HeuristicPolicy
    from usvhunt_sb3.train import ALGOS, resolve_hyperparams
    from usvhunt_sb3.vec_env import make_vec_env
    from usvhunt_sb3.zoo import algo_kwargs, default_conf_path

    if args.method not in ALGOS:
        parser.error(f"--method must be one of {sorted(ALGOS)}, got {args.method!r}")

    th.set_num_threads(args.torch_threads)
    env_id = f"usv_hunt-{args.scenario}"
    n_usvs, _ = parse_scenario(args.scenario)
    # Only the network matters here; one minibatch per rollout keeps batch_size valid on any scenario.
    rollout = {"n_envs": args.n_envs, "n_steps": 128, "batch_size": 128 * args.n_envs * n_usvs}
    hp = resolve_hyperparams(args.method, env_id, conf=default_conf_path("dpomh_tuned"), hyperparams=rollout)
    config = HuntConfig.from_scenario(args.scenario, **hp.get("env_kwargs", {}))  # the recipe's world (memory)
    venv = make_vec_env(config, n_envs=args.n_envs, seed=args.seed)
    model = ALGOS[args.method].cls(env=venv, seed=args.seed, **algo_kwargs(hp))
    demo = collect(venv, HeuristicPolicy(config), args.steps)
    held_out = None
    if args.held_out:
        other = make_vec_env(config, n_envs=args.n_envs, seed=args.seed + 1_000_003)  # worlds the fit never saw
        held_out = collect(other, HeuristicPolicy(config), args.held_out)
        other.close()
    start_weights = copy.deepcopy(model.policy.state_dict())
    fit_kw = dict(epochs=args.epochs, batch_episodes=hp["pretrain"]["batch_episodes"], seed=args.seed)

    variants = {"padded": (False, False), "random": (False, True), "bucketed": (True, True)}  # bucket, skip
    rows: dict[str, list[dict[str, Any]]] = {name: [] for name in variants}
    for _ in range(args.repeats):
        for name, (bucket, skip) in variants.items():
            model.policy.load_state_dict(start_weights)
            cpu = time.process_time()
            history = fit(model.policy, demo, bucket=bucket, skip_padding=skip, **fit_kw)
            cpu_s = time.process_time() - cpu
            if held_out is not None:
                history.update({f"held_out_{k}": v for k, v in evaluate_bc(model.policy, held_out).items()})
            rows[name].append({"cpu_s_per_epoch": cpu_s / args.epochs, **history})
    venv.close()

    def mean(name: str, key: str) -> float:
        return sum(r[key] for r in rows[name]) / len(rows[name])

    print(
        f"{args.method}: {demo.n_transitions} transitions ({args.steps} steps x {demo.starts.shape[1]} slots),"
        f" {args.epochs} epochs"
    )
    held = " held-out bc / value" if held_out is not None else ""
    print(f"{'minibatches':<12} {'CPU s / epoch':>14} {'padded':>8} {'bc_loss':>9}{held}")
    for name in variants:
        line = (
            f"{name:<12} {mean(name, 'cpu_s_per_epoch'):>14.2f} {mean(name, 'padded_fraction'):>8.3f}"
            f" {mean(name, 'bc_loss'):>9.4f}"
        )
        if held_out is not None:
            line += f" {mean(name, 'held_out_bc_loss'):>9.4f} / {mean(name, 'held_out_value_loss'):.4f}"
        print(line)
    skip_ratio = mean("random", "cpu_s_per_epoch") / mean("padded", "cpu_s_per_epoch")
    ratio = mean("bucketed", "cpu_s_per_epoch") / mean("random", "cpu_s_per_epoch")
    print(f"padding skipped / encoded CPU time per epoch: {skip_ratio:.3f}")
    print(f"bucketed / random CPU time per epoch: {ratio:.3f}")
    write_results(
        args.out,
        settings=vars(args),
        transitions=demo.n_transitions,
        records=rows,
        cpu_ratio_skipped_over_padded=skip_ratio,
        cpu_ratio_bucketed_over_random=ratio,
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
