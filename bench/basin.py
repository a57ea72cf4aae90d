"""``bench basin --axis rot|trans``: basin of attraction of the refinement (the paper's Figs. 8-9).

A basin sweep is a runner run with a ``perturbed`` initialization and a different tabulation:
- ``rot``: GT rotated about a random axis by up to 45° (no translation), AUC per 5° bin of the initial
  rotation angle;
- ``trans``: GT translated by up to 5 cm along a random direction (no rotation), AUC per bin of the pixel
  overlap (IoU, ``metrics.mask_overlap_pct``) of the initial vs GT silhouettes: :data:`TRANS_EDGES_PCT`, 10 %
  bins from 40 % up and one (0-40] bin, since a shift of at most 5 cm rarely takes the IoU below 40 % (16 of
  synth-mini's 112 objects), so each bin of the default sweep holds at least 10.
Every sweep is stratified (``perturbed:...,strata=N,sample=k``, N = the axis' bins): the objects are dealt over
the N equal strata of the perturbation size in keyframe order, so one draw per object (the default) puts
floor(n/N) or ceil(n/N) objects in every rotation bin (12 or 13 of synth-mini's 112), and ``samples_per_object``
K runs K such sweeps (K = N: every object once in every stratum, so once in every rotation bin; the IoU
bins are not the strata of the shift length, so the translation bins fill less evenly). A bin with fewer than
``min_count`` (default :data:`MIN_COUNT`) instances gets no AUC: the CSV leaves its AUC cells empty (NaN)
beside its count, the Markdown/LaTeX say ``n < 10``, the plot draws no bar but its count, and the rule is
printed under the plot.
Outputs in ``--out DIR``: ``basin_<axis>.csv`` (``bin,count,init ADD,init ADD-S,ADD,ADD-S``, AUC percent of the
initial and the refined poses; also ``.md``/``.tex`` and ``basin_<axis>.provenance.txt``), ``basin_<axis>.png``
/ ``.pdf``, ``basin_<axis>.parquet`` (per instance, with its ``sample``) and the run directories
``run_<axis>/`` (``run_<axis>_sK/`` for K > 1). docs/outputs.md describes every column.
"""

from __future__ import annotations

import argparse
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from bench.errors import InputError
from bench.inits.from_gt import PERTURB_ROT_DEG, PERTURB_TRANS_M

log = logging.getLogger(__name__)

AXES = {
    # axis: (init spec template, per-instance column binned, x label)
    "rot": ("perturbed:{rot_deg:g},0,{seed}", "rot_init_deg", "Angular perturbation [°]"),
    "trans": (
        "perturbed:0,{trans_m:g},{seed}",
        "overlap_init_pct",
        "Pixel overlap of init and GT silhouettes (IoU) [%]",
    ),
}
TRANS_EDGES_PCT = (0.0, 40.0, 50.0, 60.0, 70.0, 80.0, 90.0, 100.0)
"""Bin edges of the translation basin (IoU percent), chosen so the default sweep on synth-mini fills every bin."""
MIN_COUNT = 10
"""``--min-count``: a bin with fewer instances shows no AUC (the toolbox's right-endpoint step sum gives one
instance with an error below 10 cm an AUC of 100: on a handful of instances the number is noise)."""
AUC_COLUMNS = ["init ADD", "init ADD-S", "ADD", "ADD-S"]
BASIN_COLUMNS = ["bin", "count", "init ADD", "init ADD-S", "ADD", "ADD-S"]


@dataclass
class BasinResult:
    table: pd.DataFrame  # BASIN_COLUMNS (percent)
    instances: pd.DataFrame  # the run's per-instance rows
    paths: dict[str, Path]
    caption: str = ""  # how it was made (says SYNTHETIC on synthetic data)


def init_spec(axis: str, seed: int, strata: int = 0, sample: int = 0) -> str:
    """The ``perturbed`` initialization of an axis (rotation only, or translation only); ``strata`` > 0 makes
    it the ``sample``-th stratified draw."""
    if axis not in AXES:
        raise InputError(None, f"unknown axis {axis!r}; choose rot or trans", "--axis")
    spec = AXES[axis][0].format(rot_deg=PERTURB_ROT_DEG, trans_m=PERTURB_TRANS_M, seed=seed)
    return spec + (f",strata={strata},sample={sample}" if strata else "")


def basin_edges(axis: str) -> np.ndarray:
    import metrics.basin as mb

    return mb.bin_edges_rotation_deg(5.0, PERTURB_ROT_DEG) if axis == "rot" else np.asarray(TRANS_EDGES_PCT)


def min_count_rule(min_count: int) -> str:
    """The sentence every basin output states: what a bin below the minimum count shows."""
    return (
        f"Bins with fewer than {min_count} instances show no AUC, only their count (n < {min_count}: "
        "with few instances the toolbox AUC is noise; one instance below 10 cm scores 100)."
    )


