"""benchmarks/plot_runs.py draws evaluation curves from TensorBoard logs."""

from __future__ import annotations

import pathlib
import runpy

import pytest
from PIL import Image


def _main():
    path = pathlib.Path(__file__).resolve().parents[1] / "benchmarks" / "plot_runs.py"
    return runpy.run_path(str(path), run_name="bench_plot_runs")["main"]


def test_plot_runs_reads_eval_scalars(tmp_path):
    from torch.utils.tensorboard import SummaryWriter

    run = tmp_path / "run" / "tb"
    writer = SummaryWriter(str(run))
    for step, value in ((100, 0.1), (200, 0.3)):
        writer.add_scalar("eval/success_rate", value, step)
        writer.add_scalar("eval/reward_per_step", -value, step)
    writer.close()
    out = _main()([f"mine={tmp_path / 'run'}", "--out", str(tmp_path / "c.png")])
    assert out.is_file() and Image.open(out).size[0] > 500
    import matplotlib.pyplot as plt

    assert plt.get_fignums() == []  # the figure is closed, not left in pyplot's state


def test_plot_runs_rejects_bad_runs(tmp_path, capsys):
    with pytest.raises(SystemExit):
        _main()([str(tmp_path), "--out", str(tmp_path / "c.png")])
    assert "expected label=run_dir" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    with pytest.raises(SystemExit):
        _main()([f"x={tmp_path / 'empty'}", "--out", str(tmp_path / "c.png")])
    assert "no eval/success_rate" in capsys.readouterr().err
    import matplotlib.pyplot as plt

    assert plt.get_fignums() == []
