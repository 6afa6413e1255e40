"""Result plots of the method comparison (:mod:`usvhunt_sb3.compare`), after Xia et al. (2023).

All figures are drawn on offscreen Agg canvases (no pyplot state: safe headless and in worker
processes) from the comparison's summary rows and training curves:

=============================  ====================================================================
``training_curves.png``        training reward per step against timesteps, one panel per scenario,
                               mean over seeds with a min-max band (Fig. 14); success rate below
``scaling.png``                reward per step and completion time against fleet size (Fig. 15)
``generalization.png``         the same for models trained on one fleet size (Fig. 16), + success
``robustness.png``             completion time and efficiency against node failures (Tables 5, 6)
=============================  ====================================================================

:func:`plot_checkpoint_curve` draws one run's evaluated checkpoints
(``benchmarks/checkpoint_curve.py``).

Error bars are the 95 % confidence intervals of the summary rows.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

__all__ = [
    "METHOD_STYLES",
    "plot_all",
    "plot_checkpoint_curve",
    "plot_generalization",
    "plot_robustness",
    "plot_scaling",
    "plot_training_curves",
    "read_tensorboard",
]

#: Colour and marker per method (others get the default cycle).
METHOD_STYLES: dict[str, dict[str, str]] = {
    "dpomh": {"color": "#d62728", "marker": "o", "label": "DPOMH"},
    "il": {"color": "#1f77b4", "marker": "s", "label": "IL"},
    "hist": {"color": "#2ca02c", "marker": "^", "label": "Histogram"},
    "minimap": {"color": "#9467bd", "marker": "v", "label": "Minimap"},
    "heuristic": {"color": "#7f7f7f", "marker": "D", "label": "heuristic"},
    "random": {"color": "#bcbd22", "marker": "x", "label": "random"},
}

Row = Mapping[str, Any]


def _style(method: str, index: int) -> dict[str, str]:
    default = {"color": f"C{index % 10}", "marker": "o", "label": method}
    return {**default, **METHOD_STYLES.get(method, {})}


def _figure(n_rows: int, n_cols: int, width: float = 4.2, height: float = 3.3) -> tuple[Figure, np.ndarray]:
    fig = Figure(figsize=(width * n_cols, height * n_rows), layout="constrained")
    FigureCanvasAgg(fig)
    axes = np.atleast_2d(fig.subplots(n_rows, n_cols, squeeze=False))
    return fig, axes


def _save(fig: Figure, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110, bbox_inches="tight")  # a wide title is not clipped in a one-column figure
    return path


def _value(row: Row, key: str) -> float:
    v = row.get(key)
    return math.nan if v is None else float(v)


def _errorbar(
    ax: Axes, rows: Sequence[Row], x_key: str, metric: str, method: str, index: int, dodge: float = 0.0
) -> None:
    """Mean with its 95 % CI; ``dodge`` shifts the x positions so that methods' bars do not overlap."""
    rows = sorted(rows, key=lambda r: r[x_key])
    x = np.array([r[x_key] for r in rows], dtype=float) + dodge
    y = np.array([_value(r, metric) for r in rows])
    low = np.array([_value(r, f"{metric}_ci95_low") for r in rows])
    high = np.array([_value(r, f"{metric}_ci95_high") for r in rows])
    err = np.vstack([np.nan_to_num(y - low), np.nan_to_num(high - y)])
    style = _style(method, index)
    ax.errorbar(x, y, yerr=np.clip(err, 0, None), capsize=3, linewidth=1.5, markersize=5, **style)


def _dodge(index: int, n_methods: int, step: float) -> float:
    return (index - (n_methods - 1) / 2) * step


def _by_method(rows: Sequence[Row], methods: Sequence[str] | None) -> list[tuple[str, list[Row]]]:
    order = list(dict.fromkeys([*(methods or ()), *(r["method"] for r in rows)]))
    return [(m, [r for r in rows if r["method"] == m]) for m in order if any(r["method"] == m for r in rows)]