def tabulate(instances: pd.DataFrame, axis: str, min_count: int = MIN_COUNT) -> pd.DataFrame:
    """Basin table (:data:`BASIN_COLUMNS`): ADD / ADD-S AUC of the initial and of the refined poses per bin of
    the axis' initial-error column (GT rows only); NaN AUCs in bins with fewer than ``min_count`` instances."""
    from metrics.basin import basin_table

    rows = instances[instances["class_id"] > 0]
    x, edges = rows[AXES[axis][1]].to_numpy(float), basin_edges(axis)
    init = basin_table(x, rows["add_init"].to_numpy(float), rows["adds_init"].to_numpy(float), edges)
    refined = basin_table(x, rows["add_refined"].to_numpy(float), rows["adds_refined"].to_numpy(float), edges)
    out = pd.DataFrame(
        {
            "bin": refined["bin"],
            "count": refined["count"],
            "init ADD": init["ADD"],
            "init ADD-S": init["ADD-S"],
            "ADD": refined["ADD"],
            "ADD-S": refined["ADD-S"],
        }
    )[BASIN_COLUMNS]
    out = out.copy()
    out.loc[out["count"] < min_count, AUC_COLUMNS] = np.nan
    return out


def display_table(table: pd.DataFrame, min_count: int = MIN_COUNT) -> pd.DataFrame:
    """The basin table as the Markdown/LaTeX show it: one decimal, and ``n < MIN`` in the AUC cells of a bin
    below the minimum count."""
    from bench.tables_io import format_value

    shown = table.copy()
    small = shown["count"].to_numpy() < min_count
    for col in AUC_COLUMNS:
        shown[col] = [f"n < {min_count}" if s else format_value(float(v)) for v, s in zip(table[col], small)]
    return shown


def plot_basin(table: pd.DataFrame, axis: str, caption: str, out_stem: Path, min_count: int = MIN_COUNT) -> list[Path]:
    """Grouped bars per bin: init ADD / ADD-S (light) beside refined ADD / ADD-S, values on top, counts under
    the labels; a bin below ``min_count`` instances gets no bar, only ``n = <count>`` and ``n < MIN`` where its
    bars would be; the rule (:func:`min_count_rule`) and the caption under the axes; PNG and PDF."""
    import textwrap

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    x = np.arange(len(table))
    counts = table["count"].to_numpy()
    small = counts < min_count
    series = (("init ADD", "#a9c4e6"), ("init ADD-S", "#f0a8a8"), ("ADD", "#3465a4"), ("ADD-S", "#cc0000"))
    width = 0.2
    fig, ax = plt.subplots(figsize=(8.0, 4.8))
    for k, (col, colour) in enumerate(series):
        vals = np.where(small, np.nan, table[col].to_numpy(float))
        shown = np.flatnonzero(np.isfinite(vals))
        bars = ax.bar(x[shown] + (k - 1.5) * width, vals[shown], width, color=colour)
        for b, v in zip(bars, vals[shown]):
            ax.text(
                b.get_x() + b.get_width() / 2,
                b.get_height() + 1,
                f"{v:.1f}",
                ha="center",
                va="bottom",
                fontsize=6,
                rotation=90,
            )
    for i in np.flatnonzero(small):
        ax.text(
            x[i],
            4,
            f"n = {counts[i]}\n(n < {min_count}:\nno AUC)",
            ha="center",
            va="bottom",
            fontsize=7,
            color="#555555",
        )
    labels = [f"{b}\nn={c}" for b, c in zip(table["bin"], counts)]
    ax.set_xticks(x, labels, fontsize=7)
    ax.set_xlim(-0.6, len(table) - 0.4)
    ax.set_ylim(0, 118)
    ax.set_ylabel("Area under Curve (AUC) [%]")
    ax.set_xlabel(AXES[axis][2])
    handles = [Patch(facecolor=colour) for _, colour in series]
    names = [col if col.startswith("init") else "refined " + col for col, _ in series]
    ax.legend(handles, names, loc="lower center", bbox_to_anchor=(0.5, 1.0), ncol=len(names), fontsize=7, frameon=False)
    note = min_count_rule(min_count) + " " + caption
    lines = textwrap.wrap(note, 150)
    fig.text(0.01, 0.01, "\n".join(lines), fontsize=6, va="bottom")
    fig.tight_layout(rect=(0, 0.02 + 0.022 * len(lines), 1, 1))
    paths = []
    for suffix in (".png", ".pdf"):
        path = out_stem.with_suffix(suffix)
        fig.savefig(path, dpi=150)
        paths.append(path)
    plt.close(fig)
    return paths


