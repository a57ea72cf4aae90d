"""``bench basin --axis rot|trans``: basin of attraction of the refinement (the paper's Figs. 8-9).

A basin sweep is a runner run with a ``perturbed`` initialization and a different tabulation:
- ``rot``: GT rotated about a random axis by an angle uniform in ±45° (no translation), AUC per 5° bin of
  the initial rotation angle;
- ``trans``: GT translated uniformly in ±5 cm per axis (no rotation), AUC per 10 % bin of the pixel overlap
  (IoU, ``metrics.mask_overlap_pct``) of the initial vs GT silhouettes.
Outputs in ``--out DIR``: ``basin_<axis>.csv`` (``bin,count,ADD,ADD-S``, AUC percent; also ``.md``/``.tex``),
``basin_<axis>.png`` / ``.pdf``, ``basin_<axis>.parquet`` (per instance) and the run directory ``run_<axis>/``.
"""
from __future__ import annotations

import argparse
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from bench.errors import InputError

AXES = {
    # axis: (init spec template, per-instance column binned, x label)
    "rot": ("perturbed:{rot_deg:g},0,{seed}", "rot_init_deg", "Angular perturbation [°]"),
    "trans": ("perturbed:0,{trans_m:g},{seed}", "overlap_init_pct", "Pixel overlap [%]"),
}
MAX_ROT_DEG = 45.0
MAX_TRANS_M = 0.05


@dataclass
class BasinResult:
    table: pd.DataFrame        # bin,count,ADD,ADD-S (percent)
    instances: pd.DataFrame    # the run's per-instance rows
    paths: dict[str, Path]
    caption: str = ""          # how it was made (says SYNTHETIC on synthetic data)


def init_spec(axis: str, seed: int) -> str:
    """The ``perturbed`` initialization of an axis (rotation only, or translation only)."""
    if axis not in AXES:
        raise InputError(None, f"unknown axis {axis!r}; choose rot or trans", "--axis")
    return AXES[axis][0].format(rot_deg=MAX_ROT_DEG, trans_m=MAX_TRANS_M, seed=seed)


def basin_edges(axis: str) -> np.ndarray:
    import metrics.basin as mb

    return mb.bin_edges_rotation_deg(5.0, MAX_ROT_DEG) if axis == "rot" else mb.bin_edges_overlap_pct(10.0)


def tabulate(instances: pd.DataFrame, axis: str) -> pd.DataFrame:
    """Basin table of refined ADD / ADD-S AUC per bin of the axis' initial-error column (GT rows only)."""
    from metrics.basin import basin_table

    rows = instances[instances["class_id"] > 0]
    return basin_table(rows[AXES[axis][1]].to_numpy(float), rows["add_refined"].to_numpy(float),
                       rows["adds_refined"].to_numpy(float), basin_edges(axis))


def plot_basin(table: pd.DataFrame, axis: str, caption: str, out_stem: Path) -> list[Path]:
    """Grouped bars (ADD, ADD-S) per bin with values on top and counts under the labels; PNG and PDF."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    x = np.arange(len(table))
    fig, ax = plt.subplots(figsize=(7.0, 4.2))
    for k, (col, colour) in enumerate((("ADD", "#3465a4"), ("ADD-S", "#cc0000"))):
        vals = table[col].to_numpy(float)
        bars = ax.bar(x + (k - 0.5) * 0.38, np.nan_to_num(vals), 0.38, label=col, color=colour)
        for b, v in zip(bars, vals):
            if np.isfinite(v):
                ax.text(b.get_x() + b.get_width() / 2, b.get_height() + 1, f"{v:.1f}", ha="center", va="bottom",
                        fontsize=7, rotation=90)
    ax.set_xticks(x, [f"{b}\nn={c}" for b, c in zip(table["bin"], table["count"])], fontsize=7)
    ax.set_ylim(0, 115)
    ax.set_ylabel("Area under Curve (AUC)")
    ax.set_xlabel(AXES[axis][2])
    ax.legend(loc="lower left" if axis == "rot" else "lower right")
    ax.set_title(caption, fontsize=7, wrap=True)
    fig.tight_layout()
    paths = []
    for suffix in (".png", ".pdf"):
        path = out_stem.with_suffix(suffix)
        fig.savefig(path, dpi=150)
        paths.append(path)
    plt.close(fig)
    return paths


def basin(axis: str, out: str | Path, config_kwargs: dict, run_kwargs: dict | None = None) -> BasinResult:
    """Run the ``axis`` sweep with the runner into ``out/run_<axis>`` and tabulate/plot it in ``out``.

    ``config_kwargs``: :class:`bench.runner.RunConfig` fields except ``init`` (set from the axis and
    ``seed``); ``run_kwargs``: :func:`bench.runner.run` keywords (workers, executor, resume, ...).
    """
    from bench.runner import RunConfig, run
    from bench.runner.merge import method_caption
    from bench.tables_io import write_table

    out = Path(out)
    config = RunConfig(init=init_spec(axis, config_kwargs.get("seed", 0)), **config_kwargs)
    result = run(config, out / f"run_{axis}", **(run_kwargs or {}))
    if result.merged is None:
        raise InputError(out / f"run_{axis}", "run not complete (slices unfinished); cannot tabulate")
    table = tabulate(result.merged.instances, axis)
    caption = f"basin ({axis}): " + method_caption(result.merged.info)
    paths = write_table(table, out, f"basin_{axis}", caption=caption)
    parquet = out / f"basin_{axis}.parquet"
    shutil.copyfile(out / f"run_{axis}" / "instances.parquet", parquet)
    paths["parquet"] = parquet
    for p in plot_basin(table, axis, caption, out / f"basin_{axis}"):
        paths[p.suffix.lstrip(".")] = p
    return BasinResult(table, result.merged.instances, paths, caption)


def add_arguments(p: argparse.ArgumentParser) -> None:
    from bench.runner import add_common_arguments

    p.add_argument("--axis", choices=tuple(AXES), required=True,
                   help="rot: ±45° about a random axis, 5° bins; trans: ±5 cm per axis, 10 %% overlap bins")
    p.add_argument("--out", default=None, help="output folder (default runs/basin-<axis>)")
    add_common_arguments(p)


def main(args) -> int:
    from bench.runner import config_from_args, execution_from_args

    config = config_from_args(args, init=init_spec(args.axis, args.seed))
    kwargs = config.to_dict()
    kwargs.pop("init")
    kwargs["extra"] = tuple(sorted(kwargs["extra"].items()))
    out = Path(args.out) if args.out else Path("runs") / f"basin-{args.axis}"
    res = basin(args.axis, out, kwargs, execution_from_args(args))
    print(res.caption)
    print(res.table.to_string(index=False, float_format=lambda v: f"{v:.1f}"))
    print(f"bench basin: wrote {res.paths['csv']}, {res.paths['png']}, {res.paths['pdf']}")
    return 0