# ---------------------------------------------------------------------------------- TensorBoard
def _written_at(path: Path) -> tuple[float, str]:
    """When an event file was begun: the Unix time in its name (``events.out.tfevents.<time>.<host>...``),
    which a copy keeps (``cp -r`` and ``scp`` reset the modification time); else its modification time."""
    parts = path.name.split(".")
    try:
        return float(parts[3]), path.name
    except (IndexError, ValueError):
        return path.stat().st_mtime, path.name


def read_tensorboard(folder: str | Path, tags: Sequence[str]) -> dict[str, list[tuple[int, float]]]:
    """Scalars of every event file under ``folder`` (a resumed run may have several), by step.

    :param folder: a TensorBoard log folder (searched recursively).
    :param tags: scalar tags to read, e.g. ``"hunt/fleet_reward"``.
    :return: ``{tag: [(step, value), ...]}`` sorted by step, later files winning on equal steps;
        tags without data are left out.
    """
    folder = Path(folder)
    files = sorted(folder.rglob("events.out.tfevents.*"), key=_written_at) if folder.is_dir() else []
    if not files:
        return {}
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    out: dict[str, dict[int, float]] = {}
    for path in files:
        acc = EventAccumulator(str(path), size_guidance={"scalars": 0})
        acc.Reload()
        available = set(acc.Tags().get("scalars", []))
        for tag in tags:
            if tag in available:
                points = out.setdefault(tag, {})
                for event in acc.Scalars(tag):
                    points[int(event.step)] = float(event.value)
    return {tag: sorted(points.items()) for tag, points in out.items() if points}


# ---------------------------------------------------------------------------------- figures
def plot_training_curves(curves: Sequence[Row], path: str | Path, methods: Sequence[str] | None = None) -> Path | None:
    """Training reward per step (and success rate) against timesteps, per scenario (Fig. 14).

    :param curves: rows ``method, scenario, seed, tag, step, value``.
    :param path: PNG file.
    :param methods: legend order.
    :return: the file, or None without curves.
    """
    reward = [c for c in curves if c["tag"] == "hunt/fleet_reward"]
    if not reward:
        return None
    from .config import parse_scenario

    scenarios = sorted({c["scenario"] for c in reward}, key=lambda s: parse_scenario(s)[0])
    has_success = any(c["tag"] == "hunt/success_rate" for c in curves)
    fig, axes = _figure(2 if has_success else 1, len(scenarios))
    for col, scenario in enumerate(scenarios):
        for row, (tag, ylabel) in enumerate(
            [("hunt/fleet_reward", "reward per step (training)"), ("hunt/success_rate", "success rate (training)")][
                : 2 if has_success else 1
            ]
        ):
            ax = axes[row, col]
            rows = [c for c in curves if c["scenario"] == scenario and c["tag"] == tag]
            for index, (method, mrows) in enumerate(_by_method(rows, methods)):
                _curve(ax, mrows, method, index)
            ax.set_xlabel("timesteps (all agents)")
            ax.set_ylabel(ylabel)
            ax.grid(alpha=0.3)
            if row == 0:
                ax.set_title(scenario.replace("v", " vs "))
    axes[0, 0].legend(fontsize=8)
    # Rollouts sample actions and play at the run's curriculum difficulty (if it has one), not the evaluation's.
    fig.suptitle("Training curves\n(rollouts: sampled actions, at each run's curriculum difficulty)", fontsize=10)
    return _save(fig, Path(path))


