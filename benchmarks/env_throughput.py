"""Environment throughput: agent-steps per second of the hunting world, raw and through the VecEnv.

For every scenario it times random-action stepping of

- the raw PettingZoo ParallelEnv (dict actions in, dict observations out), and
- the flattened SB3 VecEnv of :func:`usvhunt_sb3.vec_env.make_vec_env` (SuperSuit + VecMonitor)
  with ``n_envs`` world copies (``--n-envs``, default 1 and 4),

then times a short DPOMHPPO ``learn()`` on 12v6 (by default with the hyperparameters of
``zoo_configs/dpomh.yml``: 4 worlds, n_steps 128, batch 1024, 5 epochs) and prints the ratio the
target "stepping the 12v6 world through the SuperSuit VecEnv costs well under a tenth of what the
trainer spends per step" is about: VecEnv time per agent-step (same VecEnv layout as the trainer)
over trainer time per agent-step, from wall time and from process CPU time.

Usage::

    python benchmarks/env_throughput.py                        # 6v3 12v6 24v12 48v24, 500 steps each
    python benchmarks/env_throughput.py --quick                # smoke run
    python benchmarks/env_throughput.py --profile 12v6         # + cProfile of the raw 12v6 step
    python benchmarks/env_throughput.py --evader-memory --trainer-steps 0   # + the VecEnv with the evader memory

With ``--evader-memory`` every VecEnv layout is also timed with ``HuntConfig.evader_memory`` right
after the plain one, and the CPU-time ratio (memory over plain) is printed per layout.

Results: a table on stdout and JSON records (``--out``, default ``results/env_throughput.json``).
"""

from __future__ import annotations

import argparse
import cProfile
import io
import pathlib
import pstats
import time
from typing import Any

import numpy as np

from usvhunt_sb3.provenance import write_results

SCENARIOS = ("6v3", "12v6", "24v12", "48v24")
WARMUP_STEPS = 5


def _record(method: str, scenario: str, seed: int, agent_steps: int, episodes: int, **extra: Any) -> dict[str, Any]:
    # The results-file keys every benchmark shares; learning metrics do not apply to random stepping.
    return {
        "method": method,
        "scenario": scenario,
        "seed": seed,
        "timesteps": agent_steps,
        "episodes": episodes,
        "success_rate": None,
        "completion_time_s": None,
        "reward_per_step": None,
        "collisions_per_episode": None,
        **extra,
    }


def time_raw(scenario: str, steps: int, seed: int) -> dict[str, Any]:
    """Step the raw ParallelEnv ``steps`` times with uniform random actions.

    :param scenario: e.g. ``"12v6"``.
    :param steps: world steps to time.
    :param seed: seed of the layout and the actions.
    :return: a result record.
    """
    from usvhunt_sb3.config import HuntConfig
    from usvhunt_sb3.envs import USVHuntEnv

    env = USVHuntEnv(HuntConfig.from_scenario(scenario))
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    agents = list(env.possible_agents)
    actions = rng.uniform(-1.0, 1.0, (steps, len(agents), 2)).astype(np.float32)
    for t in range(min(WARMUP_STEPS, steps)):  # untimed: first-call costs
        env.step(dict(zip(agents, actions[t], strict=True)))
    env.reset(seed=seed)
    episodes = 0
    start, cpu_start = time.perf_counter(), time.process_time()
    for t in range(steps):
        _, _, terms, truncs, _ = env.step(dict(zip(agents, actions[t], strict=True)))
        if terms[agents[0]] or truncs[agents[0]]:
            episodes += 1
            env.reset()
    elapsed, cpu = time.perf_counter() - start, time.process_time() - cpu_start
    n = len(agents)
    return _record(
        "raw_parallel_env",
        scenario,
        seed,
        steps * n,
        episodes,
        n_envs=1,
        slots=n,
        world_steps=steps,
        seconds=elapsed,
        cpu_seconds=cpu,
        agent_steps_per_s=steps * n / elapsed,
        us_per_world_step=1e6 * elapsed / steps,
        cpu_us_per_world_step=1e6 * cpu / steps,
    )


