"""Accuracy-vs-threshold curves of the YCB_Video_toolbox (``bench eval --plot``): one panel per class and one
for ``ALL`` (every instance pooled), ADD and ADD-S, thresholds 0-10 cm, the AUC in each legend."""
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


def plot_accuracy_curves(instances: pd.DataFrame, class_names: list[str], caption: str, out_stem: Path,
                         max_threshold: float = 0.1) -> list[Path]:
    """PNG and PDF (``out_stem``.png/.pdf) of the curves of ``instances`` (columns ``class_id``, ``add``,
    ``adds``, metres); returns the paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from metrics import vocap_auc

    panels = [(class_names[c - 1], instances[instances["class_id"] == c])
              for c in sorted(int(v) for v in instances["class_id"].unique())]
    panels.append(("ALL", instances))
    cols = min(5, len(panels))
    rows = -(-len(panels) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(2.6 * cols, 2.3 * rows + 0.5), squeeze=False, sharex=True,
                             sharey=True)
    for ax, (name, part) in zip(axes.ravel(), panels):
        for col, label, colour in (("add", "ADD", "#3465a4"), ("adds", "ADD-S", "#cc0000")):
            t, acc = accuracy_curve(part[col], max_threshold)
            auc = 100 * vocap_auc(part[col], max_threshold)
            ax.plot(100 * t, 100 * acc, color=colour, lw=1.2, label=f"{label} AUC {auc:.1f}")
        ax.set_title(f"{name} (n={len(part)})", fontsize=7, fontweight="bold" if name == "ALL" else None)
        ax.set_xlim(0, 100 * max_threshold)
        ax.set_ylim(0, 100)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=6, loc="lower right")
        ax.tick_params(labelsize=6)
    for ax in axes.ravel()[len(panels):]:
        ax.axis("off")
    for ax in axes[-1]:
        ax.set_xlabel("threshold [cm]", fontsize=7)
    for ax in axes[:, 0]:
        ax.set_ylabel("accuracy [%]", fontsize=7)
    fig.text(0.01, 0.005, "\n".join(textwrap.wrap(caption, 40 * cols)), fontsize=6, va="bottom")
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    paths = []
    for suffix in (".png", ".pdf"):
        path = Path(out_stem).with_suffix(suffix)
        fig.savefig(path, dpi=110)
        paths.append(path)
    plt.close(fig)
    return paths
