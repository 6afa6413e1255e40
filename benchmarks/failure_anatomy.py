r"""Why do episodes fail? Evaders lost from view against rings that never close.

Plays ``--episodes`` episodes with each ``--policies`` entry (a heuristic spec, a checkpoint or
``pretrained``; deterministic) on the same seeds and, at every step, records for every evader still
free whether it is within ``d_obs`` of an active USV (in someone's view) and how many active USVs
are within ``d_cap`` of it, and the speed ``min(1, |a|)`` (share of v_max) that each active USV
commands, apart for USVs that see no evader ("blind") and those that see one::

    python benchmarks/failure_anatomy.py                          # 12v6: heuristic and pretrained
    python benchmarks/failure_anatomy.py --policies pretrained,logs/run/model.zip --episodes 100
    python benchmarks/failure_anatomy.py --scenario 3v1 --episodes 2 --policies heuristic

Per policy it reports the success rate and, over the evaders still free when a failed episode
ends: how many there are per failure, the share that is *lost* (in nobody's view for more than
half of the episode's last 100 s), the share of the episode they spent in someone's view, the
time they were last seen, and for the others (*in view*) the mean number of USVs within d_cap and
the share of the last 100 s with at least n_req of them (a ring could close); and, at the last step
of a failed episode, how many active USVs have no free evader in view (*away*) and their median
distance to the nearest free one; the share of failed episodes in which every active USV is away;
and how far the free evaders are from where the fleet started and from where it is. A model trained with
the evader memory (``HuntConfig.evader_memory``) plays in a world that gives it. In a world with the
memory it also counts, over active USV-steps, the share whose memory holds a *ghost* (a captured
evader not yet forgotten: one captured out of the USV's view, or beyond 0.9 d_obs, is still
dead-reckoned on), and over blind USV-steps the share with an empty memory set (nothing to follow)
and the commanded speed there. ``--guard`` and ``--handover`` apply to learned models only.

``--env-kwargs KEY=VALUE ...`` changes the world (e.g. ``evader_memory=true share_captures=true``);
``--guard R [--guard-horizon T] [--guard-sparse R:T:K]`` adds the separation guard to learned
models, and ``--handover K [--handover-heuristic SPEC]`` then the hunt handover (the heuristic's
action for a USV that sees an evader and fewer than K friends), as in
``benchmarks/heuristic_oracle.py``::

    python benchmarks/failure_anatomy.py --failures 6 --seed-base 230000 --guard 150 --guard-sparse 50:10:11 \\
        --policies heuristic:observed_memory=1:own_memory=0,logs/run/model.zip \\
        --env-kwargs evader_memory=true share_captures=true
    python benchmarks/failure_anatomy.py --failures 6 --policies pretrained --guard 150 --guard-sparse 50:10:11 \\
        --handover 11

Results: a table on stdout and a JSON record (``--out``, default ``results/failure_anatomy.json``).
"""

from __future__ import annotations

import argparse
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
from usvhunt_sb3.policies.guard import add_separation_guard, guard_label
from usvhunt_sb3.policies.handover import add_hunt_handover, handover_label
from usvhunt_sb3.provenance import write_results

#: Seconds at the end of a failed episode over which "lost" and the ring counts are judged.
WINDOW_S = 100.0