def time_vec(scenario: str, steps: int, n_envs: int, seed: int, evader_memory: bool = False) -> dict[str, Any]:
    """Step the VecEnv of :func:`make_vec_env` ``steps`` times (each step moves ``n_envs`` worlds).

    :param scenario: e.g. ``"12v6"``.
    :param steps: VecEnv steps to time.
    :param n_envs: world copies.
    :param seed: seed of the layout and the actions.
    :param evader_memory: worlds with ``HuntConfig.evader_memory`` (method ``vec_env_n<k>_memory``).
    :return: a result record.
    """
    from usvhunt_sb3.vec_env import make_vec_env

    venv = make_vec_env(scenario, n_envs=n_envs, seed=seed, evader_memory=evader_memory)
    rng = np.random.default_rng(seed)
    venv.reset()
    actions = rng.uniform(-1.0, 1.0, (steps, venv.num_envs, 2)).astype(np.float32)
    n_agents = venv.num_envs // n_envs
    for t in range(min(WARMUP_STEPS, steps)):  # untimed: first-call costs
        venv.step(actions[t])
    venv.seed(seed)
    venv.reset()
    episodes = 0
    start, cpu_start = time.perf_counter(), time.process_time()
    for t in range(steps):
        _, _, dones, _ = venv.step(actions[t])
        episodes += int(dones[::n_agents].sum())
    elapsed, cpu = time.perf_counter() - start, time.process_time() - cpu_start
    venv.close()
    return _record(
        f"vec_env_n{n_envs}" + ("_memory" if evader_memory else ""),
        scenario,
        seed,
        steps * venv.num_envs,
        episodes,
        n_envs=n_envs,
        slots=venv.num_envs,
        world_steps=steps * n_envs,
        seconds=elapsed,
        cpu_seconds=cpu,
        agent_steps_per_s=steps * venv.num_envs / elapsed,
        us_per_world_step=1e6 * elapsed / (steps * n_envs),
        cpu_us_per_world_step=1e6 * cpu / (steps * n_envs),
    )


def time_trainer(
    scenario: str, timesteps: int, n_envs: int, seed: int, n_steps: int, batch_size: int, n_epochs: int
) -> dict[str, Any]:
    """Wall and CPU time per agent-step of a DPOMHPPO ``learn()`` (default policy) on ``scenario``.

    :param scenario: e.g. ``"12v6"``.
    :param timesteps: learn budget (agent-steps, over all slots).
    :param n_envs: world copies.
    :param seed: seed.
    :param n_steps: rollout length per slot.
    :param batch_size: minibatch size.
    :param n_epochs: epochs per rollout.
    :return: a result record.
    """
    from usvhunt_sb3.algos import DPOMHPPO
    from usvhunt_sb3.vec_env import make_vec_env

    venv = make_vec_env(scenario, n_envs=n_envs, seed=seed)
    # stats_window_size: every slot-episode in ep_info_buffer (SB3 keeps 100 by default), so the
    # episode count below is the run's, not a window's.
    model = DPOMHPPO(
        "DPOMHPolicy",
        venv,
        n_steps=n_steps,
        batch_size=batch_size,
        n_epochs=n_epochs,
        seed=seed,
        stats_window_size=10**9,
    )
    start, cpu_start = time.perf_counter(), time.process_time()
    model.learn(timesteps)
    elapsed, cpu = time.perf_counter() - start, time.process_time() - cpu_start
    venv.close()
    return _record(
        "trainer_dpomh_ppo",
        scenario,
        seed,
        model.num_timesteps,
        len(model.ep_info_buffer) // max(venv.num_envs // n_envs, 1),
        n_envs=n_envs,
        slots=venv.num_envs,
        n_steps=n_steps,
        batch_size=batch_size,
        n_epochs=n_epochs,
        seconds=elapsed,
        cpu_seconds=cpu,
        agent_steps_per_s=model.num_timesteps / elapsed,
        us_per_agent_step=1e6 * elapsed / model.num_timesteps,
        cpu_us_per_agent_step=1e6 * cpu / model.num_timesteps,
    )


