"""Rendering of the hunting world: live frames, episode videos and trajectory plots.

Three entry points, all drawn with matplotlib from the environment's ``trajectory`` (a list
of snapshot dicts, one per decision step, index 0 = reset; see ``USVHuntEnv._snapshot``):

- :class:`Renderer`: the frame of the last snapshot with fading trajectory tails, on a
  world-aligned, equal-aspect view that follows the action (as in Xia et al. 2023,
  Figs. 11-13). ``rgb_array`` draws offscreen on an Agg canvas (no pyplot state, safe
  headless and in parallel processes); ``human`` shows a pyplot window.
- :func:`plot_trajectories`: a static plot of a whole episode (Fig. 17 style): full paths,
  start, capture and failure points, final hunting circles.
- :func:`record_episode`: run one episode with a batched policy and write a GIF/MP4 and the
  trajectory PNG.

Colours: USVs blue, failed USVs black (hollow, with an x), evaders red, captured evaders
grey; the dashed circle around an uncaptured evader is its hunting radius ``d_cap``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection, PolyCollection
from matplotlib.colors import to_rgba
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle
from matplotlib.ticker import MaxNLocator

from ..config import HuntConfig

__all__ = [
    "Renderer",
    "plot_trajectories",
    "record_episode",
    "render_frames",
    "save_frames",
    "save_frames_gif",
    "VIDEO_EXTENSIONS",
    "PLOT_EXTENSIONS",
]

Snapshot = Mapping[str, np.ndarray]

VIDEO_EXTENSIONS = (".gif", ".mp4")
PLOT_EXTENSIONS = (".png", ".pdf", ".svg")

USV_COLOR = "#1f5fbf"
FAILED_COLOR = "#111111"
EVADER_COLOR = "#d62728"
CAPTURED_COLOR = "#8c8c8c"
SEA_COLOR = "#f4f8fb"

# Marker outlines in units of the marker length, pointing along +x (the heading).
_USV_SHAPE = np.array([[0.6, 0.0], [-0.4, 0.32], [-0.4, -0.32]])
_EVADER_SHAPE = np.array([[0.6, 0.0], [-0.4, 0.4], [-0.15, 0.0], [-0.4, -0.4]])


def _oriented(shape: np.ndarray, xy: np.ndarray, psi: np.ndarray, length: float) -> np.ndarray:
    """Marker polygons rotated to the headings ``psi`` and placed at ``xy``.

    :param shape: (V, 2) outline in marker-length units, pointing along +x.
    :param xy: (K, 2) positions.
    :param psi: (K,) headings (rad).
    :param length: marker length in data units (m).
    :return: (K, V, 2) polygon vertices.
    """
    c, s = np.cos(psi)[:, None], np.sin(psi)[:, None]
    x, y = shape[None, :, 0] * length, shape[None, :, 1] * length
    return np.stack([xy[:, None, 0] + c * x - s * y, xy[:, None, 1] + s * x + c * y], axis=-1)


def _first_true(flags: np.ndarray) -> np.ndarray:
    """Index of the first True along axis 0 of a (T, K) bool array, -1 where never True."""
    hit = flags.any(axis=0)
    return np.where(hit, np.argmax(flags, axis=0), -1)


def _check_extension(path: str | Path, allowed: Sequence[str], what: str) -> str:
    ext = Path(path).suffix.lower()
    if ext not in allowed:
        raise ValueError(f"{what} path {str(path)!r} has extension {ext!r}; allowed: {', '.join(allowed)}")
    return ext


class Renderer:
    """Draws the last snapshot of a trajectory with fading tails; reuses its figure.

    The view is world-aligned with equal aspect and follows the action: it fits every
    entity (and the hunting circles) with a margin, never shows less than ``min_extent``,
    and its centre and size move smoothly in simulated time (time constant ``smoothing``),
    growing at once whenever an entity would otherwise leave it. A trajectory that is
    shorter or older than the previous one (a new episode) snaps the view.

    :param config: the world's parameters (only used for defaults; snapshots carry the rest).
    :param render_mode: ``"rgb_array"`` (offscreen Agg canvas, :meth:`render` returns an
        ``(H, W, 3)`` uint8 array) or ``"human"`` (a pyplot window, returns ``None``).
    :param size: frame size in pixels: ``S`` for a square frame or ``(width, height)``.
    :param tail_seconds: length of the trajectory tails (s of simulated time).
    :param min_extent: smallest width/height of the view (m).
    :param margin: fraction of the entities' span added on each side (at least 60 m).
    :param smoothing: time constant (s of simulated time) of the view's motion; 0 disables it.
    :param dpi: dots per inch of the figure (fonts scale with it).
    :param pause: seconds :func:`matplotlib.pyplot.pause` waits per ``human`` frame.
    :raises ValueError: on an unknown ``render_mode`` or a bad size.
    """

    def __init__(
        self,
        config: HuntConfig | None = None,
        render_mode: str = "rgb_array",
        *,
        size: int | tuple[int, int] = 600,
        tail_seconds: float = 60.0,
        min_extent: float = 1000.0,
        margin: float = 0.12,
        smoothing: float = 4.0,
        dpi: int = 100,
        pause: float = 1e-3,
    ) -> None:
        if render_mode not in ("rgb_array", "human"):
            raise ValueError(f"render_mode={render_mode!r} is not supported; use 'rgb_array' or 'human'")
        width, height = (size, size) if isinstance(size, int | np.integer) else size
        if int(width) < 64 or int(height) < 64:
            raise ValueError(f"size={size!r} is too small: width and height must be >= 64 pixels")
        self.config = config or HuntConfig()
        self.render_mode = render_mode
        self.width, self.height = int(width), int(height)
        self.tail_seconds = float(tail_seconds)
        self.min_extent = float(min_extent)
        self.margin = float(margin)
        self.smoothing = float(smoothing)
        self.dpi = int(dpi)
        self.pause = float(pause)
        self.fig: Figure | None = None
        self.ax: Axes | None = None
        self._shape: tuple[int, int] | None = None  # (N, M) the artists were built for
        self._view: tuple[np.ndarray, float, float, int] | None = None  # centre, half height, t, len
        self.usv_artist: PolyCollection
        self.failed_artist: PolyCollection
        self.failed_x: Line2D
        self.evader_artist: PolyCollection
        self.tails: LineCollection
        self.circles: list[Circle] = []
        self.overlay: Any = None

    # ------------------------------------------------------------------ figure
    def _make_figure(self) -> None:
        figsize = (self.width / self.dpi, self.height / self.dpi)
        if self.render_mode == "human":
            import matplotlib.pyplot as plt

            self.fig = plt.figure(figsize=figsize, dpi=self.dpi)
        else:
            self.fig = Figure(figsize=figsize, dpi=self.dpi)
            FigureCanvasAgg(self.fig)
        self.ax = self.fig.add_axes((0.1, 0.06, 0.88, 0.92))
        self._shape = None

    def _build_artists(self, n: int, m: int) -> None:
        """(Re)create the artists for N USVs and M evaders on a cleared axes."""
        ax = self.ax
        assert ax is not None
        ax.clear()
        ax.set_facecolor(SEA_COLOR)
        ax.grid(True, color="white", linewidth=1.0)
        ax.set_axisbelow(True)
        ax.tick_params(labelsize=7, direction="in", pad=2)
        for axis in (ax.xaxis, ax.yaxis):  # fewer tick labels: they are most of the drawing time
            axis.set_major_locator(MaxNLocator(nbins=6, steps=[1, 2, 2.5, 5, 10]))
        self.tails = LineCollection([], linewidths=1.4, capstyle="round", zorder=2)
        ax.add_collection(self.tails)
        self.circles = []
        for _ in range(m):
            circle = Circle((0.0, 0.0), 1.0, fill=False, linestyle=(0, (4, 3)), linewidth=1.0, zorder=3)
            circle.set_edgecolor(to_rgba(EVADER_COLOR, 0.7))
            ax.add_patch(circle)
            self.circles.append(circle)
        self.usv_artist = PolyCollection([], facecolors=USV_COLOR, edgecolors="#0b2a5c", linewidths=0.6, zorder=5)
        self.failed_artist = PolyCollection([], facecolors="none", edgecolors=FAILED_COLOR, linewidths=1.2, zorder=5)
        self.evader_artist = PolyCollection([], edgecolors="#3a0b0b", linewidths=0.6, zorder=6)
        for artist in (self.usv_artist, self.failed_artist, self.evader_artist):
            ax.add_collection(artist)
        (self.failed_x,) = ax.plot([], [], linestyle="none", marker="x", color=FAILED_COLOR, markersize=6, zorder=7)
        self.overlay = ax.text(
            0.015,
            0.985,
            "",
            transform=ax.transAxes,
            ha="left",
            va="top",
            fontsize=9,
            family="monospace",
            zorder=10,
            bbox={"boxstyle": "round,pad=0.3", "facecolor": "white", "alpha": 0.85, "edgecolor": "#999999"},
        )
        self._shape = (n, m)

    # ------------------------------------------------------------------ view
    def _fit_view(self, trajectory: Sequence[Snapshot]) -> tuple[float, float, float, float]:
        """Axis limits (x0, x1, y0, y1) for the last snapshot, smoothed against the previous frame."""
        snap = trajectory[-1]
        t = float(snap["t"])
        d_cap = float(snap["d_cap"])
        pts = [np.asarray(snap["usv_xy"], dtype=float), np.asarray(snap["evader_xy"], dtype=float)]
        pad = [np.zeros(len(pts[0])), np.where(np.asarray(snap["captured"], dtype=bool), 0.0, d_cap)]
        xy, r = np.concatenate(pts), np.concatenate(pad)
        lo, hi = (xy - r[:, None]).min(axis=0), (xy + r[:, None]).max(axis=0)
        span = hi - lo
        extra = np.maximum(self.margin * span.max(), 60.0)
        aspect = self._axes_aspect()  # width / height in pixels
        target_c = (lo + hi) / 2.0
        target_h = max((span[1] / 2 + extra), (span[0] / 2 + extra) / aspect, self.min_extent / 2 / min(aspect, 1.0))

        prev = self._view
        if prev is None or len(trajectory) < prev[3] or t < prev[2] or self.smoothing <= 0.0:
            centre, half = target_c, target_h
        else:
            a = 1.0 - math.exp(-(t - prev[2]) / self.smoothing)
            centre = prev[0] + a * (target_c - prev[0])
            half = prev[1] + a * (target_h - prev[1])
            # Never let an entity out: grow at once (about the smoothed centre) if needed.
            need_y = max(hi[1] - centre[1], centre[1] - lo[1]) + 0.5 * extra
            need_x = max(hi[0] - centre[0], centre[0] - lo[0]) + 0.5 * extra
            half = max(half, need_y, need_x / aspect)
        self._view = (np.asarray(centre, dtype=float), float(half), t, len(trajectory))
        half_w = half * aspect
        return centre[0] - half_w, centre[0] + half_w, centre[1] - half, centre[1] + half

    def _axes_aspect(self) -> float:
        assert self.fig is not None and self.ax is not None
        pos = self.ax.get_position()
        w, h = self.fig.get_size_inches()
        return float((pos.width * w) / (pos.height * h))

    # ------------------------------------------------------------------ drawing
    def _draw_tails(self, trajectory: Sequence[Snapshot], t_now: float) -> None:
        k0 = len(trajectory) - 1
        while k0 > 0 and float(trajectory[k0 - 1]["t"]) >= t_now - self.tail_seconds - 1e-9:
            k0 -= 1
        window = trajectory[k0:]
        if len(window) < 2:
            self.tails.set_segments([])
            return
        last = trajectory[-1]
        pts = np.concatenate(
            [np.stack([s["usv_xy"] for s in window]), np.stack([s["evader_xy"] for s in window])], axis=1
        )  # (T, N + M, 2)
        times = np.array([float(s["t"]) for s in window])
        base = np.array(
            [to_rgba(USV_COLOR if a else FAILED_COLOR) for a in np.asarray(last["usv_active"], dtype=bool)]
            + [to_rgba(CAPTURED_COLOR if c else EVADER_COLOR) for c in np.asarray(last["captured"], dtype=bool)]
        )
        segs = np.stack([pts[:-1], pts[1:]], axis=2).transpose(1, 0, 2, 3)  # (K, T-1, 2, 2)
        age = (t_now - times[1:]) / max(self.tail_seconds, 1e-9)
        alpha = 0.85 * np.clip(1.0 - age, 0.0, 1.0) ** 1.5 + 0.05
        colors = np.repeat(base[:, None, :], len(alpha), axis=1)
        colors[..., 3] = alpha[None, :]
        self.tails.set_segments(segs.reshape(-1, 2, 2))
        self.tails.set_color(colors.reshape(-1, 4))

    def _draw(self, trajectory: Sequence[Snapshot]) -> None:
        if not trajectory:
            raise ValueError("the trajectory is empty: nothing to render (call env.reset() first)")
        snap = trajectory[-1]
        usv_xy, usv_psi = np.asarray(snap["usv_xy"], dtype=float), np.asarray(snap["usv_psi"], dtype=float)
        ev_xy, ev_psi = np.asarray(snap["evader_xy"], dtype=float), np.asarray(snap["evader_psi"], dtype=float)
        active = np.asarray(snap["usv_active"], dtype=bool)
        captured = np.asarray(snap["captured"], dtype=bool)
        t, d_cap = float(snap["t"]), float(snap["d_cap"])
        n, m = len(usv_xy), len(ev_xy)
        if self.fig is None:
            self._make_figure()
        if self._shape != (n, m):
            self._build_artists(n, m)
        ax = self.ax
        assert ax is not None

        x0, x1, y0, y1 = self._fit_view(trajectory)
        ax.set_xlim(x0, x1)
        ax.set_ylim(y0, y1)
        length = 0.03 * (y1 - y0)  # marker length: a constant fraction of the view

        self._draw_tails(trajectory, t)
        self.usv_artist.set_verts(_oriented(_USV_SHAPE, usv_xy[active], usv_psi[active], length))
        self.failed_artist.set_verts(_oriented(_USV_SHAPE, usv_xy[~active], usv_psi[~active], length))
        self.failed_x.set_data(usv_xy[~active, 0], usv_xy[~active, 1])
        self.evader_artist.set_verts(_oriented(_EVADER_SHAPE, ev_xy, ev_psi, 1.1 * length))
        self.evader_artist.set_facecolors([CAPTURED_COLOR if c else EVADER_COLOR for c in captured])
        for circle, xy, c in zip(self.circles, ev_xy, captured, strict=True):
            circle.set_center((float(xy[0]), float(xy[1])))
            circle.set_radius(d_cap)
            circle.set_visible(not c)
        self.overlay.set_text(
            f"t = {t:5.0f} s   captured {int(captured.sum())}/{m}   active USVs {int(active.sum())}/{n}"
        )

    def render(self, trajectory: Sequence[Snapshot]) -> np.ndarray | None:
        """Draw the last snapshot of ``trajectory`` (with the tails of the ones before it).

        :param trajectory: snapshots, oldest first (``env.trajectory`` or a prefix of it).
        :return: ``rgb_array``: an ``(height, width, 3)`` uint8 frame; ``human``: ``None``.
        :raises ValueError: if ``trajectory`` is empty.
        """
        if self.render_mode == "human" and self.fig is not None:
            import matplotlib.pyplot as plt

            if not plt.fignum_exists(self.fig.number):  # the user closed the window: open a new one
                self.fig, self._view = None, None
        self._draw(trajectory)
        assert self.fig is not None
        if self.render_mode == "human":
            import matplotlib.pyplot as plt

            self.fig.canvas.draw_idle()
            plt.pause(self.pause)
            return None
        canvas = self.fig.canvas
        canvas.draw()
        frame = np.asarray(canvas.buffer_rgba())[..., :3]
        if frame.shape[:2] != (self.height, self.width):  # float rounding of the figure size
            out = np.full((self.height, self.width, 3), 255, dtype=np.uint8)
            h, w = min(self.height, frame.shape[0]), min(self.width, frame.shape[1])
            out[:h, :w] = frame[:h, :w]
            return out
        return frame.copy()

    def reset_view(self) -> None:
        """Forget the smoothed view so that the next frame fits its snapshot exactly."""
        self._view = None

    def close(self) -> None:
        """Release the figure (closes the window in ``human`` mode)."""
        if self.fig is not None and self.render_mode == "human":
            import matplotlib.pyplot as plt

            plt.close(self.fig)
        self.fig, self.ax, self._shape, self._view = None, None, None, None


# ---------------------------------------------------------------------- static plot
def plot_trajectories(
    trajectory: Sequence[Snapshot],
    config: HuntConfig | None = None,
    path: str | Path | None = None,
    ax: Axes | None = None,
    title: str | None = None,
) -> Figure:
    """Plot a whole episode: paths, start/capture/failure points and the final hunting circles.

    USV paths are drawn in shades of blue, evader paths in shades of red, start points as
    hollow circles, final poses as oriented markers; a grey X with its time marks where an
    evader was captured, a black x with its time where a USV failed.

    :param trajectory: the episode's snapshots (``env.trajectory``), oldest first.
    :param config: the world's parameters (for the default title); optional.
    :param path: if given, save the figure there (``.png``, ``.pdf`` or ``.svg``; PNG at 120 dpi).
    :param ax: axes to draw on; ``None`` creates a new offscreen (Agg) figure.
    :param title: the title; ``None`` gives scenario, duration and captures.
    :return: the figure drawn on.
    :raises ValueError: on an empty trajectory or a bad file extension.
    """
    if not trajectory:
        raise ValueError("the trajectory is empty: nothing to plot")
    if path is not None:
        _check_extension(path, PLOT_EXTENSIONS, "plot")
    if ax is None:
        fig = Figure(figsize=(7.0, 7.0), dpi=120)
        FigureCanvasAgg(fig)
        ax = fig.add_subplot(1, 1, 1)
    fig = ax.figure
    usv = np.stack([s["usv_xy"] for s in trajectory]).astype(float)  # (T, N, 2)
    ev = np.stack([s["evader_xy"] for s in trajectory]).astype(float)  # (T, M, 2)
    active = np.stack([s["usv_active"] for s in trajectory]).astype(bool)
    captured = np.stack([s["captured"] for s in trajectory]).astype(bool)
    times = np.array([float(s["t"]) for s in trajectory])
    last = trajectory[-1]
    n, m = usv.shape[1], ev.shape[1]
    blues = [(0.05 + 0.35 * f, 0.25 + 0.35 * f, 0.75 + 0.2 * f) for f in np.linspace(0.0, 1.0, max(n, 2))]
    reds = [(0.7 + 0.25 * f, 0.1 + 0.35 * f, 0.1 + 0.25 * f) for f in np.linspace(0.0, 1.0, max(m, 2))]

    ax.set_facecolor(SEA_COLOR)
    ax.grid(True, color="white", linewidth=1.0)
    ax.set_axisbelow(True)
    for i in range(n):
        ax.plot(usv[:, i, 0], usv[:, i, 1], color=blues[i], linewidth=1.3, zorder=2)
    for j in range(m):
        ax.plot(ev[:, j, 0], ev[:, j, 1], color=reds[j], linewidth=1.6, zorder=3)
    ax.scatter(usv[0, :, 0], usv[0, :, 1], s=28, facecolors="none", edgecolors=USV_COLOR, zorder=4)
    ax.scatter(ev[0, :, 0], ev[0, :, 1], s=36, facecolors="none", edgecolors=EVADER_COLOR, zorder=4)

    span = float(np.ptp(np.concatenate([usv.reshape(-1, 2), ev.reshape(-1, 2)]), axis=0).max())
    length = 0.03 * max(span, 500.0)
    act_end = active[-1]
    cap_end = captured[-1]
    psi_u = np.asarray(last["usv_psi"], dtype=float)
    psi_e = np.asarray(last["evader_psi"], dtype=float)
    ax.add_collection(
        PolyCollection(
            _oriented(_USV_SHAPE, usv[-1], psi_u, length),
            facecolors=[USV_COLOR if a else "none" for a in act_end],
            edgecolors=["#0b2a5c" if a else FAILED_COLOR for a in act_end],
            linewidths=0.8,
            zorder=5,
        )
    )
    ax.add_collection(
        PolyCollection(
            _oriented(_EVADER_SHAPE, ev[-1], psi_e, 1.1 * length),
            facecolors=[CAPTURED_COLOR if c else EVADER_COLOR for c in cap_end],
            edgecolors="#3a0b0b",
            linewidths=0.6,
            zorder=6,
        )
    )
    d_cap = float(last["d_cap"])
    for j in range(m):
        color = CAPTURED_COLOR if cap_end[j] else EVADER_COLOR
        ax.add_patch(Circle(tuple(ev[-1, j]), d_cap, fill=False, linestyle="--", linewidth=1.0, edgecolor=color))

    # a translucent white box keeps the labels legible over the trajectories
    box = {"boxstyle": "round,pad=0.15", "facecolor": "white", "edgecolor": "none", "alpha": 0.75}
    label_kw: dict[str, Any] = {
        "fontsize": 8,
        "textcoords": "offset points",
        "xytext": (6, 6),
        "zorder": 9,
        "bbox": box,
    }
    for j, k in enumerate(_first_true(captured)):
        if k >= 0:
            x, y = ev[k, j]
            ax.scatter([x], [y], marker="X", s=90, color=CAPTURED_COLOR, edgecolors="black", linewidths=0.6, zorder=8)
            ax.annotate(f"{times[k]:.0f} s", (x, y), color="#444444", **label_kw)
    for i, k in enumerate(_first_true(~active)):
        if k >= 0:
            x, y = usv[k, i]
            ax.scatter([x], [y], marker="x", s=60, color=FAILED_COLOR, linewidths=1.5, zorder=8)
            ax.annotate(f"fail {times[k]:.0f} s", (x, y), color=FAILED_COLOR, **label_kw)

    ax.set_aspect("equal", adjustable="datalim")
    ax.autoscale_view()
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    if title is None:
        scenario = config.scenario if config is not None else f"{n}v{m}"
        n_cap, n_act = int(cap_end.sum()), int(act_end.sum())
        title = f"{scenario}: t = {times[-1]:.0f} s, captured {n_cap}/{m}, active USVs {n_act}/{n}"
    ax.set_title(title, fontsize=10)
    handles = [
        Line2D([], [], color=USV_COLOR, marker="^", linewidth=1.3, label="USV"),
        Line2D([], [], color=EVADER_COLOR, marker="D", markersize=5, linewidth=1.6, label="evader"),
        Line2D([], [], color="grey", marker="o", markerfacecolor="none", linestyle="none", label="start"),
        Line2D([], [], color=CAPTURED_COLOR, marker="X", markeredgecolor="black", linestyle="none", label="capture"),
        Line2D([], [], color=EVADER_COLOR, linestyle="--", linewidth=1.0, label="d_cap"),
    ]
    if (~active[-1]).any():
        handles.append(Line2D([], [], color=FAILED_COLOR, marker="x", linestyle="none", label="failure"))
    ax.legend(handles=handles, loc="best", fontsize=8, framealpha=0.85)
    if path is not None:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path, dpi=120, bbox_inches="tight")
    return fig


# ---------------------------------------------------------------------- videos
def render_frames(
    trajectory: Sequence[Snapshot],
    config: HuntConfig | None = None,
    frame_every: int = 1,
    size: int | tuple[int, int] = 600,
    progress: bool = False,
) -> list[np.ndarray]:
    """Render frames of a recorded trajectory offscreen, one per ``frame_every`` steps.

    :param trajectory: the episode's snapshots, oldest first.
    :param config: the world's parameters.
    :param frame_every: draw snapshots ``0, frame_every, 2 frame_every, ...``; the last
        snapshot is always drawn.
    :param size: frame size (see :class:`Renderer`).
    :param progress: a tqdm bar over the frames (a 12v6 episode takes half a minute).
    :return: ``(H, W, 3)`` uint8 frames.
    """
    if frame_every < 1:
        raise ValueError(f"frame_every={frame_every!r} must be an integer >= 1")
    indices = list(range(0, len(trajectory), frame_every))
    if indices and indices[-1] != len(trajectory) - 1:
        indices.append(len(trajectory) - 1)
    renderer = Renderer(config, "rgb_array", size=size)
    if progress:
        from tqdm.auto import tqdm

        indices = tqdm(indices, desc="render", unit="frame")
    try:
        frames = [renderer.render(trajectory[: k + 1]) for k in indices]
    finally:
        renderer.close()
    return [f for f in frames if f is not None]


def save_frames_gif(frames: Sequence[np.ndarray], path: str | Path, fps: float = 10.0) -> None:
    """Write frames as a looping GIF (Pillow).

    :param frames: ``(H, W, 3)`` uint8 frames, all the same size.
    :param path: output path (``.gif``).
    :param fps: frames per second (GIF delays are rounded to 10 ms).
    """
    from PIL import Image

    if not frames:
        raise ValueError("no frames to write")
    images = [Image.fromarray(np.asarray(f, dtype=np.uint8)) for f in frames]
    duration = max(int(round(1000.0 / fps)), 20)
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    images[0].save(path, save_all=True, append_images=images[1:], duration=duration, loop=0, optimize=False)


def _require_ffmpeg() -> None:
    try:
        import imageio_ffmpeg  # noqa: F401
    except ImportError as exc:
        raise RuntimeError(
            "writing .mp4 needs the ffmpeg plugin of imageio: `pip install imageio-ffmpeg`, or save a .gif instead"
        ) from exc


def save_frames(frames: Sequence[np.ndarray], path: str | Path, fps: float = 10.0) -> None:
    """Write frames as a GIF or an MP4, chosen by the extension of ``path``.

    :param frames: ``(H, W, 3)`` uint8 frames, all the same size.
    :param path: output path, ``.gif`` (Pillow) or ``.mp4`` (imageio-ffmpeg, H.264).
    :param fps: frames per second.
    :raises ValueError: on another extension.
    :raises RuntimeError: for ``.mp4`` when imageio-ffmpeg is not installed.
    """
    ext = _check_extension(path, VIDEO_EXTENSIONS, "video")
    if ext == ".gif":
        save_frames_gif(frames, path, fps)
        return
    _require_ffmpeg()
    import imageio.v2 as imageio

    if not frames:
        raise ValueError("no frames to write")
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    with imageio.get_writer(path, fps=fps, codec="libx264", pixelformat="yuv420p", macro_block_size=1) as writer:
        for frame in frames:
            h, w = frame.shape[:2]  # yuv420p needs even sizes: pad with white
            if h % 2 or w % 2:
                frame = np.pad(frame, ((0, h % 2), (0, w % 2), (0, 0)), constant_values=255)
            writer.append_data(np.asarray(frame, dtype=np.uint8))


def record_episode(
    env: Any,
    policy: Callable[[dict[str, np.ndarray]], np.ndarray],
    seed: int | None = 0,
    path_video: str | Path | None = None,
    path_png: str | Path | None = None,
    fps: float = 10.0,
    max_steps: int | None = None,
    frame_every: int = 1,
    size: int | tuple[int, int] = 600,
    progress: bool = False,
) -> dict[str, Any]:
    """Run one episode with a batched policy, then write its video and trajectory plot.

    The policy loop does no drawing: frames are rendered afterwards from the recorded
    trajectory with an offscreen :class:`Renderer`, whatever ``env.render_mode`` is.

    :param env: a :class:`~usvhunt_sb3.envs.usv_hunt.USVHuntEnv`.
    :param policy: ``policy(obs_batch) -> (N, 2)`` actions, with ``obs_batch`` from
        :func:`~usvhunt_sb3.policies.scripted.stack_observations` over ``env.possible_agents``;
        its ``reset()`` is called first if it has one.
    :param seed: reset seed of the episode.
    :param path_video: ``.gif`` or ``.mp4`` path, or ``None`` for no video.
    :param path_png: trajectory plot path (``.png``, ``.pdf``, ``.svg``), or ``None``.
    :param fps: frames per second of the video.
    :param max_steps: stop after this many steps (``None``: run until the episode ends).
    :param frame_every: one video frame per this many steps (the last step is always drawn).
    :param size: frame size in pixels (see :class:`Renderer`).
    :param progress: a progress bar over the video's frames.
    :return: ``env.episode_metrics()`` plus ``frames`` (video frame count, 0 without a video),
        ``path_video`` and ``path_png`` (strings or ``None``).
    :raises ValueError: on a bad extension, ``frame_every`` or action shape.
    :raises RuntimeError: for ``.mp4`` without imageio-ffmpeg.
    """
    from ..policies.scripted import stack_observations

    if path_video is not None and _check_extension(path_video, VIDEO_EXTENSIONS, "video") == ".mp4":
        _require_ffmpeg()  # fail before running the episode
    if path_png is not None:
        _check_extension(path_png, PLOT_EXTENSIONS, "plot")
    if int(frame_every) < 1:
        raise ValueError(f"frame_every={frame_every!r} must be an integer >= 1")

    agents = list(env.possible_agents)
    if callable(getattr(policy, "reset", None)):
        policy.reset()  # type: ignore[attr-defined]
    obs, _ = env.reset(seed=seed)
    steps = 0
    while env.agents and (max_steps is None or steps < max_steps):
        actions = np.asarray(policy(stack_observations(obs, agents)), dtype=np.float64)
        if actions.shape != (len(agents), 2):
            raise ValueError(f"the policy returned actions of shape {actions.shape}; expected ({len(agents)}, 2)")
        obs, _, terminations, truncations, _ = env.step({a: actions[i] for i, a in enumerate(agents)})
        steps += 1
        if all(terminations.values()) or all(truncations.values()):
            break

    trajectory = list(env.trajectory)
    n_frames = 0
    if path_video is not None:
        frames = render_frames(trajectory, env.config, frame_every=int(frame_every), size=size, progress=progress)
        save_frames(frames, path_video, fps)
        n_frames = len(frames)
    if path_png is not None:
        plot_trajectories(trajectory, env.config, path=path_png)
    metrics = dict(env.episode_metrics())
    metrics.update(
        frames=n_frames,
        path_video=None if path_video is None else str(path_video),
        path_png=None if path_png is None else str(path_png),
    )
    return metrics