def anatomy(policy: Any, config: HuntConfig, seeds: list[int], progress: str | None = None) -> dict[str, Any]:
    """Play one episode per seed and dissect the failures.

    :param policy: what :func:`usvhunt_sb3.evaluation.evaluate` accepts (a heuristic, a model, a path).
    :param config: the world's :class:`~usvhunt_sb3.config.HuntConfig`.
    :param seeds: episode seeds.
    :param progress: with a label, a tqdm bar over the episodes; None: none.
    :return: ``success_rate``, ``failures``, ``free_per_failure``, ``lost_share``, ``seen_share``,
        ``last_seen_s`` (mean over lost evaders), ``hunters_in_view`` and ``ring_possible_share``
        (over evaders in view), ``blind_speed``, ``sighted_speed``, ``blind_share`` (of active
        USV-steps), ``ghost_share`` (of active USV-steps), ``blind_empty_share`` and
        ``blind_empty_speed`` (of blind USV-steps; None in a world without the memory, or
        with no such step), ``away_per_failure`` and ``away_distance_m`` (at the last step of failed
        episodes: active USVs with no free evader within d_obs, and their median distance to the
        nearest free one), ``all_away_share`` (of failed episodes: every active USV is away), the
        mean distance of the free evaders at the end from the fleet's centre at the start
        (``free_from_start_m``) and from the active USVs' centre (``free_from_fleet_m``), and
        ``episodes`` (per-episode records).
    """
    from usvhunt_sb3.envs.usv_hunt import USVHuntEnv
    from usvhunt_sb3.evaluation import _Actor
    from usvhunt_sb3.policies.scripted import stack_observations

    actor = _Actor(policy, config, deterministic=True, seed=seeds[0])
    config = actor.world_config(config)
    env = USVHuntEnv(config)
    actor.check_space(env)
    agents = env.possible_agents
    window = int(round(WINDOW_S / config.dt))
    blind_speed, sighted_speed = [], []
    memory = config.evader_memory
    ghosts, blind_empty, empty_speed = [], [], []  # per active USV-step; per blind one; speeds when empty
    episodes, free, away = [], [], []
    iterator: Any = seeds
    if progress is not None:
        from tqdm.auto import tqdm

        iterator = tqdm(seeds, desc=progress, unit="episode")
    for seed in iterator:
        obs, _ = env.reset(seed=seed)
        start_centre = env.usv.xy.mean(axis=0).copy()
        actor.reset(seed)
        start = np.ones(len(agents), dtype=bool)
        in_view, hunters = [], []
        while True:
            batch = stack_observations(obs, agents)
            act = np.clip(actor.act(batch, start), -1.0, 1.0)
            start[:] = False
            active = env.usv_active.copy()
            blind = batch["evaders_mask"].sum(axis=1) == 0
            speed = np.minimum(np.hypot(act[:, 0], act[:, 1]), 1.0)
            blind_speed.append(speed[active & blind])
            sighted_speed.append(speed[active & ~blind])
            if memory:  # what the USV's memory set holds now, before the step
                ghosts.append((env._mem_ok & env.captured[None, :]).any(axis=1)[active])
                empty = batch["evader_memory_mask"].sum(axis=1) == 0
                blind_empty.append(empty[active & blind])
                empty_speed.append(speed[active & blind & empty])
            obs, _, term, trunc, infos = env.step({a: act[i] for i, a in enumerate(agents)})
            xy = env.usv.xy[env.usv_active]
            d = np.hypot(*(xy[:, None, :] - env.evader.xy[None]).transpose(2, 0, 1))  # (active, M)
            in_view.append((d < config.d_obs).any(axis=0) if len(xy) else np.zeros(config.n_evaders, bool))
            hunters.append((d < env._d_cap).sum(axis=0))
            if any(term.values()) or any(trunc.values()):
                info = infos[agents[0]]
                break
        record = {"seed": seed, "is_success": bool(info["is_success"]), "captures": int(info["captures"])}
        if not record["is_success"]:
            # At the last step: the active USVs with no free evader in view, and how far they are.
            xy, ev_xy = env.usv.xy[env.usv_active], env.evader.xy[~env.captured]
            nearest = np.hypot(*(xy[:, None, :] - ev_xy[None]).transpose(2, 0, 1)).min(axis=1)
            away.append(nearest[nearest >= config.d_obs])
            record["all_away"] = bool(len(xy) and (nearest >= config.d_obs).all())
            # Where the free evaders are: from the fleet's centre at the start, and from the active USVs'.
            record["free_from_start_m"] = np.hypot(*(ev_xy - start_centre).T).tolist()
            if len(xy):
                record["free_from_fleet_m"] = np.hypot(*(ev_xy - xy.mean(axis=0)).T).tolist()
            seen, count = np.array(in_view), np.array(hunters)
            for j in np.flatnonzero(~env.captured):
                tail = seen[-window:, j]
                sighted = np.flatnonzero(seen[:, j])
                free.append(
                    {
                        "seed": seed,
                        "lost": bool(tail.mean() <= 0.5),
                        "seen_share": float(seen[:, j].mean()),
                        "last_seen_s": float((sighted[-1] + 1) * config.dt) if len(sighted) else None,
                        "hunters": float(count[-window:, j].mean()),
                        "ring_possible": float((count[-window:, j] >= config.n_required).mean()),
                    }
                )
        episodes.append(record)
    env.close()
    failures = sum(not r["is_success"] for r in episodes)
    lost = [f for f in free if f["lost"]]
    kept = [f for f in free if not f["lost"]]
    blind = np.concatenate(blind_speed)
    sighted = np.concatenate(sighted_speed)

    def mean(values: list[float]) -> float | None:
        return float(np.mean(values)) if values else None

    def pooled(chunks: list[np.ndarray]) -> float | None:
        joined = np.concatenate(chunks) if chunks else np.zeros(0)
        return float(joined.mean()) if joined.size else None

    return {
        "success_rate": float(np.mean([r["is_success"] for r in episodes])),
        "failures": failures,
        "free_per_failure": len(free) / failures if failures else None,
        "lost_share": len(lost) / len(free) if free else None,
        "seen_share": mean([f["seen_share"] for f in free]),
        "last_seen_s": mean([f["last_seen_s"] for f in lost if f["last_seen_s"] is not None]),
        "hunters_in_view": mean([f["hunters"] for f in kept]),
        "ring_possible_share": mean([f["ring_possible"] for f in kept]),
        "blind_speed": float(blind.mean()) if blind.size else None,
        "sighted_speed": float(sighted.mean()) if sighted.size else None,
        "blind_share": blind.size / max(blind.size + sighted.size, 1),
        "ghost_share": pooled(ghosts),
        "blind_empty_share": pooled(blind_empty),
        "blind_empty_speed": pooled(empty_speed),
        "away_per_failure": sum(len(a) for a in away) / failures if failures else None,
        "away_distance_m": float(np.median(np.concatenate(away))) if away and sum(map(len, away)) else None,
        "all_away_share": mean([float(r["all_away"]) for r in episodes if "all_away" in r]),
        "free_from_start_m": mean([d for r in episodes for d in r.get("free_from_start_m", [])]),
        "free_from_fleet_m": mean([d for r in episodes for d in r.get("free_from_fleet_m", [])]),
        "free_evaders": free,
        "episodes": episodes,
    }


