r"""Where do two teachers disagree? Their actions on the states that a player visits.

A student fine-tuned with a behaviour-cloning term (``bc_coef``) sees the teacher's labels only on
its own states. This script plays a world with each ``--players`` entry (a heuristic spec, a
checkpoint or ``pretrained``) and, at every observation of every USV, asks each ``--teachers``
heuristic for its action. It reports, per player, the mean squared difference between the first
two teachers' actions (summed over the two action components, as the BC loss of
:func:`usvhunt_sb3.imitation.fit` is) and, for a learned player, its own mean action's squared
error against each teacher (its deterministic action, clipped to [-1, 1] as the world applies
it: the BC loss of the player on its own states). It also reports what the world makes of the
actions: the commanded speed ``min(1, |a|)`` (as a share of v_max) of the player and of each
teacher on the same states, and the cosine between the player's and each teacher's heading (a
student that is unsure of the heading averages it, and its speed command shrinks)::

    python benchmarks/teacher_disagreement.py                       # 12v6; players: both heuristics, pretrained
    python benchmarks/teacher_disagreement.py --players pretrained,logs/run/model.zip --steps 500
    python benchmarks/teacher_disagreement.py --scenario 3v1 --steps 20 --players heuristic

Results: a table on stdout and a JSON record (``--out``, default
``results/teacher_disagreement.json``). All players play the same seeds.
"""

from __future__ import annotations

import argparse
from typing import Any

import numpy as np

from usvhunt_sb3.provenance import write_results


