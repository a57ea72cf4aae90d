"""bench eval --plot: a publication layout (tick labels on every panel, no empty panel, the footer inside the
figure, ADD(-S) drawn with ADD-S for the symmetric classes)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from bench.curves import CURVES, grid_shape, plot_accuracy_curves

NAMES = [f"{i:03d}_object" for i in range(1, 22)]


@pytest.mark.parametrize("n", [1, 2, 5, 6, 21, 22])
def test_grid_leaves_one_or_two_spare_cells_and_is_not_a_column(n):
    rows, cols = grid_shape(n)
    assert 1 <= rows * cols - n <= 2 or cols == 6
    assert cols >= min(6, int(np.ceil(np.sqrt(n + 1))))


def test_every_panel_is_labelled_and_none_is_empty(tmp_path, monkeypatch):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rng = np.random.default_rng(0)
    inst = pd.DataFrame(
        {
            "class_id": np.repeat([1, 13, 14, 21, 5], 8),
            "add": rng.uniform(0, 0.12, 40),
            "adds": rng.uniform(0, 0.05, 40),
        }
    )
    captured = {}
    real_savefig = plt.Figure.savefig

    def spy(fig, path, **kw):
        captured["fig"] = fig
        return real_savefig(fig, path, **kw)

    monkeypatch.setattr(plt.Figure, "savefig", spy)
    caption = "bench eval: a caption long enough to wrap " * 6
    paths = plot_accuracy_curves(inst, NAMES, caption, tmp_path / "c", symmetric={13})
    fig = captured["fig"]
    fig.canvas.draw()
    panels = [ax for ax in fig.axes if ax.lines]
    assert len(panels) == 6  # 5 classes + ALL
    for ax in panels:
        assert len(ax.lines) == len(CURVES) == 3  # ADD, ADD-S, ADD(-S)
        assert any(t.get_text() for t in ax.get_xticklabels()) and ax.get_xlabel()
        assert any(t.get_text() for t in ax.get_yticklabels())
    rest = [ax for ax in fig.axes if not ax.lines]
    assert rest and all(ax.get_legend() is not None or ax.texts for ax in rest)  # legend / how to read
    bowl = next(ax for ax in panels if ax.get_title().startswith("013_"))
    assert np.array_equal(bowl.lines[2].get_ydata(), bowl.lines[1].get_ydata())  # symmetric: ADD(-S) = ADD-S
    mug = next(ax for ax in panels if ax.get_title().startswith("014_"))
    assert np.array_equal(mug.lines[2].get_ydata(), mug.lines[0].get_ydata())  # not symmetric: = ADD
    footer = fig.texts[-1].get_window_extent()
    assert footer.y0 >= 0 and footer.x1 <= fig.bbox.x1
    assert all(ax.get_window_extent().y0 > footer.y1 for ax in panels)  # the footer sits below
    assert paths[0].stat().st_size > 10_000
