"""Tests of the renderer, the trajectory plot and episode recording (headless, Agg)."""

from __future__ import annotations

import sys

import numpy as np
import pytest
from matplotlib.colors import to_rgba
from matplotlib.figure import Figure
from PIL import Image

from usvhunt_sb3.config import HuntConfig
from usvhunt_sb3.envs.rendering import (
    CAPTURED_COLOR,
    EVADER_COLOR,
    Renderer,
    plot_trajectories,
    record_episode,
    save_frames,
)
from usvhunt_sb3.envs.usv_hunt import USVHuntEnv
from usvhunt_sb3.policies.scripted import HeuristicPolicy


def zeros(env: USVHuntEnv) -> dict[str, np.ndarray]:
    return {a: np.zeros(2) for a in env.possible_agents}


def surrounded_env() -> USVHuntEnv:
    """3v1 with three resting USVs evenly at 100 m around the evader: captured on the first step."""
    env = USVHuntEnv(HuntConfig(n_usvs=3, n_evaders=1), render_mode="rgb_array")
    az = np.deg2rad([90.0, 210.0, 330.0])
    usv_xy = 100.0 * np.stack([np.cos(az), np.sin(az)], axis=1)
    env.reset(seed=0, options={"usv_xy": usv_xy, "evader_xy": np.zeros((1, 2)), "evader_psi": np.zeros(1)})
    return env


def evader_pixel(renderer: Renderer, snap: dict, frame: np.ndarray) -> np.ndarray:
    """Mean RGB of a 3x3 patch inside the drawn marker of evader 0."""
    xy, psi = snap["evader_xy"][0], float(snap["evader_psi"][0])
    length = 1.1 * 0.03 * np.diff(renderer.ax.get_ylim())[0]
    inside = xy + 0.15 * length * np.array([np.cos(psi), np.sin(psi)])  # between the notch and the tip
    px, py = renderer.ax.transData.transform(inside)
    row, col = int(round(frame.shape[0] - py)), int(round(px))
    return frame[row - 1 : row + 2, col - 1 : col + 2].reshape(-1, 3).mean(axis=0)


@pytest.mark.parametrize("scenario", [(3, 1), (6, 3)])
def test_rgb_frames_have_fixed_shape_and_change(scenario):
    n, m = scenario
    env = USVHuntEnv(HuntConfig(n_usvs=n, n_evaders=m), render_mode="rgb_array")
    env.reset(seed=1)
    first = env.render()
    for _ in range(3):
        env.step({a: np.array([1.0, 0.5]) for a in env.possible_agents})
    later = env.render()
    for frame in (first, later):
        assert isinstance(frame, np.ndarray) and frame.dtype == np.uint8 and frame.shape == (600, 600, 3)
    assert np.abs(first.astype(int) - later).sum() > 0
    env.close()
    assert env._renderer is None


def test_captured_evader_is_grey_and_loses_its_circle():
    env = surrounded_env()
    before = env.render()
    renderer = env._renderer
    red = evader_pixel(renderer, env.trajectory[-1], before)
    assert red[0] > red[1] + 80 and red[0] > red[2] + 80  # uncaptured: red
    assert renderer.circles[0].get_visible()

    env.step(zeros(env))
    assert env.captured.all()
    after = env.render()
    grey = evader_pixel(renderer, env.trajectory[-1], after)
    assert np.ptp(grey) < 15 and abs(grey.mean() - 0x8C) < 20  # captured: neutral mid grey
    assert np.allclose(renderer.evader_artist.get_facecolors()[0], to_rgba(CAPTURED_COLOR))
    assert not renderer.circles[0].get_visible()
    assert not np.allclose(to_rgba(CAPTURED_COLOR), to_rgba(EVADER_COLOR))
    env.close()


def test_failed_usvs_are_hollow_with_an_x():
    env = USVHuntEnv(HuntConfig(n_usvs=3, n_evaders=1, max_failures=1, failure_interval=1.0), render_mode="rgb_array")
    env.reset(seed=0)
    env.step(zeros(env))
    assert (~env.usv_active).sum() == 1
    env.render()
    renderer = env._renderer
    assert len(renderer.failed_artist.get_paths()) == 1 and len(renderer.usv_artist.get_paths()) == 2
    assert len(renderer.failed_x.get_xdata()) == 1
    env.close()