def disagreement(venv: Any, player: Any, teachers: list[Any], steps: int, model: Any | None = None) -> dict[str, Any]:
    """Play ``steps`` VecEnv steps and compare the teachers' actions at every observation.

    :param venv: a VecEnv of :func:`~usvhunt_sb3.vec_env.make_vec_env` (reset here).
    :param player: the heuristic that acts (ignored when ``model`` is given).
    :param teachers: heuristics (``teacher(actor_obs, episode_start=...)``) that only label.
    :param steps: VecEnv steps.
    :param model: a recurrent SB3 model that acts (deterministic) instead of ``player``.
    :return: ``pair_sq`` (mean squared difference of teachers 0 and 1, None with one teacher),
        ``player_sq`` (per teacher, the acting policy's squared error against it), ``player_speed``
        and ``teacher_speed`` (mean commanded speed ``min(1, |a|)``, the latter per teacher),
        ``player_cos`` (per teacher, the mean cosine between the two headings; 1 for a zero
        action) and ``transitions``.
    """
    from usvhunt_sb3.contract import is_critic_key

    obs = venv.reset()
    for t in [player, *teachers]:
        if hasattr(t, "reset"):
            t.reset()
    start = np.ones(venv.num_envs, dtype=bool)
    state = None
    pair, own = [], [[] for _ in teachers]
    speed, teacher_speed, cos = [], [[] for _ in teachers], [[] for _ in teachers]
    for _ in range(steps):
        actor = {k: v for k, v in obs.items() if not is_critic_key(k)}
        labels = [np.asarray(t(actor, episode_start=start)) for t in teachers]
        if model is None:
            act = np.asarray(player(actor, episode_start=start))
        else:
            act, state = model.predict(obs, state=state, episode_start=start, deterministic=True)
            act = np.clip(np.asarray(act), -1.0, 1.0)  # the env clips too
        if len(labels) > 1:
            pair.append(((labels[0] - labels[1]) ** 2).sum(-1))
        norm = np.linalg.norm(act, axis=-1)
        speed.append(np.minimum(norm, 1.0))
        for k, label in enumerate(labels):
            own[k].append(((act - label) ** 2).sum(-1))
            label_norm = np.linalg.norm(label, axis=-1)
            teacher_speed[k].append(np.minimum(label_norm, 1.0))
            both = norm * label_norm
            # A zero action has no heading: count it as agreeing rather than dividing by zero.
            cos[k].append(np.where(both > 1e-9, (act * label).sum(-1) / np.maximum(both, 1e-9), 1.0))
        obs, _, done, _ = venv.step(act)
        start = np.asarray(done, dtype=bool)
    return {
        "pair_sq": float(np.mean(pair)) if pair else None,
        "player_sq": [float(np.mean(o)) for o in own],
        "player_speed": float(np.mean(speed)),
        "teacher_speed": [float(np.mean(v)) for v in teacher_speed],
        "player_cos": [float(np.mean(c)) for c in cos],
        "transitions": steps * venv.num_envs,
    }


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark; see the module docstring.

    :param argv: command-line arguments (default: ``sys.argv``).
    :return: exit status.
    """
    from usvhunt_sb3.policies.scripted import parse_policy_specs

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenario", default="12v6", help="NvM (default: 12v6)")
    parser.add_argument(
        "--teachers",
        default="heuristic,heuristic:group_radius=2.5",
        help="comma-separated heuristic specs that label (default: today's and the old heuristic)",
    )
    parser.add_argument(
        "--players",
        default="heuristic,heuristic:group_radius=2.5,pretrained",
        help="comma-separated: heuristic specs, checkpoint paths or pretrained",
    )
    parser.add_argument("--n-envs", type=int, default=4, help="world copies (default: 4)")
    parser.add_argument("--steps", type=int, default=1000, help="VecEnv steps per player (default: 1000)")
    parser.add_argument("--seed", type=int, default=20000, help="seed of the worlds (default: 20000)")
    parser.add_argument("--torch-threads", type=int, default=1, help="torch.set_num_threads (default: %(default)s)")
    parser.add_argument("--out", default="results/teacher_disagreement.json", help="JSON output")
    args = parser.parse_args(argv)
    for name in ("n_envs", "steps", "torch_threads"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    if args.seed < 0:
        parser.error(f"--seed must be >= 0, got {args.seed}")

    try:
        teachers = parse_policy_specs(args.teachers)
    except ValueError as err:
        parser.error(f"--teachers: {err}")
    try:
        players = parse_policy_specs(args.players, names=("pretrained",), paths=True)
    except ValueError as err:
        parser.error(f"--players: {err}")

    import torch

    from usvhunt_sb3.config import HuntConfig
    from usvhunt_sb3.evaluation import load_model, observes_evader_memory

    torch.set_num_threads(args.torch_threads)
    from usvhunt_sb3.policies.scripted import HeuristicPolicy
    from usvhunt_sb3.pretrained import pretrained_path
    from usvhunt_sb3.vec_env import make_vec_env

    config = HuntConfig.from_scenario(args.scenario)
    names = list(teachers)
    records = []
    for name, kwargs in players.items():
        labelers = [HeuristicPolicy(config, **teachers[t]) for t in names]
        if kwargs is not None:
            venv = make_vec_env(config, n_envs=args.n_envs, seed=args.seed)
            result = disagreement(venv, HeuristicPolicy(config, **kwargs), labelers, args.steps)
        else:
            model = load_model(pretrained_path() if name == "pretrained" else name, config)
            memory = observes_evader_memory(model.observation_space)  # the world it was trained in
            venv = make_vec_env(config.replace(evader_memory=memory), n_envs=args.n_envs, seed=args.seed)
            result = disagreement(venv, None, labelers, args.steps, model=model)
        venv.close()
        records.append({"player": name, **result, "teachers": names})
        own = ", ".join(f"vs {t} {v:.4f}" for t, v in zip(names, result["player_sq"], strict=True))
        pair = "" if result["pair_sq"] is None else f"teachers {names[0]} vs {names[1]} {result['pair_sq']:.4f}; "
        speeds = ", ".join(f"{t} {v:.3f}" for t, v in zip(names, result["teacher_speed"], strict=True))
        cos = ", ".join(f"{t} {v:.3f}" for t, v in zip(names, result["player_cos"], strict=True))
        print(f"{name}: {pair}player {own} ({result['transitions']} transitions)", flush=True)
        print(f"  speed command: player {result['player_speed']:.3f}, {speeds}; heading cosine: {cos}", flush=True)
    write_results(args.out, settings=vars(args), records=records)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
