r"""How far PPO's ratio is from 1 before any update: dropout on against off, on one rollout.

The rollout's log-probabilities are computed with the network in evaluation mode (no dropout);
RecurrentPPO's update recomputes them in train mode, with dropout on (``DPOMHPPO(ppo_dropout=True)``,
the default). Before any gradient step the ratio should be exactly 1; with dropout it is not, and
PPO clips or fades rows by noise alone. This script collects one rollout of ``--policy`` and, on
the same rollout and the same standardiser state, recomputes the log-probabilities both ways, side
by side::

    python benchmarks/ppo_ratio_noise.py                         # the shipped policy, 12v6
    python benchmarks/ppo_ratio_noise.py --policy logs/run/model.zip --failures 6 --clip-range 0.1

Per mode it prints the share of rows with ``|r - 1| > clip`` (what ``train/clip_fraction`` would
count), the share whose policy gradient the clip sets to zero (``r`` beyond the clip on the side
the advantage pushes), the mean ``|r - 1|`` and the approximate KL (``train/approx_kl``), and the
share of rows of failed USVs. ``--log-std`` replaces the policy's log standard deviation (e.g. -2,
what the warm start hands PPO). Results: stdout and ``--out`` (JSON, default
``results/ppo_ratio_noise.json``).
"""

from __future__ import annotations

import argparse
import contextlib
from typing import Any


