"""How well each features extractor can imitate the heuristic: held-out behaviour-cloning loss.

Records the heuristic on a scenario twice (training and held-out episodes, different seeds), then
fits the tuned recipe's network (``zoo_configs/dpomh_tuned.yml``: GRU 128, pre-RNN [128, 128]) with
each extractor on the training recording and reports, every ``--every`` epochs, the squared error
of the mean action against the heuristic's on the held-out recording
(:func:`usvhunt_sb3.imitation.evaluate_bc`, evaluation mode). A lower held-out loss means the
policy can represent more of what the heuristic does; it is measured on the teacher's own states
(DAgger's learner states are harder, see docs/results.md).

``--teachers`` takes heuristic specs (``heuristic``, ``heuristic:group_radius=2.5``, ...): each
teacher is recorded on the same seeds and fitted by every extractor, to tell a teacher that is
harder to imitate from one the network cannot represent.

Extractors: ``feb`` (the paper's), ``relational`` (the FEB with friend-evader relation columns,
:class:`~usvhunt_sb3.extractors.RelationalFEBExtractor`), ``feb_wide`` (embed_dim 64).

Usage::

    python benchmarks/imitation_capacity.py                                 # 12v6, 1,500 + 500 steps, 20 epochs
    python benchmarks/imitation_capacity.py --extractors feb,relational --dropout 0.1
    python benchmarks/imitation_capacity.py --extractors feb --teachers heuristic,heuristic:group_radius=2.5
    python benchmarks/imitation_capacity.py --scenario 3v1 --steps 40 --held-out-steps 20 --epochs 1 --every 1

Results: a table on stdout and a JSON record (``--out``, default ``results/imitation_capacity.json``).
"""

from __future__ import annotations

import argparse
import time
from typing import Any

from usvhunt_sb3.provenance import write_results

