"""Learning curve of one training run: every checkpoint evaluated on the same seeds.

The 20-episode evaluations during training (``--eval-freq``) are too noisy to say when a run
reached a success rate; this plays every checkpoint of a run directory (and its warm start,
``pretrained.zip``, as step 0) on the same ``--episodes`` evaluation seeds, deterministically, and
reports the first checkpoint whose success rate reaches ``--threshold``::

    python -m usvhunt_sb3.train ... --keep-checkpoints 11        # keep every checkpoint (default: 3)
    python benchmarks/checkpoint_curve.py logs/run/dpomh_dropout/usv_hunt-12v6_2 --episodes 100 \\
        --out results/curve.json --plot results/curve.png

Each row holds the PPO timesteps, the PPO wall-clock up to that checkpoint (``ppo_wall_s`` of the
checkpoint's JSON: PPO and its periodic evaluations, summed over resumed sessions) and the usual
metrics (success with its Wilson interval). Checkpoints written before the JSON kept the
wall-clock get it from file times: the checkpoint's modification time minus the start of the
run's first TensorBoard log (its file name carries it), which for a resumed run also counts the
pause between sessions. The warm start's own time and transitions come from ``pretrain.json``.
Results are written after every checkpoint, and a rerun with the same ``--out`` and evaluation
settings skips the checkpoints already there, so an interrupted curve continues where it stopped.
"""

from __future__ import annotations

import argparse
import json
import re
import time
from pathlib import Path
from typing import Any

from usvhunt_sb3.config import HuntConfig
from usvhunt_sb3.evaluation import eval_seeds, evaluate, load_model
from usvhunt_sb3.provenance import write_results
from usvhunt_sb3.train import list_checkpoints

_TB_START = re.compile(r"events\.out\.tfevents\.(\d+(?:\.\d+)?)")


def ppo_start_time(run_dir: str | Path) -> float | None:
    """Unix time at which the run's PPO started: the earliest TensorBoard event file's time stamp.

    :param run_dir: the run directory (its ``tb`` folder is searched).
    :return: seconds since the epoch, or None without TensorBoard logs.
    """
    stamps = [float(m.group(1)) for p in Path(run_dir).rglob("events.out.tfevents.*") if (m := _TB_START.match(p.name))]
    return min(stamps) if stamps else None


def curve_points(run_dir: str | Path, warm_start: bool = True) -> list[dict[str, Any]]:
    """The models of a run to evaluate, in training order.

    :param run_dir: a run directory of ``usvhunt_sb3.train``.
    :param warm_start: include ``pretrained.zip`` (at 0 PPO timesteps) if the run has one.
    :return: ``[{"label", "path", "ppo_timesteps", "ppo_wall_s"}]``; ``ppo_wall_s`` is None for
        the warm start and where neither the checkpoint nor the file times tell.
    :raises FileNotFoundError: if the run has neither checkpoints nor a warm start.
    """
    run_dir = Path(run_dir)
    start = ppo_start_time(run_dir)
    points = []
    warm = run_dir / "pretrained.zip"
    if warm_start and warm.is_file():
        points.append({"label": "warm start", "path": str(warm), "ppo_timesteps": 0, "ppo_wall_s": None})
    for zip_path, steps in list_checkpoints(run_dir):
        wall = json.loads(zip_path.with_suffix(".json").read_text()).get("ppo_wall_s")
        if wall is None and start is not None:  # written before checkpoints kept their wall-clock
            wall = max(0.0, zip_path.stat().st_mtime - start)
        points.append({"label": "checkpoint", "path": str(zip_path), "ppo_timesteps": steps, "ppo_wall_s": wall})
    if not points:
        raise FileNotFoundError(
            f"{run_dir} has no checkpoints (checkpoints/rl_model_<n>_steps.zip) and no pretrained.zip; "
            "is it a run directory of usvhunt_sb3.train?"
        )
    return points


def first_reaching(rows: list[dict[str, Any]], threshold: float) -> dict[str, Any] | None:
    """The first row (in training order) whose success rate is at least ``threshold``.

    :param rows: rows of :func:`main`, in training order.
    :param threshold: a success rate in [0, 1].
    :return: that row, or None if no row reaches it.
    """
    return next((r for r in rows if r["success_rate"] >= threshold), None)


def _settings(args: argparse.Namespace) -> dict[str, Any]:
    keys = ("scenario", "episodes", "seed_base", "failures")
    return {key: getattr(args, key) for key in keys}


