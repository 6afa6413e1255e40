"""Evaluation curves of training runs, read from their TensorBoard logs, side by side.

::

    python benchmarks/plot_runs.py --out docs/img/finetune_curves.png \\
        "PPO (FT-A)=logs/ft/A/dpomh/usv_hunt-12v6_0" "PPO + bc_coef (FT-E)=logs/ft/E/dpomh/usv_hunt-12v6_0"

Each argument is ``label=run_dir`` (a run directory of ``python -m usvhunt_sb3.train``, or any folder
with TensorBoard event files); the figure shows ``eval/success_rate`` and ``eval/reward_per_step``
(the full-difficulty evaluations of ``--eval-freq``) against timesteps.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from usvhunt_sb3.plots import read_tensorboard

TAGS = (("eval/success_rate", "success rate (evaluation)"), ("eval/reward_per_step", "reward per step (evaluation)"))


def main(argv: list[str] | None = None) -> Path:
    """Draw the curves; return the PNG path.

    :param argv: command-line arguments (default: ``sys.argv[1:]``).
    """
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("runs", nargs="+", help="label=run_dir")
    parser.add_argument("--out", default="results/run_curves.png", help="PNG path")
    parser.add_argument("--title", default="", help="figure title")
    args = parser.parse_args(argv)
    runs = []
    for spec in args.runs:  # read (and check) everything before a figure exists
        label, sep, folder = spec.partition("=")
        if not sep or not Path(folder).is_dir():
            parser.error(f"{spec!r}: expected label=run_dir with an existing folder")
        curves = read_tensorboard(folder, [tag for tag, _ in TAGS])
        if not curves:
            parser.error(f"{folder!r}: no {', '.join(t for t, _ in TAGS)} scalars (was --eval-freq set?)")
        runs.append((label, curves))
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(TAGS), figsize=(4.6 * len(TAGS), 3.4), squeeze=False)
    for label, curves in runs:
        for ax, (tag, ylabel) in zip(axes[0], TAGS, strict=True):
            points = curves.get(tag, [])
            ax.plot([p[0] for p in points], [p[1] for p in points], marker="o", markersize=3, label=label)
            ax.set_xlabel("PPO timesteps (all agents)")
            ax.set_ylabel(ylabel)
            ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=7)
    if args.title:
        fig.suptitle(args.title, fontsize=10)
    fig.tight_layout()
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    print(f"wrote {out}")
    return out


if __name__ == "__main__":
    main()