def profile_raw(scenario: str, steps: int, seed: int, top: int = 18) -> str:
    """cProfile of the raw env step; the ``top`` functions by own time.

    :param scenario: e.g. ``"12v6"``.
    :param steps: world steps to profile.
    :param seed: seed.
    :param top: number of rows.
    :return: the pstats listing.
    """
    profiler = cProfile.Profile()
    profiler.enable()
    time_raw(scenario, steps, seed)
    profiler.disable()
    out = io.StringIO()
    stats = pstats.Stats(profiler, stream=out)
    stats.sort_stats("tottime").print_stats(top)
    return out.getvalue()


def print_table(records: list[dict[str, Any]]) -> None:
    """Print the throughput records as a table (rich if available).

    :param records: env records from :func:`time_raw` / :func:`time_vec`.
    """
    header = ("scenario", "method", "slots", "agent-steps/s", "us/world-step", "cpu us/world-step", "cpu vs raw")
    raw = {r["scenario"]: r["cpu_us_per_world_step"] for r in records if r["method"] == "raw_parallel_env"}
    rows = [
        (
            r["scenario"],
            r["method"],
            str(r["slots"]),
            f"{r['agent_steps_per_s']:,.0f}",
            f"{r['us_per_world_step']:,.0f}",
            f"{r['cpu_us_per_world_step']:,.0f}",
            f"{r['cpu_us_per_world_step'] / raw[r['scenario']]:.2f}x" if r["scenario"] in raw else "",
        )
        for r in records
    ]
    try:
        from rich.console import Console
        from rich.table import Table
    except ImportError:  # pragma: no cover - rich is a dependency
        widths = [max(len(h), *(len(row[i]) for row in rows)) for i, h in enumerate(header)]
        for row in (header, *rows):
            print("  ".join(c.rjust(w) for c, w in zip(row, widths, strict=True)))
        return
    table = Table(title="environment throughput (random actions)")
    for h in header:
        table.add_column(h, justify="right")
    for row in rows:
        table.add_row(*row)
    Console(width=max(Console().width, 110)).print(table)


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark.

    :param argv: command-line arguments (default: ``sys.argv[1:]``).
    :return: exit status.
    """
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawTextHelpFormatter
    )
    parser.add_argument("--scenarios", nargs="+", default=list(SCENARIOS), help="scenarios NvM (default: %(default)s)")
    parser.add_argument("--steps", type=int, default=500, help="step() calls per configuration (default: %(default)s)")
    parser.add_argument(
        "--n-envs", type=int, nargs="+", default=[1, 4], help="VecEnv world copies (default: %(default)s)"
    )
    parser.add_argument(
        "--trainer-scenario", default="12v6", help="scenario of the trainer timing (default: %(default)s)"
    )
    parser.add_argument(
        "--trainer-steps", type=int, default=6144, help="DPOMHPPO learn() agent-steps; 0 skips (default: %(default)s)"
    )
    # Defaults: zoo_configs/dpomh.yml's `default` section (the training configuration).
    parser.add_argument("--trainer-n-envs", type=int, default=4, help="trainer world copies (default: %(default)s)")
    parser.add_argument("--trainer-n-steps", type=int, default=128, help="DPOMHPPO n_steps (default: %(default)s)")
    parser.add_argument("--trainer-batch-size", type=int, default=1024, help="DPOMHPPO batch (default: %(default)s)")
    parser.add_argument("--trainer-n-epochs", type=int, default=5, help="DPOMHPPO n_epochs (default: %(default)s)")
    parser.add_argument("--seed", type=int, default=0, help="seed (default: %(default)s)")
    parser.add_argument("--torch-threads", type=int, default=1, help="torch.set_num_threads (default: %(default)s)")
    parser.add_argument("--profile", metavar="SCENARIO", default=None, help="cProfile the raw step of SCENARIO")
    parser.add_argument(
        "--out", type=pathlib.Path, default=pathlib.Path("results/env_throughput.json"), help="JSON output path"
    )
    parser.add_argument("--quick", action="store_true", help="tiny smoke run (6v3, 10 steps, one 12v6 rollout)")
    parser.add_argument(
        "--evader-memory", action="store_true", help="also time each VecEnv with HuntConfig.evader_memory"
    )
    args = parser.parse_args(argv)
    if args.quick:
        args.scenarios, args.steps, args.n_envs = ["6v3"], 10, [1, 2]
        args.trainer_steps, args.trainer_n_envs, args.trainer_n_steps = min(args.trainer_steps, 96), 1, 8
        args.trainer_batch_size, args.trainer_n_epochs = 96, 1
    for name in (
        "steps",
        "trainer_n_envs",
        "trainer_n_steps",
        "trainer_batch_size",
        "trainer_n_epochs",
        "torch_threads",
    ):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be >= 1")
    if args.trainer_steps < 0 or any(n < 1 for n in args.n_envs):
        parser.error("--trainer-steps must be >= 0 and every --n-envs >= 1")

    import torch

    torch.set_num_threads(args.torch_threads)
    records: list[dict[str, Any]] = []
    for scenario in args.scenarios:
        records.append(time_raw(scenario, args.steps, args.seed))
        for n_envs in args.n_envs:
            records.append(time_vec(scenario, args.steps, n_envs, args.seed))
            if args.evader_memory:
                records.append(time_vec(scenario, args.steps, n_envs, args.seed, evader_memory=True))
    print_table(records)
    memory_ratios = {}
    if args.evader_memory:
        by_method = {(r["scenario"], r["method"]): r for r in records}
        for scenario in args.scenarios:
            for n_envs in args.n_envs:
                plain, mem = (
                    by_method[(scenario, f"vec_env_n{n_envs}")],
                    by_method[(scenario, f"vec_env_n{n_envs}_memory")],
                )
                ratio = mem["cpu_seconds"] / plain["cpu_seconds"]
                memory_ratios[f"{scenario}_n{n_envs}"] = ratio
                print(
                    f"evader memory, {scenario}, {n_envs} world(s): CPU time per step x{ratio:.2f} of the plain VecEnv"
                )

    summary: dict[str, Any] = {}
    if args.trainer_steps:
        n_tr = args.trainer_n_envs
        trainer = time_trainer(
            args.trainer_scenario,
            args.trainer_steps,
            n_tr,
            args.seed,
            args.trainer_n_steps,
            args.trainer_batch_size,
            args.trainer_n_epochs,
        )
        records.append(trainer)
        # The env cost of the same VecEnv layout the trainer used.
        vec = [r for r in records if r["scenario"] == args.trainer_scenario and r["method"] == f"vec_env_n{n_tr}"]
        if not vec:
            vec = [time_vec(args.trainer_scenario, args.steps, n_tr, args.seed)]
            records.append(vec[0])
        v, tr = vec[0], trainer
        env_us = 1e6 * v["seconds"] / v["timesteps"]
        env_cpu_us = 1e6 * v["cpu_seconds"] / v["timesteps"]
        summary = {
            "scenario": args.trainer_scenario,
            "n_envs": n_tr,
            "env_us_per_agent_step": env_us,
            "trainer_us_per_agent_step": tr["us_per_agent_step"],
            "env_over_trainer": env_us / tr["us_per_agent_step"],
            "env_cpu_us_per_agent_step": env_cpu_us,
            "trainer_cpu_us_per_agent_step": tr["cpu_us_per_agent_step"],
            "env_over_trainer_cpu": env_cpu_us / tr["cpu_us_per_agent_step"],
            "target": "env_over_trainer well under 0.1",
        }
        print(
            f"{args.trainer_scenario} VecEnv vs DPOMHPPO learn() (n_envs={n_tr}, n_steps={tr['n_steps']}, "
            f"batch={tr['batch_size']}, epochs={tr['n_epochs']}, {tr['timesteps']} agent-steps), per agent-step:\n"
            f"  wall: env {env_us:.1f} us, trainer {tr['us_per_agent_step']:.1f} us -> env/trainer = "
            f"{summary['env_over_trainer']:.3f}\n"
            f"  cpu:  env {env_cpu_us:.1f} us, trainer {tr['cpu_us_per_agent_step']:.1f} us -> env/trainer = "
            f"{summary['env_over_trainer_cpu']:.3f}   (target: well under 0.1)"
        )

    profile_text = None
    if args.profile:
        profile_text = profile_raw(args.profile, args.steps, args.seed)
        print(profile_text)

    write_results(
        args.out, records=records, env_over_trainer=summary, evader_memory_ratio=memory_ratios, profile=profile_text
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