def _cached(out: Path, settings: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """Rows of an earlier run of this script with the same settings, by model path."""
    if not out.is_file():
        return {}
    try:
        data = json.loads(out.read_text())
    except json.JSONDecodeError as err:
        raise ValueError(f"{out} is not valid JSON ({err}); remove it or pass another --out") from err
    if data.get("settings") != settings:
        return {}
    return {r["path"]: r for r in data.get("rows", [])}


def main(argv: list[str] | None = None) -> list[dict[str, Any]]:
    """Evaluate the checkpoints, print the curve, write JSON (and a PNG with ``--plot``); return the rows."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run_dir", help="a run directory of usvhunt_sb3.train (holds checkpoints/)")
    parser.add_argument("--scenario", default="12v6", help="evaluation world (default: %(default)s)")
    parser.add_argument("--episodes", type=int, default=100, help="episodes per checkpoint (default: %(default)s)")
    parser.add_argument("--seed-base", type=int, default=10_000, help="first evaluation seed (default: %(default)s)")
    parser.add_argument("--failures", type=int, default=0, help="node failures in evaluation (default: %(default)s)")
    parser.add_argument("--threshold", type=float, default=0.8, help="success rate to reach (default: %(default)s)")
    parser.add_argument("--no-warm-start", action="store_true", help="leave out pretrained.zip")
    parser.add_argument("--torch-threads", type=int, default=1, help="torch.set_num_threads (default: %(default)s)")
    parser.add_argument("--out", default="results/checkpoint_curve.json", help="JSON output (default: %(default)s)")
    parser.add_argument("--plot", default=None, help="also draw the curve into this PNG")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar per checkpoint")
    args = parser.parse_args(argv)
    if args.episodes < 1:
        parser.error(f"--episodes={args.episodes} must be >= 1")
    if args.seed_base < 0:
        parser.error(f"--seed-base={args.seed_base} must be >= 0")
    if not 0.0 <= args.threshold <= 1.0:
        parser.error(f"--threshold={args.threshold} is out of range: allowed [0, 1]")
    if args.torch_threads < 1:
        parser.error(f"--torch-threads={args.torch_threads} must be >= 1")
    try:
        config = HuntConfig.from_scenario(args.scenario, max_failures=args.failures)
        points = curve_points(args.run_dir, warm_start=not args.no_warm_start)
        cached = _cached(Path(args.out), _settings(args))
    except (ValueError, FileNotFoundError) as err:
        parser.error(str(err))
    import torch

    torch.set_num_threads(args.torch_threads)
    pretrain_path = Path(args.run_dir) / "pretrain.json"
    pretrain = json.loads(pretrain_path.read_text()) if pretrain_path.is_file() else {}
    seeds = eval_seeds(args.episodes, base=args.seed_base)
    rows: list[dict[str, Any]] = []

    def save() -> None:
        write_results(
            args.out,
            settings=_settings(args),
            run_dir=str(args.run_dir),
            warm_start={k: pretrain[k] for k in ("env_steps", "wall_time_s") if k in pretrain},
            threshold=args.threshold,
            first_reaching=first_reaching(rows, args.threshold),
            rows=rows,
        )

    for k, point in enumerate(points):
        if point["path"] in cached:
            rows.append(cached[point["path"]])
        else:
            start = time.perf_counter()
            result = evaluate(load_model(point["path"], config), config, seeds=seeds, progress=not args.no_progress)
            m = result["metrics"]
            rows.append(
                {
                    **point,
                    "success_rate": m["success_rate"]["mean"],
                    "success_ci95": [m["success_rate"]["ci95_low"], m["success_rate"]["ci95_high"]],
                    **{key: m[key]["mean"] for key in m if key != "success_rate"},
                    "eval_seconds": time.perf_counter() - start,
                }
            )
            save()
        r = rows[-1]
        wall = "" if r["ppo_wall_s"] is None else f", {r['ppo_wall_s']:,.0f} s of PPO"
        print(
            f"[{k + 1}/{len(points)}] {r['ppo_timesteps']:>9,} PPO timesteps{wall}: success {r['success_rate']:.2f} "
            f"[{r['success_ci95'][0]:.2f}, {r['success_ci95'][1]:.2f}], completion {r['completion_time_s']:.0f} s, "
            f"reward/step {r['reward_per_step']:+.4f}"
        )
    save()
    hit = first_reaching(rows, args.threshold)
    warm = ""
    if pretrain:
        steps, seconds = pretrain.get("env_steps", 0), pretrain.get("wall_time_s", 0)
        warm = f" after a warm start of {steps:,} transitions in {seconds:,.0f} s"
    if hit is None:
        print(f"no checkpoint reached success {args.threshold:.2f}{warm}")
    else:
        wall = "" if hit["ppo_wall_s"] is None else f" and {hit['ppo_wall_s']:,.0f} s of PPO"
        print(
            f"first success >= {args.threshold:.2f}: {hit['label']} at {hit['ppo_timesteps']:,} PPO timesteps"
            f"{wall}{warm} "
            f"(success {hit['success_rate']:.2f} [{hit['success_ci95'][0]:.2f}, {hit['success_ci95'][1]:.2f}])"
        )
    if args.plot:
        from usvhunt_sb3.plots import plot_checkpoint_curve  # matplotlib only when drawing

        title = f"{args.run_dir} ({args.scenario})"
        print(f"wrote {plot_checkpoint_curve(rows, args.plot, threshold=args.threshold, title=title)}")
    return rows


if __name__ == "__main__":
    main()
