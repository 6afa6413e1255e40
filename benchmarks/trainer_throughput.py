"""Trainer throughput: agent-steps per second of a full ``learn()`` for DPOMHPPO and its references.

Side by side, in one run, on one scenario (default 12v6), with the same VecEnv, ``n_steps``,
``batch_size``, ``n_epochs`` (default: those of ``zoo_configs/dpomh.yml``) and FEB features extractor:

==================  =============================================================================
method              model
==================  =============================================================================
``recurrent_ppo``   stock ``sb3_contrib.RecurrentPPO("MultiInputLstmPolicy")``, FEB extractor
``dpomh_ppo_gru``   ``DPOMHPPO("DPOMHPolicy", rnn_type="gru")`` (the paper's)
``dpomh_ppo_lstm``  ``DPOMHPPO("DPOMHPolicy", rnn_type="lstm")``
``ppo``             ``stable_baselines3.PPO("MultiInputPolicy")``, FEB extractor (no recurrence)
==================  =============================================================================

Targets: DPOMHPPO >= 5x stock RecurrentPPO, and within 2x of plain PPO. The ratios are printed
from wall time and from process CPU time (the latter is steadier on a shared machine; torch runs
with ``--torch-threads`` threads, default 1).

Usage::

    python benchmarks/trainer_throughput.py                     # zoo hyperparameters, 2 rollouts each
    python benchmarks/trainer_throughput.py --t-max 64          # short episodes: starts in every rollout
    python benchmarks/trainer_throughput.py --quick             # smoke run
    python benchmarks/trainer_throughput.py --profile           # + pyinstrument of DPOMHPPO (gru)

Results: a table on stdout and JSON records (``--out``, default ``results/trainer_throughput.json``).
"""

from __future__ import annotations

import argparse
import pathlib
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from usvhunt_sb3.provenance import write_results

METHODS = ("recurrent_ppo", "dpomh_ppo_gru", "dpomh_ppo_lstm", "ppo")
HIDDEN = 128  # RNN width of every recurrent method (DPOMHPolicy's default)


def build_model(method: str, env: Any, n_steps: int, batch_size: int, n_epochs: int, seed: int) -> Any:
    """The model of ``method`` on ``env`` (see the module docstring).

    :param method: one of :data:`METHODS`.
    :param env: the VecEnv.
    :param n_steps: rollout length per slot.
    :param batch_size: minibatch size.
    :param n_epochs: epochs per rollout.
    :param seed: seed.
    :return: an unfitted SB3 model.
    """
    from sb3_contrib import RecurrentPPO
    from stable_baselines3 import PPO

    from usvhunt_sb3.algos import DPOMHPPO
    from usvhunt_sb3.extractors.feb import FEBExtractor

    # Every episode in ep_info_buffer (SB3 keeps the last 100 slot-episodes by default, a few worlds'):
    # the episode count and means of the JSON are over all of the run's episodes.
    common = dict(n_steps=n_steps, batch_size=batch_size, n_epochs=n_epochs, seed=seed, stats_window_size=ALL_EPISODES)
    # Separate actor/critic extractors everywhere, as DPOMHPolicy has them.
    feb = dict(features_extractor_class=FEBExtractor, share_features_extractor=False)
    if method == "recurrent_ppo":
        return RecurrentPPO("MultiInputLstmPolicy", env, policy_kwargs=dict(**feb, lstm_hidden_size=HIDDEN), **common)
    if method in ("dpomh_ppo_gru", "dpomh_ppo_lstm"):
        rnn = method.rsplit("_", 1)[1]
        return DPOMHPPO("DPOMHPolicy", env, policy_kwargs=dict(rnn_type=rnn, lstm_hidden_size=HIDDEN), **common)
    if method == "ppo":
        return PPO("MultiInputPolicy", env, policy_kwargs=dict(**feb, net_arch=[HIDDEN, HIDDEN]), **common)
    raise ValueError(f"unknown method {method!r}; allowed: {list(METHODS)}")


#: ``stats_window_size`` that keeps every slot-episode of a benchmark run.
ALL_EPISODES = 10**9