def test_renderer_size_view_and_errors():
    cfg = HuntConfig(n_usvs=3, n_evaders=1)
    env = USVHuntEnv(cfg)
    env.reset(seed=2)
    renderer = Renderer(cfg, "rgb_array", size=(320, 240))
    frame = renderer.render(env.trajectory)
    assert frame.shape == (240, 320, 3)
    # The view keeps every entity inside and spans at least min_extent.
    x0, x1 = renderer.ax.get_xlim()
    y0, y1 = renderer.ax.get_ylim()
    xy = np.concatenate([env.trajectory[-1]["usv_xy"], env.trajectory[-1]["evader_xy"]])
    assert (xy[:, 0] > x0).all() and (xy[:, 0] < x1).all() and (xy[:, 1] > y0).all() and (xy[:, 1] < y1).all()
    assert min(x1 - x0, y1 - y0) >= 1000.0 - 1e-6
    with pytest.raises(ValueError, match="empty"):
        renderer.render([])
    renderer.close()
    with pytest.raises(ValueError, match="rgb_array"):
        Renderer(cfg, "ansi")


def test_human_mode_returns_none_headless():
    import matplotlib.pyplot as plt

    plt.switch_backend("agg")
    env = USVHuntEnv(HuntConfig(n_usvs=3, n_evaders=1), render_mode="human")
    env.reset(seed=0)
    assert env.render() is None
    env.step(zeros(env))  # renders too
    assert len(plt.get_fignums()) == 1
    env.close()
    assert plt.get_fignums() == []


def test_record_episode_writes_gif_and_png(tmp_path):
    cfg = HuntConfig(n_usvs=3, n_evaders=1)
    env = USVHuntEnv(cfg)  # no render mode: recording renders offscreen anyway
    gif, png = tmp_path / "ep.gif", tmp_path / "ep.png"
    out = record_episode(env, HeuristicPolicy(cfg), seed=3, path_video=gif, path_png=png, max_steps=20, size=200)
    assert out["episode_steps"] == 20 and out["frames"] == 21  # the reset frame plus one per step
    assert out["path_video"] == str(gif) and out["path_png"] == str(png)
    assert {"is_success", "captures", "completion_time"} <= set(out)
    with Image.open(gif) as im:
        assert im.n_frames == 21 and im.size == (200, 200)
    assert png.stat().st_size > 1000
    with Image.open(png) as im:
        assert im.format == "PNG"

    out = record_episode(env, HeuristicPolicy(cfg), seed=3, path_video=gif, max_steps=20, frame_every=3, size=128)
    assert out["frames"] == 8 and out["path_png"] is None  # steps 0, 3, ..., 18 and the last one
    with Image.open(gif) as im:
        assert im.n_frames == 8


def test_bad_extensions_and_missing_ffmpeg(tmp_path, monkeypatch):
    cfg = HuntConfig(n_usvs=3, n_evaders=1)
    env = USVHuntEnv(cfg)
    with pytest.raises(ValueError, match=r"\.gif, \.mp4"):
        record_episode(env, HeuristicPolicy(cfg), path_video=tmp_path / "ep.avi", max_steps=2)
    with pytest.raises(ValueError, match=r"\.png"):
        record_episode(env, HeuristicPolicy(cfg), path_png=tmp_path / "ep.jpg", max_steps=2)
    monkeypatch.setitem(sys.modules, "imageio_ffmpeg", None)  # as if not installed
    with pytest.raises(RuntimeError, match="pip install imageio-ffmpeg"):
        record_episode(env, HeuristicPolicy(cfg), path_video=tmp_path / "ep.mp4", max_steps=2)
    with pytest.raises(RuntimeError, match="pip install imageio-ffmpeg"):
        save_frames([np.zeros((64, 64, 3), np.uint8)], tmp_path / "x.mp4")


def test_plot_trajectories_marks_captures(tmp_path):
    env = surrounded_env()
    env.step(zeros(env))  # captures the only evader: the episode ends
    fig = plot_trajectories(env.trajectory, env.config, path=tmp_path / "traj.png", title="surrounded")
    assert isinstance(fig, Figure)
    ax = fig.axes[0]
    assert ax.get_title() == "surrounded"
    assert any(t.get_text() == "1 s" for t in ax.texts)  # the capture time label
    assert (tmp_path / "traj.png").stat().st_size > 1000
    # Drawing onto given axes returns their figure.
    other = Figure()
    assert plot_trajectories(env.trajectory, ax=other.add_subplot()) is other
    with pytest.raises(ValueError, match="empty"):
        plot_trajectories([])