def _curve(ax: Axes, rows: Sequence[Row], method: str, index: int) -> None:
    """Mean over seeds on the union of their steps (each seed interpolated), with a min-max band."""
    seeds = sorted({r["seed"] for r in rows})
    series = []
    for seed in seeds:
        pts = sorted((r["step"], r["value"]) for r in rows if r["seed"] == seed)
        series.append((np.array([p[0] for p in pts], float), np.array([p[1] for p in pts], float)))
    grid = np.unique(np.concatenate([s[0] for s in series]))
    # Only the steps every seed reached: a mean over fewer seeds at the end would be misleading.
    grid = grid[grid <= min(s[0].max() for s in series)]
    stacked = np.vstack([np.interp(grid, x, y) for x, y in series])
    style = _style(method, index)
    ax.plot(grid, stacked.mean(axis=0), color=style["color"], label=style["label"], linewidth=1.5)
    if len(series) > 1:
        ax.fill_between(grid, stacked.min(axis=0), stacked.max(axis=0), color=style["color"], alpha=0.15)


def _vs_size(
    rows: Sequence[Row],
    path: Path,
    panels: Sequence[tuple[str, str]],
    title: str,
    methods: Sequence[str] | None,
    xlabel: str = "fleet size (USVs v evaders)",
) -> Path | None:
    if not rows:
        return None
    fig, axes = _figure(1, len(panels))
    ticks = {int(r["n_usvs"]): r["scenario"] for r in rows}
    sizes = sorted(ticks)
    step = 0.012 * (max(sizes) - min(sizes) or 1)
    groups = _by_method(rows, methods)
    for col, (metric, ylabel) in enumerate(panels):
        ax = axes[0, col]
        for index, (method, mrows) in enumerate(groups):
            _errorbar(ax, mrows, "n_usvs", metric, method, index, _dodge(index, len(groups), step))
        ax.set_xticks(sizes, [ticks[n] for n in sizes])
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    fig.suptitle(title, fontsize=10)
    return _save(fig, path)


def plot_scaling(rows: Sequence[Row], path: str | Path, methods: Sequence[str] | None = None) -> Path | None:
    """Reward per step and completion time against fleet size, each trained on its size (Fig. 15).

    :param rows: summary rows of the scaling experiment.
    :param path: PNG file.
    :param methods: legend order.
    :return: the file, or None without rows.
    """
    panels = [("reward_per_step", "reward per step"), ("completion_time_s", "completion time (s)")]
    return _vs_size(rows, Path(path), panels, "Scaling: trained and evaluated on each fleet size", methods)


def plot_generalization(rows: Sequence[Row], path: str | Path, methods: Sequence[str] | None = None) -> Path | None:
    """Reward per step, completion time and success rate of models moved to larger fleets (Fig. 16).

    :param rows: summary rows of the generalization experiment.
    :param path: PNG file.
    :param methods: legend order.
    :return: the file, or None without rows.
    """
    trained = sorted({r["train_scenario"] for r in rows if r.get("train_scenario")})
    panels = [
        ("reward_per_step", "reward per step"),
        ("completion_time_s", "completion time (s)"),
        ("success_rate", "success rate"),
    ]
    title = f"Generalisation: trained on {', '.join(trained) or '-'}, evaluated unchanged"
    return _vs_size(rows, Path(path), panels, title, methods)


def plot_robustness(rows: Sequence[Row], path: str | Path, methods: Sequence[str] | None = None) -> Path | None:
    """Completion time and efficiency against the number of node failures (Tables 5 and 6).

    :param rows: summary rows of the robustness experiment.
    :param path: PNG file.
    :param methods: legend order.
    :return: the file, or None without rows.
    """
    if not rows:
        return None
    fig, axes = _figure(1, 2)
    failures = sorted({int(r["failures"]) for r in rows})
    groups = _by_method(rows, methods)
    for index, (method, mrows) in enumerate(groups):
        dodge = _dodge(index, len(groups), 0.04)
        _errorbar(axes[0, 0], mrows, "failures", "completion_time_s", method, index, dodge)
        mrows = sorted(mrows, key=lambda r: r["failures"])
        style = _style(method, index)
        axes[0, 1].plot(
            [r["failures"] for r in mrows], [_value(r, "efficiency") for r in mrows], linewidth=1.5, **style
        )
    for ax, ylabel in zip(axes[0], ("completion time (s)", "efficiency (reward/step vs no failure)"), strict=True):
        ax.set_xticks(failures)
        ax.set_xlabel("failed USVs")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    scenario = rows[0]["scenario"]
    interval = rows[-1].get("failure_interval")
    every = f" every {interval:g} s" if interval else ""
    fig.suptitle(f"Robustness: {scenario}, one USV failing{every}", fontsize=10)
    return _save(fig, Path(path))