EXTRACTORS = ("feb", "relational", "feb_wide")


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark; see the module docstring.

    :param argv: command-line arguments (default: ``sys.argv``).
    :return: exit status.
    """
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenario", default="12v6", help="NvM (default: 12v6)")
    parser.add_argument("--extractors", default="feb,relational", help=f"comma-separated, of {', '.join(EXTRACTORS)}")
    parser.add_argument("--teachers", default="heuristic", help="comma-separated heuristic specs (default: heuristic)")
    parser.add_argument("--n-envs", type=int, default=4, help="world copies (default: 4)")
    parser.add_argument("--steps", type=int, default=1500, help="VecEnv steps of training play (default: 1500)")
    parser.add_argument("--held-out-steps", type=int, default=500, help="VecEnv steps of held-out play (default: 500)")
    parser.add_argument("--epochs", type=int, default=20, help="fit epochs (default: 20)")
    parser.add_argument("--every", type=int, default=5, help="evaluate every this many epochs (default: 5)")
    parser.add_argument("--dropout", type=float, default=0.1, help="FEB dropout of every extractor (default: 0.1)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the training play and the fits (default: 0)")
    parser.add_argument("--torch-threads", type=int, default=1, help="torch CPU threads (default: 1)")
    parser.add_argument("--out", default="results/imitation_capacity.json", help="JSON output")
    args = parser.parse_args(argv)
    names = [e.strip() for e in args.extractors.split(",") if e.strip()]
    unknown = sorted(set(names) - set(EXTRACTORS))
    if unknown or not names:
        parser.error(f"--extractors: unknown {unknown or names}; allowed: {', '.join(EXTRACTORS)}")
    for name in ("n_envs", "steps", "held_out_steps", "epochs", "every", "torch_threads"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    if not 0.0 <= args.dropout < 1.0:
        parser.error(f"--dropout must be in [0, 1), got {args.dropout}")
    from usvhunt_sb3.policies.scripted import parse_policy_specs

    try:
        teachers = parse_policy_specs(args.teachers)  # heuristics only: every value is a kwargs dict
    except ValueError as err:
        parser.error(f"--teachers: {err}")

    import torch as th

    from usvhunt_sb3.algos import DPOMHPPO
    from usvhunt_sb3.config import HuntConfig, parse_scenario
    from usvhunt_sb3.extractors import FEBExtractor, RelationalFEBExtractor
    from usvhunt_sb3.imitation import collect, evaluate_bc, fit
    from usvhunt_sb3.policies.scripted import HeuristicPolicy
    from usvhunt_sb3.vec_env import make_vec_env
    from usvhunt_sb3.zoo import algo_kwargs, default_conf_path, load_hyperparams

    th.set_num_threads(args.torch_threads)
    n_usvs, _ = parse_scenario(args.scenario)
    rollout = {"n_envs": args.n_envs, "n_steps": 128, "batch_size": 128 * args.n_envs * n_usvs}
    hp = load_hyperparams(default_conf_path("dpomh_tuned"), f"usv_hunt-{args.scenario}", overrides=rollout)
    config = HuntConfig.from_scenario(args.scenario, **hp.get("env_kwargs", {}))  # the recipe's world (memory)
    fit_kw = {k: hp["pretrain"][k] for k in ("batch_episodes", "learning_rate", "vf_coef")}
    choices: dict[str, tuple[type, dict[str, Any]]] = {
        "feb": (FEBExtractor, {"embed_dim": 32}),
        "relational": (RelationalFEBExtractor, {"embed_dim": 32}),
        "feb_wide": (FEBExtractor, {"embed_dim": 64}),
    }

    records, transitions = [], {}
    for teacher, teacher_kwargs in teachers.items():
        # The same seeds for every teacher: the worlds differ only by how the teacher plays them.
        venv = make_vec_env(config, n_envs=args.n_envs, seed=args.seed)
        train_demo = collect(venv, HeuristicPolicy(config, **teacher_kwargs), args.steps)
        held_env = make_vec_env(config, n_envs=args.n_envs, seed=args.seed + 10_000)
        held_out = collect(held_env, HeuristicPolicy(config, **teacher_kwargs), args.held_out_steps)
        held_env.close()
        transitions[teacher] = {"train": train_demo.n_transitions, "held_out": held_out.n_transitions}
        for name in names:
            cls, kwargs = choices[name]
            kw = algo_kwargs(hp)
            kw["policy_kwargs"] = {
                **kw["policy_kwargs"],
                "features_extractor_class": cls,
                "features_extractor_kwargs": {**kwargs, "dropout": args.dropout},
            }
            th.manual_seed(args.seed)
            model = DPOMHPPO(env=venv, seed=args.seed, **kw)
            cpu, done = time.process_time(), 0
            while done < args.epochs:
                chunk = min(args.every, args.epochs - done)
                history = fit(model.policy, train_demo, epochs=chunk, seed=args.seed + done, **fit_kw)
                done += chunk
                held = evaluate_bc(model.policy, held_out)
                record = {
                    "teacher": teacher,
                    "extractor": name,
                    "epochs": done,
                    "train_bc_loss": history["bc_loss"],
                    "held_out_bc_loss": held["bc_loss"],
                    "held_out_value_loss": held["value_loss"],
                    "cpu_s": time.process_time() - cpu,
                }
                records.append(record)
                print(
                    f"{teacher} / {name:<11} epochs {done:>3}: train BC {history['bc_loss']:.4f}, held-out BC "
                    f"{held['bc_loss']:.4f}, CPU {record['cpu_s']:.0f} s",
                    flush=True,
                )
        venv.close()
    for teacher, counts in transitions.items():
        print(f"\n{teacher}: {counts['train']} training / {counts['held_out']} held-out transitions")
    epochs = sorted({r["epochs"] for r in records})
    width = max(len(f"{t} / {n}") for t in teachers for n in names) + 2
    print(f"{'held-out BC':<{width}}" + "".join(f"{e:>9}" for e in epochs))
    for teacher in teachers:
        for name in names:
            row = {
                r["epochs"]: r["held_out_bc_loss"] for r in records if (r["teacher"], r["extractor"]) == (teacher, name)
            }
            print(f"{teacher + ' / ' + name:<{width}}" + "".join(f"{row[e]:>9.4f}" for e in epochs))
    write_results(
        args.out,
        settings=vars(args),
        transitions=transitions,
        teachers=teachers,
        records=records,
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