def _fmt(value: float | None, spec: str = ".2f") -> str:
    return "-" if value is None else format(value, spec)


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark; see the module docstring.

    :param argv: command-line arguments (default: ``sys.argv``).
    :return: exit status.
    """
    from usvhunt_sb3.policies.scripted import parse_policy_specs

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenario", default="12v6", help="NvM (default: 12v6)")
    parser.add_argument(
        "--policies", default="heuristic,pretrained", help="comma-separated: heuristic specs, checkpoints or pretrained"
    )
    parser.add_argument("--episodes", type=int, default=100, help="episodes per policy (default: 100)")
    parser.add_argument("--seed-base", type=int, default=20000, help="first seed (default: 20000)")
    parser.add_argument("--failures", type=int, default=0, help="USVs failing, one every 15 s (default: 0)")
    add_world_arguments(parser)
    add_guard_arguments(parser)
    add_handover_arguments(parser)
    parser.add_argument("--torch-threads", type=int, default=1, help="torch.set_num_threads (default: %(default)s)")
    parser.add_argument("--out", default="results/failure_anatomy.json", help="JSON output")
    parser.add_argument(
        "--progress", action=argparse.BooleanOptionalAction, default=True, help="a bar per policy (default: on)"
    )
    args = parser.parse_args(argv)
    for name in ("episodes", "torch_threads"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    for name in ("seed_base", "failures"):
        if getattr(args, name) < 0:
            parser.error(f"--{name.replace('_', '-')} must be >= 0, got {getattr(args, name)}")
    try:
        policies = parse_policy_specs(args.policies, names=("pretrained",), paths=True)
    except ValueError as err:
        parser.error(f"--policies: {err}")
    learned = any(kwargs is None for kwargs in policies.values())
    owners = {"n_usvs": "--scenario", "n_evaders": "--scenario", "max_failures": "--failures"}
    env_kwargs = parse_world_and_guard(parser, args, owners, learned=learned)
    handover_kwargs = parse_handover(parser, args, learned=learned)

    import torch

    from usvhunt_sb3.evaluation import load_model
    from usvhunt_sb3.policies.scripted import HeuristicPolicy
    from usvhunt_sb3.pretrained import pretrained_path

    torch.set_num_threads(args.torch_threads)
    try:
        config = HuntConfig.from_scenario(args.scenario, max_failures=args.failures, **env_kwargs)
    except (TypeError, ValueError) as err:
        parser.error(f"--scenario / --env-kwargs: {err}")
    seeds = [args.seed_base + k for k in range(args.episodes)]
    players: dict[str, Any] = {}  # every policy built and checked against the world before any episode
    for name, kwargs in policies.items():
        try:
            if kwargs is not None:
                players[name] = HeuristicPolicy(config, **kwargs)
                continue
            # load_model also refuses a world the model cannot observe (e.g. a relay world without memory).
            model = load_model(pretrained_path() if name == "pretrained" else name, config)
        except (TypeError, ValueError, FileNotFoundError) as err:
            parser.error(f"--policies {name}: {err}")
        if args.guard is not None:
            model = add_separation_guard(model, config, args.guard, args.guard_horizon, args.guard_sparse)
            name += "+" + guard_label(args.guard, args.guard_horizon, args.guard_sparse)
        if handover_kwargs is not None:
            model = add_hunt_handover(model, config, args.handover, HeuristicPolicy(config, **handover_kwargs))
            name += "+" + handover_label(args.handover)
            if args.handover_heuristic != "heuristic":
                name += "(" + args.handover_heuristic + ")"
        players[name] = model
    records = []
    print(
        "policy | success | failures | free/failure | lost | seen | last seen (s) | hunters | ring possible | "
        "blind speed | sighted speed | blind share | ghosts | blind, memory empty | speed there | "
        "USVs away at the end | their distance (m) | all away | free evader from start (m) | from the fleet (m)",
        flush=True,
    )
    for name, policy in players.items():
        result = anatomy(policy, config, seeds, progress=name if args.progress else None)
        record = {"policy": name, **result}
        if hasattr(policy, "handover"):
            record["handover_share"] = policy.handover.share
        records.append(record)
        r = result
        print(
            f"{name} | {r['success_rate']:.2f} | {r['failures']} | {_fmt(r['free_per_failure'])} | "
            f"{_fmt(r['lost_share'])} | {_fmt(r['seen_share'])} | {_fmt(r['last_seen_s'], '.0f')} | "
            f"{_fmt(r['hunters_in_view'])} | {_fmt(r['ring_possible_share'])} | {_fmt(r['blind_speed'])} | "
            f"{_fmt(r['sighted_speed'])} | {r['blind_share']:.2f} | {_fmt(r['ghost_share'])} | "
            f"{_fmt(r['blind_empty_share'])} | {_fmt(r['blind_empty_speed'])} | {_fmt(r['away_per_failure'])} | "
            f"{_fmt(r['away_distance_m'], '.0f')} | {_fmt(r['all_away_share'])} | "
            f"{_fmt(r['free_from_start_m'], '.0f')} | {_fmt(r['free_from_fleet_m'], '.0f')}",
            flush=True,
        )
    write_results(args.out, settings=vars(args), records=records)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
