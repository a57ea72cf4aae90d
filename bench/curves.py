"""Accuracy-vs-threshold curves of the YCB_Video_toolbox (``bench eval --plot``): one panel per class and one
for ``ALL`` (every instance pooled), ADD, ADD-S and ADD(-S) (ADD-S for the symmetric classes), thresholds
0-10 cm, each curve's AUC written in its panel.

Layout (a publication figure): every panel has its x and y tick labels; the grid has as few cells left over
as the panel count allows (:func:`grid_shape`), and the first left-over cell holds the one shared legend; the
caption sits in a footer sized to its wrapped lines."""

from __future__ import annotations

import textwrap
from pathlib import Path

import numpy as np
import pandas as pd


def accuracy_curve(distances, max_threshold: float = 0.1, points: int = 201) -> tuple[np.ndarray, np.ndarray]:
    """``(thresholds (points,) metres, accuracy (points,) in [0, 1])``: the share of instances with an error
    at most the threshold; misses (inf/NaN) stay in the denominator."""
    d = np.asarray(distances, dtype=np.float64).ravel()
    d = np.where(np.isfinite(d), d, np.inf)
    thresholds = np.linspace(0.0, max_threshold, points)
    if len(d) == 0:
        return thresholds, np.zeros(points)
    d.sort()
    return thresholds, np.searchsorted(d, thresholds, side="right") / len(d)


CURVES = (("add", "ADD", "#3465a4", "-"), ("adds", "ADD-S", "#cc0000", "-"), ("add(-s)", "ADD(-S)", "#2e7d32", "--"))
"""(column, name, colour, line style) of the plotted curves; ``add(-s)`` is made from ``add``/``adds``."""


READING_NOTE = (
    "accuracy: the share of a panel's instances whose error is at most the threshold (misses count as "
    "failures); AUC: the area under the curve up to 10 cm, percent (YCB_Video_toolbox VOCap); ADD(-S): "
    "ADD-S for the symmetric classes, ADD otherwise"
)


def grid_shape(n: int, max_cols: int = 6) -> tuple[int, int]:
    """``(rows, cols)`` for ``n`` panels plus at least one spare cell (for the legend): at least
    ``ceil(sqrt(n + 1))`` and at most ``max_cols`` columns, the fewest spare cells, then the fewest columns."""
    import math

    low = min(max_cols, math.ceil(math.sqrt(n + 1)))
    best = None
    for cols in range(low, max(low, min(max_cols, n + 1)) + 1):
        rows = -(-(n + 1) // cols)
        key = (rows * cols - n, cols)
        if best is None or key < best[0]:
            best = (key, (rows, cols))
    return best[1]


def plot_accuracy_curves(
    instances: pd.DataFrame,
    class_names: list[str],
    caption: str,
    out_stem: Path,
    max_threshold: float = 0.1,
    symmetric=None,
) -> list[Path]:
    """PNG and PDF (``out_stem``.png/.pdf) of the curves of ``instances`` (columns ``class_id``, ``add``,
    ``adds``, metres); ``symmetric``: the class ids whose ADD(-S) is ADD-S (default: PoseCNN's set, as
    ``bench eval``); returns the paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from metrics import symmetric_set

    symmetric = set(symmetric_set("posecnn") if symmetric is None else symmetric)
    instances = instances.assign(
        **{"add(-s)": np.where(instances["class_id"].isin(symmetric), instances["adds"], instances["add"])}
    )
    panels = [
        (class_names[c - 1], instances[instances["class_id"] == c])
        for c in sorted(int(v) for v in instances["class_id"].unique())
    ]
    panels.append(("ALL", instances))
    rows, cols = grid_shape(len(panels))
    lines = textwrap.wrap(caption, 30 * cols)
    footer = 0.12 * len(lines) + 0.1  # inches
    fig, axes = plt.subplots(rows, cols, figsize=(2.5 * cols, 2.35 * rows + footer), squeeze=False)
    for ax, (name, part) in zip(axes.ravel(), panels):
        _plot_panel(ax, name, part, max_threshold)
    spare = axes.ravel()[len(panels) :]
    _fill_spare_panels(fig, spare)
    fig.text(0.01, 0.02 / fig.get_figheight(), "\n".join(lines), fontsize=6, va="bottom")
    fig.tight_layout(rect=(0, footer / fig.get_figheight(), 1, 1), h_pad=0.6, w_pad=0.4)
    paths = []
    for suffix in (".png", ".pdf"):
        path = Path(out_stem).with_suffix(suffix)
        fig.savefig(path, dpi=110)
        paths.append(path)
    plt.close(fig)
    return paths


def _plot_panel(ax, name: str, part: pd.DataFrame, max_threshold: float) -> None:
    """One class's (or ALL's) panel: every curve of :data:`CURVES` with its AUC written in the corner."""
    from metrics import vocap_auc

    texts = []
    for col, label, colour, style in CURVES:
        t, acc = accuracy_curve(part[col], max_threshold)
        ax.plot(100 * t, 100 * acc, color=colour, ls=style, lw=1.2)
        texts.append((f"{label} {100 * vocap_auc(part[col], max_threshold):.1f}", colour))
    for k, (text, colour) in enumerate(texts):
        ax.text(
            0.97,
            0.05 + 0.1 * (len(texts) - 1 - k),
            text,
            transform=ax.transAxes,
            ha="right",
            fontsize=6,
            color=colour,
        )
    ax.set_title(f"{name} (n={len(part)})", fontsize=7, fontweight="bold" if name == "ALL" else None)
    ax.set_xlim(0, 100 * max_threshold)
    ax.set_ylim(0, 100)
    ax.grid(alpha=0.3)
    ax.tick_params(labelsize=6)
    ax.set_xlabel("threshold [cm]", fontsize=6, labelpad=1)
    ax.set_ylabel("accuracy [%]", fontsize=6, labelpad=1)


def _fill_spare_panels(fig, spare) -> None:
    """The grid's unused panels: the legend in the first, the reading note in the second, the rest removed."""
    from matplotlib.lines import Line2D

    for ax in spare:
        ax.axis("off")
    handles = [Line2D([], [], color=colour, ls=style, lw=1.5) for _, _, colour, style in CURVES]
    spare[0].legend(
        handles,
        [f"{name} (AUC in panel)" for _, name, _, _ in CURVES],
        loc="center",
        fontsize=7,
        frameon=False,
        title="accuracy vs threshold",
        title_fontsize=7,
    )
    if len(spare) > 1:
        spare[1].text(
            0.5,
            0.5,
            "\n".join(textwrap.wrap(READING_NOTE, 38)),
            ha="center",
            va="center",
            fontsize=6,
            transform=spare[1].transAxes,
        )
    for ax in spare[2:]:
        fig.delaxes(ax)