def _episode_metrics(model: Any, agents_per_world: int) -> dict[str, Any]:
    # ep_info_buffer holds one entry per agent slot; a world's slots share their values.
    infos = list(model.ep_info_buffer)
    if not infos:
        return {"episodes": 0}
    mean = {k: float(np.mean([i[k] for i in infos])) for k in ("is_success", "completion_time", "captures")}
    return {
        "episodes": len(infos) // agents_per_world,
        "success_rate": mean["is_success"],
        "completion_time_s": mean["completion_time"],
        "reward_per_step": float(np.mean([i["reward_per_step"] for i in infos])),
        "collisions_per_episode": float(np.mean([i["collisions_total"] for i in infos])),
    }


def time_method(
    method: str,
    scenario: str,
    timesteps: int,
    n_envs: int,
    n_steps: int,
    batch_size: int,
    n_epochs: int,
    seed: int,
    t_max: float | None = None,
    wrap_learn: Callable[[Callable[[], Any]], Any] | None = None,
) -> dict[str, Any]:
    """Time ``learn(timesteps)`` of one method (model construction is not timed).

    :param method: one of :data:`METHODS`.
    :param scenario: e.g. ``"12v6"``.
    :param timesteps: learn budget in agent-steps.
    :param n_envs: world copies.
    :param n_steps: rollout length per slot.
    :param batch_size: minibatch size.
    :param n_epochs: epochs per rollout.
    :param seed: seed.
    :param t_max: episode time limit (s); None keeps the scenario's.
    :param wrap_learn: optional wrapper around the learn call (e.g. a profiler).
    :return: a result record.
    """
    from usvhunt_sb3.vec_env import make_vec_env

    overrides = {} if t_max is None else {"t_max": t_max}
    env = make_vec_env(scenario, n_envs=n_envs, seed=seed, **overrides)
    model = build_model(method, env, n_steps, batch_size, n_epochs, seed)
    start, cpu_start = time.perf_counter(), time.process_time()
    if wrap_learn is None:
        model.learn(timesteps)
    else:
        wrap_learn(lambda: model.learn(timesteps))
    elapsed, cpu = time.perf_counter() - start, time.process_time() - cpu_start
    steps = model.num_timesteps
    env.close()
    record: dict[str, Any] = {
        "method": method,
        "scenario": scenario,
        "seed": seed,
        "timesteps": steps,
        "episodes": 0,
        "success_rate": None,
        "completion_time_s": None,
        "reward_per_step": None,
        "collisions_per_episode": None,
    }
    record.update(_episode_metrics(model, env.num_envs // n_envs))
    record.update(
        n_envs=n_envs,
        slots=env.num_envs,
        t_max=env.hunt_envs[0].config.t_max,
        n_steps=n_steps,
        batch_size=batch_size,
        n_epochs=n_epochs,
        seconds=elapsed,
        cpu_seconds=cpu,
        agent_steps_per_s=steps / elapsed,
        cpu_agent_steps_per_s=steps / cpu,
        n_params=sum(p.numel() for p in model.policy.parameters()),
    )
    return record


def ratios(records: list[dict[str, Any]]) -> dict[str, float]:
    """Throughput ratios of DPOMHPPO over the references (wall and CPU).

    :param records: records of :func:`time_method`.
    :return: e.g. ``{"dpomh_ppo_gru/recurrent_ppo": 6.1, "dpomh_ppo_gru/recurrent_ppo (cpu)": 6.3, ...}``.
    """
    by = {r["method"]: r for r in records}
    out: dict[str, float] = {}
    for mine in ("dpomh_ppo_gru", "dpomh_ppo_lstm"):
        for ref in ("recurrent_ppo", "ppo"):
            if mine in by and ref in by:
                out[f"{mine}/{ref}"] = by[mine]["agent_steps_per_s"] / by[ref]["agent_steps_per_s"]
                out[f"{mine}/{ref} (cpu)"] = by[mine]["cpu_agent_steps_per_s"] / by[ref]["cpu_agent_steps_per_s"]
    return out


def print_table(records: list[dict[str, Any]], ratio: dict[str, float]) -> None:
    """Print the records and the ratios.

    :param records: records of :func:`time_method`.
    :param ratio: output of :func:`ratios`.
    """
    from rich.console import Console
    from rich.table import Table

    r0 = records[0]
    title = (
        f"trainer throughput, {r0['scenario']} ({r0['slots']} slots, t_max={r0['t_max']:g}, n_steps={r0['n_steps']}, "
        f"batch={r0['batch_size']}, epochs={r0['n_epochs']})"
    )
    table = Table(title=title)
    for h in ("method", "agent-steps", "wall s", "agent-steps/s", "cpu s", "agent-steps/cpu-s", "params"):
        table.add_column(h, justify="right")
    for r in records:
        table.add_row(
            r["method"],
            str(r["timesteps"]),
            f"{r['seconds']:.1f}",
            f"{r['agent_steps_per_s']:,.0f}",
            f"{r['cpu_seconds']:.1f}",
            f"{r['cpu_agent_steps_per_s']:,.0f}",
            f"{r['n_params']:,}",
        )
    console = Console(width=max(Console().width, 110))
    console.print(table)
    targets = {"recurrent_ppo": ">= 5", "ppo": ">= 0.5"}
    for key, value in ratio.items():
        ref = key.split("/")[1].split(" ")[0]
        console.print(f"  {key:34s} {value:6.2f}x   (target {targets[ref]})")


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark.

    :param argv: command-line arguments (default: ``sys.argv[1:]``).
    :return: exit status.
    """
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawTextHelpFormatter
    )
    parser.add_argument("--scenario", default="12v6", help="scenario NvM (default: %(default)s)")
    parser.add_argument("--methods", nargs="+", choices=METHODS, default=list(METHODS), help="methods to time")
    # Defaults: zoo_configs/dpomh.yml's `default` section; two rollouts per method.
    parser.add_argument(
        "--timesteps", type=int, default=12288, help="learn() agent-steps per method (default: %(default)s)"
    )
    parser.add_argument("--n-envs", type=int, default=4, help="world copies (default: %(default)s)")
    parser.add_argument("--n-steps", type=int, default=128, help="rollout length per slot (default: %(default)s)")
    parser.add_argument("--batch-size", type=int, default=1024, help="minibatch size (default: %(default)s)")
    parser.add_argument("--n-epochs", type=int, default=5, help="epochs per rollout (default: %(default)s)")
    parser.add_argument("--seed", type=int, default=0, help="seed (default: %(default)s)")
    parser.add_argument(
        "--t-max",
        type=float,
        default=None,
        help="episode time limit (s), default: the scenario's (400). Stock RecurrentPPO loops over time steps\n"
        "only in minibatches that contain an episode start, so its speed depends on episode length",
    )
    parser.add_argument("--torch-threads", type=int, default=1, help="torch.set_num_threads (default: %(default)s)")
    parser.add_argument("--profile", action="store_true", help="pyinstrument profile of DPOMHPPO (gru) learn()")
    parser.add_argument(
        "--no-warmup", dest="warmup", action="store_false", help="skip the untimed tiny learn() of every method"
    )
    parser.add_argument(
        "--out", type=pathlib.Path, default=pathlib.Path("results/trainer_throughput.json"), help="JSON output path"
    )
    parser.add_argument("--quick", action="store_true", help="tiny smoke run (6v3, a few steps, 1 epoch)")
    args = parser.parse_args(argv)
    if args.quick:
        args.scenario, args.timesteps, args.n_steps, args.batch_size, args.n_epochs = "6v3", 48, 8, 24, 1
    for name in ("timesteps", "n_envs", "n_steps", "batch_size", "n_epochs", "torch_threads"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be >= 1")

    import torch

    torch.set_num_threads(args.torch_threads)
    hp = (
        args.scenario,
        args.timesteps,
        args.n_envs,
        args.n_steps,
        args.batch_size,
        args.n_epochs,
        args.seed,
        args.t_max,
    )
    if args.warmup:  # imports and first-call costs of torch/SB3 would otherwise land on the first method
        from usvhunt_sb3.config import parse_scenario

        slots = parse_scenario(args.scenario)[0] * args.n_envs
        for method in args.methods:  # one 4-step rollout, one minibatch
            time_method(method, args.scenario, 4 * slots, args.n_envs, 4, 4 * slots, 1, args.seed, args.t_max)
    records = []
    for method in args.methods:
        records.append(time_method(method, *hp))
        print(f"{method}: {records[-1]['agent_steps_per_s']:,.0f} agent-steps/s", flush=True)
    ratio = ratios(records)
    print_table(records, ratio)

    profile_text = None
    if args.profile:
        from pyinstrument import Profiler

        profiler = Profiler(interval=0.001)

        def profiled(learn: Callable[[], Any]) -> None:
            profiler.start()
            try:
                learn()
            finally:
                profiler.stop()

        time_method("dpomh_ppo_gru", *hp, wrap_learn=profiled)
        profile_text = profiler.output_text(unicode=False, color=False)
        print(profile_text)

    write_results(args.out, records=records, ratios=ratio, profile=profile_text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