def ratio_noise(model: Any, clip_range: float, seed: int = 0) -> dict[str, Any]:
    """Collect one rollout (``model.n_steps`` per slot) and measure the first ratio with dropout on and off.

    :param model: a :class:`~usvhunt_sb3.algos.DPOMHPPO` with its training env attached.
    :param clip_range: PPO's clip range the shares are measured against.
    :param seed: torch seed of the dropout draws.
    :return: ``rows``, ``failed_share`` and, per mode (``dropout_on``, ``dropout_off``),
        ``clip_fraction``, ``zero_gradient_share``, ``mean_abs_ratio_minus_1`` and ``approx_kl``.
    """
    import torch as th
    from stable_baselines3.common.callbacks import CallbackList
    from stable_baselines3.common.utils import configure_logger

    from usvhunt_sb3.algos.dpomh.dpomh import _dropout_off
    from usvhunt_sb3.algos.dpomh.teacher import TEACHER_ACTIVE_KEY, TEACHER_KEY
    from usvhunt_sb3.envs.usv_hunt import observed_active

    n_steps = model.n_steps
    model._setup_learn(n_steps * model.env.num_envs, None)
    model.set_logger(configure_logger(0, None, "ratio", True))
    callback = CallbackList([])
    callback.init_callback(model)
    model.collect_rollouts(model.env, callback, model.rollout_buffer, n_steps)
    buffer = model.rollout_buffer
    saved = {k: v.clone() for k, v in model.policy.state_dict().items()}
    out: dict[str, Any] = {}
    for mode in ("dropout_on", "dropout_off"):
        model.policy.load_state_dict(saved)  # the same standardiser statistics for both modes
        model.policy.set_training_mode(True)
        th.manual_seed(seed)
        with th.no_grad(), _dropout_off(model.policy) if mode == "dropout_off" else contextlib.nullcontext():
            batch = next(iter(buffer.get(None)))
            obs = dict(batch.observations)
            obs.pop(TEACHER_KEY, None)
            obs.pop(TEACHER_ACTIVE_KEY, None)
            _, log_prob, _ = model.policy.evaluate_actions(obs, batch.actions, batch.lstm_states, batch.episode_starts)
        mask = batch.mask > 1e-8
        log_ratio = (log_prob - batch.old_log_prob)[mask]
        ratio = th.exp(log_ratio)
        adv = batch.advantages[mask]
        zero = ((ratio > 1 + clip_range) & (adv > 0)) | ((ratio < 1 - clip_range) & (adv < 0))
        out[mode] = {
            "clip_fraction": float(((ratio - 1).abs() > clip_range).float().mean()),
            "zero_gradient_share": float(zero.float().mean()),
            "mean_abs_ratio_minus_1": float((ratio - 1).abs().mean()),
            "approx_kl": float(((ratio - 1) - log_ratio).mean()),
        }
        out["rows"] = int(mask.sum())
        # from the observations, whatever the model's ppo_skip_failed (which decides whether the
        # minibatches carry the flags)
        active = observed_active({k: v.cpu().numpy() for k, v in obs.items()})
        out["failed_share"] = float((~active[mask.cpu().numpy()]).mean())
    model.policy.load_state_dict(saved)
    model.policy.set_training_mode(False)
    return out


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark; see the module docstring.

    :param argv: command-line arguments (default: ``sys.argv``).
    :return: exit status.
    """
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--policy", default="pretrained", help="a checkpoint, a run dir or 'pretrained'")
    parser.add_argument("--scenario", default="12v6", help="NvM (default: 12v6)")
    parser.add_argument("--failures", type=int, default=0, help="USVs failing, one every 15 s (default: 0)")
    parser.add_argument("--n-envs", type=int, default=1, help="worlds in the rollout (default: 1)")
    parser.add_argument("--n-steps", type=int, default=128, help="rollout steps per slot (default: 128)")
    parser.add_argument("--clip-range", type=float, default=0.1, help="PPO clip range (default: 0.1, the tuned one)")
    parser.add_argument("--log-std", type=float, default=None, help="replace the policy's log std (default: keep)")
    parser.add_argument("--seed", type=int, default=0, help="world and dropout seed (default: 0)")
    parser.add_argument("--out", default="results/ppo_ratio_noise.json", help="JSON output")
    args = parser.parse_args(argv)
    for name in ("n_envs", "n_steps"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    if args.failures < 0:
        parser.error(f"--failures must be >= 0, got {args.failures}")
    if not 0.0 < args.clip_range < 1.0:
        parser.error(f"--clip-range must be in (0, 1), got {args.clip_range}")

    import torch as th

    from usvhunt_sb3.algos import DPOMHPPO
    from usvhunt_sb3.config import HuntConfig
    from usvhunt_sb3.evaluation import observes_evader_memory, resolve_checkpoint
    from usvhunt_sb3.provenance import write_results
    from usvhunt_sb3.vec_env import make_vec_env

    th.set_num_threads(1)
    try:
        path = resolve_checkpoint(args.policy)
    except FileNotFoundError as err:
        parser.error(f"--policy: {err}")
    probe = DPOMHPPO.load(path, device="cpu")
    memory = observes_evader_memory(probe.observation_space)
    try:
        config = HuntConfig.from_scenario(args.scenario, max_failures=args.failures, evader_memory=memory)
    except (TypeError, ValueError) as err:
        parser.error(f"--scenario: {err}")
    venv = make_vec_env(config, n_envs=args.n_envs, seed=args.seed)
    model = DPOMHPPO.load(
        path,
        env=venv,
        device="cpu",
        allow_capacity_change=True,
        tensorboard_log=None,  # the saved run's folder: write nothing there
        n_steps=args.n_steps,
        batch_size=args.n_steps * venv.num_envs,
    )
    if args.log_std is not None:
        with th.no_grad():
            model.policy.log_std.fill_(args.log_std)
    result = ratio_noise(model, args.clip_range, seed=args.seed)
    result["policy_log_std"] = [float(v) for v in model.policy.log_std.detach()]
    print(
        f"{args.policy} on {args.scenario}, {args.failures} failing: {result['rows']} rows, "
        f"failed {result['failed_share']:.3f}, clip {args.clip_range}, "
        f"log std {', '.join(f'{v:.2f}' for v in result['policy_log_std'])}"
    )
    print(f"{'mode':12s} {'|r-1|>clip':>11s} {'grad zeroed':>12s} {'mean |r-1|':>11s} {'approx_kl':>10s}")
    for mode in ("dropout_on", "dropout_off"):
        r = result[mode]
        print(
            f"{mode:12s} {r['clip_fraction']:11.3f} {r['zero_gradient_share']:12.3f} "
            f"{r['mean_abs_ratio_minus_1']:11.4f} {r['approx_kl']:10.4f}"
        )
    write_results(
        args.out,
        policy=args.policy,
        scenario=args.scenario,
        failures=args.failures,
        n_envs=args.n_envs,
        n_steps=args.n_steps,
        clip_range=args.clip_range,
        log_std=args.log_std,
        seed=args.seed,
        **result,
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