def plot_checkpoint_curve(
    rows: Sequence[Row] | Mapping[str, Sequence[Row]],
    path: str | Path,
    threshold: float | None = None,
    title: str = "",
) -> Path | None:
    """Success rate (with its interval) and completion time of one run's checkpoints against PPO timesteps.

    :param rows: rows of ``benchmarks/checkpoint_curve.py`` (``ppo_timesteps``, ``success_rate``,
        ``success_ci95`` (low, high), ``completion_time_s``; the warm start is the row at 0), or
        ``{label: rows}`` for several curves, e.g. one per block of evaluation seeds.
    :param path: PNG file.
    :param threshold: draw this success rate as a dashed line (e.g. the 0.8 of the targets).
    :param title: figure title.
    :return: the file, or None without rows.
    """
    series = dict(rows) if isinstance(rows, Mapping) else {"": rows}
    series = {label: sorted(r, key=lambda x: x["ppo_timesteps"]) for label, r in series.items() if r}
    if not series:
        return None
    fig, axes = _figure(1, 2)
    palette = [m["color"] for m in METHOD_STYLES.values()]
    for index, (label, srows) in enumerate(series.items()):
        steps = np.array([r["ppo_timesteps"] for r in srows], float)
        success = np.array([r["success_rate"] for r in srows], float)
        low, high = (np.array([r["success_ci95"][i] for r in srows], float) for i in (0, 1))
        style = {"color": palette[index % len(palette)], "marker": "o", "label": label or None}
        dodge = (index - (len(series) - 1) / 2) * 0.01 * max(steps.max(), 1.0)  # keep error bars apart
        axes[0, 0].errorbar(steps + dodge, success, yerr=[success - low, high - success], capsize=3, **style)
        axes[0, 1].plot(steps, [r["completion_time_s"] for r in srows], **style)
    if threshold is not None:
        axes[0, 0].axhline(threshold, color="black", linestyle="--", linewidth=1, label=f"success {threshold:.2f}")
    if threshold is not None or len(series) > 1:
        axes[0, 0].legend(fontsize=8)
    axes[0, 0].set_ylim(-0.02, 1.02)
    for ax, ylabel in zip(axes[0], ("success rate (evaluation)", "completion time (s)"), strict=True):
        ax.set_xlabel("PPO timesteps (all agents; 0 = warm start)")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
    fig.suptitle(title or "Checkpoints of one run", fontsize=10)
    return _save(fig, Path(path))


def plot_all(
    summary: Sequence[Row], curves: Sequence[Row], folder: str | Path, methods: Sequence[str] | None = None
) -> dict[str, Path]:
    """Every figure the data allows.

    :param summary: summary rows of :mod:`usvhunt_sb3.compare` (any experiments).
    :param curves: training curve rows.
    :param folder: output folder.
    :param methods: legend order.
    :return: ``{name: path}`` of the written PNGs.
    """
    folder = Path(folder)
    out: dict[str, Path] = {}
    by_exp: dict[str, list[Row]] = {}
    for row in summary:
        by_exp.setdefault(row["experiment"], []).append(row)
    jobs = {
        "training_curves": lambda: plot_training_curves(curves, folder / "training_curves.png", methods),
        "scaling": lambda: plot_scaling(by_exp.get("scaling", []), folder / "scaling.png", methods),
        "generalization": lambda: plot_generalization(
            by_exp.get("generalization", []), folder / "generalization.png", methods
        ),
        "robustness": lambda: plot_robustness(by_exp.get("robustness", []), folder / "robustness.png", methods),
    }
    for name, make in jobs.items():
        path = make()
        if path is not None:
            out[f"plot_{name}"] = path
    return out