def basin(
    axis: str, out: str | Path, config, *, samples_per_object: int = 1, min_count: int = MIN_COUNT, **run_kwargs
) -> BasinResult:
    """Run the ``axis`` sweep with the runner into ``out/run_<axis>`` and tabulate/plot it in ``out``.

    Args:
        axis: ``"rot"`` or ``"trans"`` (:data:`AXES`).
        out: output folder (created).
        config: the :class:`bench.runner.RunConfig` of the method; its ``init`` is replaced by the axis'
            perturbation (:func:`init_spec`, from ``config.seed``) and ``overlap`` set for the trans axis.
        samples_per_object: K > 1: K runs ``out/run_<axis>_s<k>`` (each stratified over the axis' bins),
            pooled into one table.
        min_count: bins with fewer instances show no AUC (``--min-count``).
        run_kwargs: :func:`bench.runner.run` keywords (workers, executor, resume, progress, quiet, ...).
    Returns:
        a :class:`BasinResult`: the table (:data:`BASIN_COLUMNS`, percent), pooled instances and paths.
    """
    import dataclasses

    from bench.runner import run
    from bench.runner.merge import method_caption
    from bench.runner.shards import write_shard
    from bench.tables_io import write_table

    if samples_per_object < 1:
        raise InputError(None, f"must be >= 1, got {samples_per_object}", "--samples-per-object")
    if min_count < 1:
        raise InputError(None, f"must be >= 1, got {min_count}", "--min-count")
    out = Path(out)
    # Only the translation axis bins by the silhouette overlap, so only it pays for the scoring renders.
    overlap = AXES[axis][1] == "overlap_init_pct"
    strata = len(basin_edges(axis)) - 1
    parts, infos = [], []
    for k in range(samples_per_object):
        run_dir = out / (f"run_{axis}" if samples_per_object == 1 else f"run_{axis}_s{k}")
        part = dataclasses.replace(config, init=init_spec(axis, config.seed, strata, k), overlap=overlap)
        result = run(part, run_dir, **run_kwargs)
        if result.merged is None:
            raise InputError(run_dir, "run not complete (slices unfinished); cannot tabulate")
        parts.append(result.merged.instances.assign(sample=k))
        infos.append(result.merged.info)
    instances = pd.concat(parts, ignore_index=True)
    table = tabulate(instances, axis, min_count)
    caption = f"basin ({axis}): " + method_caption(infos[0])
    caption += (
        f"; {samples_per_object} sample{'s' if samples_per_object > 1 else ''} per object, sizes "
        f"stratified over {strata} strata"
    )
    paths = write_table(
        table,
        out,
        f"basin_{axis}",
        caption=caption,
        display=display_table(table, min_count),
        note=min_count_rule(min_count),
    )
    parquet = out / f"basin_{axis}.parquet"
    write_shard(parquet, instances, {"caption": caption, "runs": [i["config_hash"] for i in infos]})
    paths["parquet"] = parquet
    for p in plot_basin(table, axis, caption, out / f"basin_{axis}", min_count):
        paths[p.suffix.lstrip(".")] = p
    return BasinResult(table, instances, paths, caption)


def add_arguments(p: argparse.ArgumentParser) -> None:
    from bench.runner import add_common_arguments

    p.add_argument(
        "--axis",
        choices=tuple(AXES),
        required=True,
        help="rot: up to 45° about a random axis, 5° bins; trans: up to 5 cm along a random direction, "
        "IoU bins (0-40], then 10 %%",
    )
    p.add_argument("--out", default=None, help="output folder (default runs/basin-<axis>)")
    p.add_argument(
        "--samples-per-object",
        type=int,
        default=1,
        metavar="K",
        help="K perturbations per object, sizes stratified over the bins (K runs; default 1: the "
        "objects dealt evenly over the bins)",
    )
    p.add_argument(
        "--min-count",
        type=int,
        default=MIN_COUNT,
        metavar="N",
        help=f"bins with fewer instances show no AUC, only their count (default {MIN_COUNT})",
    )
    add_common_arguments(p)


def main(args) -> int:
    from bench.runner import config_from_args, execution_from_args
    from bench.runner.lock import run_lock
    from bench.runner.processes import terminated_status

    config = config_from_args(args, init=init_spec(args.axis, args.seed))
    out = Path(args.out) if args.out else Path("runs") / f"basin-{args.axis}"

    def body():
        with run_lock(out, command="basin"):  # one sweep per --out (each run also locks its own folder)
            return basin(
                args.axis,
                out,
                config,
                samples_per_object=args.samples_per_object,
                min_count=args.min_count,
                **execution_from_args(args),
            )

    res = terminated_status("basin", body, "finished shards are kept; rerun the same command to resume")
    if isinstance(res, int):
        return res
    log.info(res.caption)
    log.info(display_table(res.table, args.min_count).to_string(index=False))
    log.info(min_count_rule(args.min_count))
    log.info(f"bench basin: wrote {res.paths['csv']}, {res.paths['png']}, {res.paths['pdf']}")
    return 0
