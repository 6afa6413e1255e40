"""Watch a fleet hunt: run one seeded episode and write a GIF (or MP4) and a trajectory PNG.

::

    python -m usvhunt_sb3.demo                                   # the shipped 12v6 policy on 12v6
    python -m usvhunt_sb3.demo --model heuristic                 # the scripted heuristic
    python -m usvhunt_sb3.demo --model logs/dpomh/usv_hunt-12v6_0/model.zip --scenario 24v12
    python -m usvhunt_sb3.demo --failures 6 --out demo/          # one USV fails every 15 s

A model trained at one fleet size runs at another (its sets are capacity-independent). The
default, ``--model pretrained``, is the small DPOMH-PPO policy shipped in
:mod:`usvhunt_sb3.pretrained` (how it was trained and what it scores: docs/results.md).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .cli import add_guard_arguments, add_handover_arguments, add_world_arguments, parse_handover, parse_world_and_guard
from .config import HuntConfig, parse_scenario, refuse_owned_overrides
from .envs.rendering import record_episode
from .envs.usv_hunt import USVHuntEnv
from .evaluation import _Actor

if TYPE_CHECKING:
    from .policies.guard import SparseGuard

__all__ = ["run_demo", "main"]


class _EpisodePolicy:
    """A batched, resettable callable over any policy :func:`evaluation.evaluate` accepts."""

    def __init__(self, policy: Any, config: HuntConfig, seed: int) -> None:
        self.actor = _Actor(policy, config, deterministic=True, seed=seed)
        self.seed = seed
        self.first = True

    def reset(self) -> None:
        # With the seed, as evaluate(): a random actor then draws from a stream of its own, not
        # from the world's default_rng(seed), so the demo plays evaluate()'s episode.
        self.actor.reset(self.seed)
        self.first = True

    def __call__(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        start = np.full(len(obs["self"]), self.first)
        self.first = False
        return self.actor.act(obs, start)


def run_demo(
    policy: Any = "pretrained",
    scenario: str = "12v6",
    seed: int = 0,
    out: str | Path = "demo",
    video: str = "gif",
    failures: int = 0,
    max_steps: int | None = None,
    fps: float = 10.0,
    frame_every: int = 1,
    size: int = 600,
    guard: float | None = None,
    guard_horizon: float = 0.0,
    guard_sparse: SparseGuard | None = None,
    env_kwargs: Mapping[str, Any] | None = None,
    handover: int | None = None,
    handover_heuristic: Mapping[str, float] | None = None,
    progress: bool = False,
) -> dict[str, Any]:
    """Run one episode and write ``<out>/<name>_<scenario>_seed<seed>.{gif,png}``.

    ``<name>`` is the checkpoint's file stem; a run's ``model.zip``, ``best_model.zip`` or
    checkpoint is named by its algo and run folders too (``dpomh_usv_hunt-12v6_0_model``).

    :param policy: ``"pretrained"`` (the shipped 12v6 policy), ``"heuristic"``, ``"random"``, a
        model checkpoint path, or an SB3 model.
    :param scenario: ``NvM``.
    :param seed: episode seed.
    :param out: output folder (created).
    :param video: ``"gif"`` or ``"mp4"`` (MP4 needs ``imageio-ffmpeg``).
    :param failures: USVs failing one every 15 s, up to this many.
    :param max_steps: stop early after this many steps (default: the episode's end).
    :param fps: video frame rate.
    :param frame_every: one video frame per this many steps (smaller files).
    :param size: frame size in pixels.
    :param guard: with a distance R (m), the policy plays with the separation guard of
        :mod:`usvhunt_sb3.policies.guard` (pushed away from friends closer than R; files ``*_guardR``).
    :param guard_horizon: the guard's look-ahead (s): friends count at their closest within it
        (files ``*_guardRhT``); 0: as they are.
    :param guard_sparse: ``(R, T, K)``: a USV that sees fewer than K friends gets the guard of R m
        with a T s look-ahead instead (files ``*_guardR_belowK_guardRhT``), or None.
    :param env_kwargs: :class:`~usvhunt_sb3.config.HuntConfig` overrides of the world, e.g.
        ``{"evader_memory": True, "share_captures": True}`` (files ``*_KEY-VALUE``).
    :param handover: with K, a USV of the learned policy that sees an evader and fewer than K
        friends takes the heuristic's action (:mod:`usvhunt_sb3.policies.handover`; files
        ``*_handoverK``), after the guard; None: the policy alone.
    :param handover_heuristic: the parameters of the heuristic handed over to (default: its defaults).
    :param progress: a progress bar while the video's frames are drawn.
    :return: the episode metrics plus the written paths and ``time_s``, the episode's length in seconds.
    :raises ValueError: on a guard or handover for a scripted policy, one out of range, or an
        ``evader_memory`` override that the model's observation contradicts.
    """
    if video not in ("gif", "mp4"):
        raise ValueError(f"video={video!r} must be 'gif' or 'mp4'")
    env_kwargs = dict(env_kwargs or {})
    refuse_owned_overrides(
        env_kwargs,
        {
            "n_usvs": "the scenario argument",
            "n_evaders": "the scenario argument",
            "max_failures": "the failures argument",
        },
    )
    config = HuntConfig.from_scenario(scenario, max_failures=failures, **env_kwargs)
    if isinstance(policy, str) and policy == "pretrained":
        from .pretrained import pretrained_path

        policy = pretrained_path("dpomh_12v6")
    episode_policy = _EpisodePolicy(policy, config, seed)
    played = episode_policy.actor.world_config(config)  # the evader memory, if the model observes it
    if "evader_memory" in env_kwargs and bool(env_kwargs["evader_memory"]) != played.evader_memory:
        # The world would be the model's, the file name the override's: refuse rather than mislabel.
        raise ValueError(
            f"evader_memory={env_kwargs['evader_memory']}: this model "
            f"{'observes' if played.evader_memory else 'does not observe'} the evader memory and plays "
            f"with evader_memory={played.evader_memory}; drop the override"
        )
    config = played
    name = _model_name(policy)
    if guard is not None and not episode_policy.actor.is_model:
        raise ValueError("guard applies to a learned policy, not to a scripted one")
    if guard is not None:
        from .policies.guard import add_separation_guard, guard_label

        episode_policy.actor.policy = add_separation_guard(
            episode_policy.actor.policy, config, guard, guard_horizon, guard_sparse
        )
        name += "_" + guard_label(guard, guard_horizon, guard_sparse)
    if handover is not None:
        from .policies.handover import add_hunt_handover, handover_label
        from .policies.scripted import HeuristicPolicy

        if not episode_policy.actor.is_model:
            raise ValueError("handover applies to a learned policy, not to a scripted one")
        to = HeuristicPolicy(config, **dict(handover_heuristic or {}))
        episode_policy.actor.policy = add_hunt_handover(episode_policy.actor.policy, config, handover, to)
        name += "_" + handover_label(handover)
    env = USVHuntEnv(config)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    stem = out / (
        f"{name}_{config.scenario}_seed{seed}"
        + (f"_f{failures}" if failures else "")
        + "".join(f"_{key}-{value}" for key, value in sorted(env_kwargs.items()))
    )
    result = record_episode(
        env,
        episode_policy,
        seed=seed,
        path_video=f"{stem}.{video}",
        path_png=f"{stem}.png",
        fps=fps,
        max_steps=max_steps,
        frame_every=frame_every,
        size=size,
        progress=progress,
    )
    result["time_s"] = float(result["episode_steps"] * config.dt)
    return result


def _model_name(policy: Any) -> str:
    """The file-name stem of a policy: a run's ``model.zip``, ``best_model.zip`` or checkpoint is
    named by its algo and run folders too, so that two runs' demos do not overwrite each other."""
    if not isinstance(policy, str | Path):
        return type(policy).__name__
    path = Path(str(policy))
    if path.is_dir():  # a run folder: name it by the checkpoint load_model plays from it
        from .evaluation import resolve_checkpoint

        path = resolve_checkpoint(path)
    if path.stem in ("model", "best_model") or path.stem.startswith("rl_model_"):
        run = path.parent.parent if path.parent.name == "checkpoints" else path.parent
        # <log-folder>/<algo>/<env_id>_<seed>/: the algo and the run (dpomh and il of one seed differ)
        parts = [p for p in (run.parent.name, run.name) if p]
        return "_".join([*parts, path.stem])
    return path.stem


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry point.

    :param argv: arguments (default ``sys.argv[1:]``).
    :return: exit status.
    """
    p = argparse.ArgumentParser(prog="python -m usvhunt_sb3.demo", description=__doc__.split("\n\n")[0])
    p.add_argument(
        "--model",
        default="pretrained",
        help="checkpoint path, or pretrained (default: the shipped policy) / heuristic / random",
    )
    p.add_argument("--scenario", default="12v6", help="NvM (default: 12v6)")
    p.add_argument("--seed", type=int, default=0, help="episode seed (default: 0)")
    p.add_argument("--failures", type=int, default=0, help="USVs failing, one every 15 s (default: 0)")
    p.add_argument("--out", default="demo", help="output folder (default: demo/)")
    p.add_argument("--video", choices=("gif", "mp4"), default="gif")
    p.add_argument("--max-steps", type=int, default=None, help="stop after this many steps")
    p.add_argument("--frame-every", type=int, default=1, help="one video frame per this many steps (default: 1)")
    p.add_argument("--size", type=int, default=600, help="frame size in pixels (default: 600)")
    p.add_argument(
        "--progress", action=argparse.BooleanOptionalAction, default=True, help="progress bar while rendering"
    )
    add_guard_arguments(p, whom="the learned policy")
    add_handover_arguments(p, whom="a USV of the learned policy")
    add_world_arguments(p)
    args = p.parse_args(argv)
    # run_demo checks the overrides too, but names its own arguments; here the flags are named.
    owners = {"n_usvs": "--scenario", "n_evaders": "--scenario", "max_failures": "--failures"}
    env_kwargs = parse_world_and_guard(p, args, owners)
    handover_heuristic = parse_handover(p, args, learned=args.model not in ("heuristic", "random"))
    for flag, value, low in (
        ("--seed", args.seed, 0),
        ("--max-steps", args.max_steps, 1),
        ("--frame-every", args.frame_every, 1),
        ("--size", args.size, 64),
    ):
        if value is not None and value < low:
            p.error(f"{flag} must be an integer >= {low}, got {value}")
    try:
        n_usvs = parse_scenario(args.scenario)[0]
    except ValueError as err:
        p.error(f"--scenario: {err}")
    if not 0 <= args.failures <= n_usvs:
        p.error(f"--failures must be in [0, {n_usvs}] (the USVs of {args.scenario}), got {args.failures}")
    if args.guard is not None and args.model in ("heuristic", "random"):
        p.error(f"--guard applies to a learned model, not to --model {args.model}")
    if args.video == "mp4":  # before the episode is played, not after
        from .envs.rendering import _require_ffmpeg

        try:
            _require_ffmpeg()
        except RuntimeError as err:
            p.error(f"--video mp4: {err}")
    if Path(args.out).exists() and not Path(args.out).is_dir():
        p.error(f"--out {args.out}: a file is there; give a folder to write the GIF and PNG in")
    model = args.model
    if model not in ("pretrained", "heuristic", "random") and not Path(model).exists():
        p.error(f"--model {model!r}: no such checkpoint (give a model.zip path, or pretrained / heuristic / random)")
    try:
        result = run_demo(
            model,
            args.scenario,
            args.seed,
            args.out,
            args.video,
            args.failures,
            args.max_steps,
            frame_every=args.frame_every,
            size=args.size,
            guard=args.guard,
            guard_horizon=args.guard_horizon,
            guard_sparse=args.guard_sparse,
            env_kwargs=env_kwargs,
            handover=args.handover,
            handover_heuristic=handover_heuristic,
            progress=args.progress,
        )
    except (ValueError, TypeError, FileNotFoundError) as err:
        p.error(str(err))
    status = "all captured" if result["is_success"] else f"{result['captures']} captured"
    print(f"{status} in {result['time_s']:g} s; wrote {result['path_video']} and {result['path_png']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
