"""``bench report RUN_DIR [RUN_DIR ...] --out DIR``: the paper's Table I, BOP CSVs and a qualitative figure.

- ``table1.{csv,md,tex}``: per class (then ``ALL`` pooled and ``MEAN`` class mean), for each run side by side:
  init ADD / ADD-S / ADD(-S) / <2cm (shown once for runs that refine the same init) and refined ADD (Δ) /
  ADD-S (Δ) / ADD(-S) / <2cm, AUC percent (``<2cm``: share of instances with ADD-S below 2 cm). LaTeX uses
  booktabs and coloured Δ (``xcolor``; a comment on its first line names both), the caption above the table.
  Runs are labelled by what differs between them (:func:`run_labels`: init, abstraction, preset, depth
  weight, render detail, iterations, checkpoint, data, frames, seed; the run folder's name when nothing does);
  one run alone by its init spec, plus its abstraction where that is not the learned one.
- ``bop/<METHOD>_ycbv-<SPLIT>.csv``: the refined poses of each run as a BOP results CSV (BOP model frame, mm),
  named as the BOP toolkit expects (``METHOD`` = ``arc6d-`` + the run label, no underscores; ``SPLIT`` the
  frames' split, :func:`bop_split`: ``test`` only for real frames of the test videos 0048-0059); ``score`` is
  the constant 1.0 (the refiner has no confidence; the init's score is not carried), ``time`` the frame's
  refinement seconds; ``<stem>.provenance.txt`` beside it.
- ``qualitative_<label>.png``: a few frames: observed image, init (red) and refined (green) silhouette
  outlines with GT in white (missed objects: GT outline in yellow, listed under the image), the observed abstract
  image A_O and the rendered one A_R at the refined poses.
Every file name is unique per run (:func:`run_file_stems`). docs/outputs.md describes every column.
"""

from __future__ import annotations

import argparse
import logging
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from bench.errors import InputError
from bench.tables_io import CSV_FLOAT_FORMAT, format_signed, format_value, latex_delta, latex_escape

log = logging.getLogger(__name__)

VALUE_KEYS = ["init ADD", "init ADD-S", "refined ADD", "delta ADD", "refined ADD-S", "delta ADD-S"]
EXTRA_KEYS = ["ADD(-S)", "<2cm"]
ALL_KEYS = VALUE_KEYS + [f"{p} {k}" for k in EXTRA_KEYS for p in ("init", "refined")]
INIT_KEYS = ["init ADD", "init ADD-S", "init ADD(-S)", "init <2cm"]


@dataclass
class ReportRun:
    run_dir: Path
    label: str
    info: dict
    instances: pd.DataFrame


def load_run(run_dir: str | Path) -> ReportRun:
    """A finished run (merged on the fly when ``instances.parquet`` is missing)."""
    from bench.runner.merge import INSTANCES_FILE, merge, read_merged_instances, read_run_info

    run_dir = Path(run_dir)
    info = read_run_info(run_dir)
    if (run_dir / INSTANCES_FILE).is_file():
        instances = read_merged_instances(run_dir, info)  # refused unless it is this run's merge
    else:
        from bench.runner.lock import run_lock

        with run_lock(run_dir, command="report", field="RUN_DIR"):
            instances = merge(run_dir, quiet=True).instances
    return ReportRun(run_dir, run_label(info), info, instances)


def run_label(info: dict) -> str:
    """``posecnn`` or ``posecnn [oracle]`` / ``[none]``: the init source, and the abstraction unless learned."""
    c = info["config"]
    return c["init"] + ("" if c["abstraction"] == "learned" else f" [{c['abstraction']}]")


def _label_fields(info: dict) -> dict[str, str]:
    """What tells runs apart, as label words (``preset rgbd``, ``data ycbv_real``, ...), in label order."""
    from bench.tables_io import caption_spec

    c = info["config"]
    pipeline = info.get("inputs", {}).get("pipeline") or {}
    checkpoint = pipeline.get("checkpoint")
    return {
        "init": caption_spec(c["init"]),
        "abstraction": c["abstraction"],
        "preset": f"preset {c.get('refine_preset', 'paper')}",
        "depth": f"depth {float(pipeline.get('depth_weight', 0.0) or 0.0):g}",
        "detail": f"detail {c.get('render_detail', 'full')}",
        "iterations": f"{c['iterations']} it",
        "checkpoint": ""
        if checkpoint is None
        else f"ckpt {Path(checkpoint).name} {(pipeline.get('checkpoint_sha256') or '')[:8]}".strip(),
        "data": f"data {Path(c['data_root']).name}",
        "frames": f"{info['plan']['n_frames']} frames",
        "seed": f"seed {c['seed']}",
    }


def run_labels(infos: list[dict], run_dirs: list[Path] | None = None) -> list[str]:
    """One label per run: the fields of :func:`_label_fields` that differ between the runs, joined by
    ``", "`` (``preset rgb`` / ``preset rgbd``); a single run gets :func:`run_label`. Runs equal in every
    field are told apart by their folder names (then by their paths). A depth weight that only follows from
    the preset (no run set ``--depth-weight``: ``rgbd`` implies 0.1) is left to the preset's word."""
    if len(infos) == 1:
        return [run_label(infos[0])]
    fields = [_label_fields(i) for i in infos]
    differing = [k for k in fields[0] if len({f[k] for f in fields}) > 1]
    explicit_depth = any("depth_weight" in (i["config"].get("extra") or {}) for i in infos)
    if "preset" in differing and "depth" in differing and not explicit_depth:
        differing.remove("depth")
    labels = [", ".join(f[k] for k in differing if f[k]) for f in fields]
    if len(set(labels)) < len(labels) and run_dirs is not None:
        for names in ([Path(d).name for d in run_dirs], [str(d) for d in run_dirs]):
            labels = (
                [f"{lab}, {n}" if lab else n for lab, n in zip(labels, names)]
                if len(set(names)) == len(names)
                else labels
            )
            if len(set(labels)) == len(labels):
                break
    return labels


def run_file_stems(labels: list[str]) -> list[str]:
    """File-name-safe stems of the labels, unique: a stem that two labels share gets ``-2``, ``-3`` ... added."""
    stems, seen = [], {}
    for label in labels:
        stem = _safe(label).replace("_", "-")
        seen[stem] = seen.get(stem, 0) + 1
        stems.append(stem if seen[stem] == 1 else f"{stem}-{seen[stem]}")
    return stems


def table_one(runs: list[ReportRun]) -> pd.DataFrame:
    """Wide Table I: ``object`` then, per run, ``<label> | init ADD`` ... ``<label> | delta ADD-S`` and the init
    and refined ``ADD(-S)`` / ``<2cm`` (``<label> | refined <2cm``), percent.

    Class rows are the union of the runs' classes (class-id order), then ``ALL`` and ``MEAN``.
    """
    import metrics
    from bench.scoring import auc_tables

    class_names = runs[0].info["class_names"]
    classes = sorted({int(c) for r in runs for c in r.instances["class_id"] if c > 0})
    labels = unique_labels(runs)
    out = None
    for run, label in zip(runs, labels):
        if run.info["class_names"] != class_names:
            raise InputError(run.run_dir / "config.json", "runs use different class lists", "class_names")
        init, ref = auc_tables(run.instances, class_names, classes=classes)
        delta = metrics.auc_table_delta(init, ref)
        for k in EXTRA_KEYS:  # ADD(-S) and <2cm, init and refined
            delta[f"init {k}"] = init[k].to_numpy()
            delta[f"refined {k}"] = ref[k].to_numpy()
        part = delta.rename(columns={k: f"{label} | {k}" for k in ALL_KEYS})
        out = part if out is None else out.merge(part, on="object", sort=False)
    return out


def unique_labels(runs: list[ReportRun]) -> list[str]:
    """The runs' labels, unique: kept when no two share one, else :func:`run_labels` of the runs (what differs
    between them, then their folder names); table columns and, through :func:`run_file_stems`, output file
    names (BOP CSV, figure) are then one per run, never overwritten."""
    labels = [r.label for r in runs]
    if len(set(labels)) != len(labels):
        labels = run_labels([r.info for r in runs], [r.run_dir for r in runs])
    return labels


def _labels(table: pd.DataFrame) -> list[str]:
    seen = []
    for c in table.columns[1:]:
        lab = c.split(" | ")[0]
        if lab not in seen:
            seen.append(lab)
    return seen


def _init_shown(table: pd.DataFrame, labels: list[str]) -> list[bool]:
    """Per run: show its init columns? Only when they differ from every init block already shown (runs that
    refine the same init show it once)."""
    shown, out = [], []
    for lab in labels:
        values = table[[f"{lab} | {k}" for k in INIT_KEYS]].to_numpy(float)
        new = not any(np.array_equal(values, v, equal_nan=True) for v in shown)
        if new:
            shown.append(values)
        out.append(new)
    return out


def table_one_markdown(table: pd.DataFrame) -> str:
    labels = _labels(table)
    show_init = _init_shown(table, labels)
    head = ["object"]
    for lab, init in zip(labels, show_init):
        if init:
            head += [f"{lab}: {k}" for k in INIT_KEYS]
        head += [
            f"{lab}: refined ADD (Δ)",
            f"{lab}: refined ADD-S (Δ)",
            f"{lab}: refined ADD(-S)",
            f"{lab}: refined <2cm",
        ]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" + "---:|" * (len(head) - 1)]
    for _, row in table.iterrows():
        cells = [str(row["object"])]
        for lab, init in zip(labels, show_init):
            g = lambda k: float(row[f"{lab} | {k}"])  # noqa: E731
            if init:
                cells += [format_value(g(k)) for k in INIT_KEYS]
            cells += [
                f"{format_value(g('refined ADD'))} ({format_signed(g('delta ADD'))})",
                f"{format_value(g('refined ADD-S'))} ({format_signed(g('delta ADD-S'))})",
                format_value(g("refined ADD(-S)")),
                format_value(g("refined <2cm")),
            ]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def table_one_latex(table: pd.DataFrame, caption: str) -> str:
    """booktabs LaTeX of :func:`table_one` (needs ``\\usepackage{booktabs,xcolor}``, named in its first line;
    the caption above the table, as IEEE wants it): per run its init block
    (ADD, ADD-S, ADD(-S), <2cm; once for runs with the same init) and its refined block (ADD, Δ, ADD-S, Δ,
    ADD(-S), <2cm)."""
    labels = _labels(table)
    show_init = _init_shown(table, labels)

    groups, rules, names, col = [], [], [], 2
    for lab, init in zip(labels, show_init):
        if init:
            groups.append(rf"\multicolumn{{4}}{{c}}{{{latex_escape(lab)} init}}")
            rules.append(rf"\cmidrule(lr){{{col}-{col + 3}}}")
            names.append(r"ADD & ADD-S & ADD(-S) & $<$2cm")
            col += 4
        groups.append(rf"\multicolumn{{6}}{{c}}{{{latex_escape(lab)} refined}}")
        rules.append(rf"\cmidrule(lr){{{col}-{col + 5}}}")
        names.append(r"ADD & $\Delta$ & ADD-S & $\Delta$ & ADD(-S) & $<$2cm")
        col += 6
    lines = [
        LATEX_REQUIRES,
        r"\begin{table*}",
        r"\centering",
        rf"\caption{{{latex_escape(caption)}}}",
        r"\begin{tabular}{l" + "r" * (col - 2) + "}",
        r"\toprule",
        " & " + " & ".join(groups) + r" \\",
        " ".join(rules),
        "Object & " + " & ".join(names) + r" \\",
        r"\midrule",
    ]
    for _, row in table.iterrows():
        if row["object"] == "ALL":
            lines.append(r"\midrule")
        cells = [latex_escape(str(row["object"]))]
        for lab, init in zip(labels, show_init):
            g = lambda k: float(row[f"{lab} | {k}"])  # noqa: E731
            if init:
                cells += [format_value(g(k)) for k in INIT_KEYS]
            cells += [
                format_value(g("refined ADD")),
                latex_delta(g("delta ADD")),
                format_value(g("refined ADD-S")),
                latex_delta(g("delta ADD-S")),
                format_value(g("refined ADD(-S)")),
                format_value(g("refined <2cm")),
            ]
        lines.append(" & ".join(cells) + r" \\")
    lines += [r"\bottomrule", r"\end{tabular}", r"\end{table*}"]
    return "\n".join(lines) + "\n"


def export_bop(run: ReportRun, path: Path) -> Path:
    """The run's refined poses (status ok) as a BOP results CSV; ``time`` = the frame's refinement seconds.
    ``<stem>.provenance.txt`` beside it says how they were made (SYNTHETIC on synthetic data)."""
    from bench.datasets import YCBVideo
    from bench.inits import BOPRow, write_bop_csv
    from bench.inits.bop import bop_ids
    from bench.runner.merge import method_caption
    from bench.tables_io import write_provenance

    dataset = YCBVideo(run.info["config"]["data_root"], run.info["config"]["keyframes"])
    rows = []
    for _, r in run.instances[run.instances["status"] == "ok"].iterrows():
        scene, im = bop_ids(r["key"])
        rows.append(
            BOPRow(
                scene,
                im,
                int(r["class_id"]),
                BOP_SCORE,
                np.asarray(r["T_refined"], float).reshape(4, 4),
                float(r["seconds"]),
            )
        )
    write_bop_csv(rows, path, dataset)
    write_provenance(path, f"BOP results CSV (refined poses, mm, BOP model frame): {method_caption(run.info)}")
    return path


def _outline(mask: np.ndarray) -> np.ndarray:
    m = mask.astype(bool)
    inner = m.copy()
    inner[1:-1, 1:-1] = m[1:-1, 1:-1] & m[:-2, 1:-1] & m[2:, 1:-1] & m[1:-1, :-2] & m[1:-1, 2:]
    edge = m & ~inner
    thick = edge.copy()
    thick[1:] |= edge[:-1]
    thick[:, 1:] |= edge[:, :-1]
    return thick


def _feature_range(A: np.ndarray | None):
    if A is None:
        return None
    A = np.asarray(A, dtype=np.float64)[..., :3]
    fg = np.abs(A).sum(-1) > 0
    return (A[fg].min(0), A[fg].max(0)) if fg.any() else None


def _to_rgb(A: np.ndarray | None, shape, value_range=None) -> np.ndarray:
    """(H, W, D) features -> displayable (H, W, 3) in [0, 1]: first 3 channels, min-max per channel over
    ``value_range`` (default: this image's foreground), so A_O and A_R can share one colour scale."""
    if A is None:
        return np.full((*shape, 3), 0.5)
    A = np.asarray(A, dtype=np.float64)[..., :3]
    fg = np.abs(A).sum(-1) > 0
    out = np.zeros_like(A)
    value_range = value_range or _feature_range(A)
    if value_range is not None:
        lo, hi = value_range
        out[fg] = np.clip((A[fg] - lo) / np.maximum(hi - lo, 1e-9), 0, 1)
    return out


INIT_COLOUR, REFINED_COLOUR, GT_COLOUR, MISSED_COLOUR = (
    (1.0, 0.2, 0.2),
    (0.2, 1.0, 0.2),
    (1.0, 1.0, 1.0),
    (1.0, 0.85, 0.0),
)
"""Outline colours of the qualitative figure: init red, refined green, GT white, GT of a missed object yellow."""


def qualitative_figure(run: ReportRun, path: Path, n_frames: int = 3) -> Path:
    """Rows = frames; columns = observed image, init outlines, refined outlines, A_O, A_R(refined); a colour
    legend (init red, refined green, GT white) above; a missed object (no estimate) has its GT outline in
    yellow and is listed under the image."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    from bench.runner.config import RunConfig
    from bench.runner.merge import method_caption
    from bench.runner.worker import load_factory

    config = RunConfig.from_dict(run.info["config"])
    pipeline = load_factory(config.pipeline)(config)
    scored = run.instances[run.instances["class_id"] > 0]
    ok = scored[scored["status"] == "ok"]
    keys = list(dict.fromkeys(ok["key"]))[:n_frames]
    if not keys:
        raise InputError(run.run_dir, "no refined instance to show")
    fig, axes = plt.subplots(len(keys), 5, figsize=(15, 2.6 * len(keys) + 0.5), squeeze=False)
    for row, key in zip(axes, keys):
        _qualitative_row(row, pipeline, config, ok[ok["key"] == key], scored[scored["key"] == key])
    handles = [Patch(facecolor=c, edgecolor="black") for c in (INIT_COLOUR, REFINED_COLOUR, GT_COLOUR, MISSED_COLOUR)]
    names = ["init pose outline", "refined pose outline", "ground truth outline", "ground truth of a missed object"]
    fig.legend(handles, names, loc="upper center", ncol=4, fontsize=8, frameon=False, bbox_to_anchor=(0.5, 1.0))
    fig.suptitle(method_caption(run.info), fontsize=8, y=0.005, va="bottom")
    fig.tight_layout(rect=(0, 0.03, 1, 1 - 0.35 / fig.get_figheight()))
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _qualitative_row(row, pipeline, config, inst: pd.DataFrame, frame_scored: pd.DataFrame) -> None:
    """One frame's row of :func:`qualitative_figure`: its refined instances ``inst`` and all its scored ones."""
    from bench.runner.worker import STATUS_MISS

    key = inst["key"].iloc[0]
    frame = pipeline.dataset.frame(pipeline.dataset.keys.index(key))
    w, h = pipeline.image_size(frame)
    image = frame.color() / 255.0 if frame.has_color() else np.full((h, w, 3), 0.35)
    missed = frame_scored[frame_scored["status"] == STATUS_MISS]
    cids = inst["class_id"].astype(int).tolist()
    poses = {
        name: np.stack([np.asarray(v, float).reshape(4, 4) for v in inst[col]])
        for name, col in (("gt", "T_gt"), ("init", "T_init"), ("refined", "T_refined"))
    }
    for ax, which, colour in ((row[1], "init", INIT_COLOUR), (row[2], "refined", REFINED_COLOUR)):
        canvas = image.copy()
        for i, c in enumerate(cids):
            canvas[_outline(pipeline.silhouette(frame, c, poses["gt"][i]))] = GT_COLOUR
            canvas[_outline(pipeline.silhouette(frame, c, poses[which][i]))] = colour
        for _, m in missed.iterrows():
            T = np.asarray(m["T_gt"], float).reshape(4, 4)
            canvas[_outline(pipeline.silhouette(frame, int(m["class_id"]), T))] = MISSED_COLOUR
        ax.imshow(canvas)
        ax.set_title(f"{which} ({'red' if which == 'init' else 'green'}; GT white)", fontsize=8)
    row[0].imshow(image)
    row[0].set_title(f"{key}" + ("" if frame.has_color() else " (no image on disk)"), fontsize=8)
    if len(missed):
        row[0].text(
            0.0,
            -0.04,
            "missed (no estimate, GT yellow): " + ", ".join(missed["object"]),
            transform=row[0].transAxes,
            fontsize=7,
            va="top",
            color="#8a6d00",
        )
    A_obs = None
    if config.abstraction != "none":
        A, _ = pipeline.observe(frame, w, h)
        A_obs = A.detach().cpu().numpy().transpose(1, 2, 0)
    scale = _feature_range(A_obs)
    row[3].imshow(_to_rgb(A_obs, (h, w), scale))
    row[3].set_title("A_O observed abstraction" if A_obs is not None else "no abstraction (none)", fontsize=8)
    row[4].imshow(_to_rgb(pipeline.render_abstract(frame, cids, poses["refined"]), (h, w), scale))
    row[4].set_title("A_R at refined poses", fontsize=8)
    for ax in row:
        ax.axis("off")


LATEX_REQUIRES = "% requires \\usepackage{booktabs,xcolor} (\\toprule/\\cmidrule; \\textcolor of the deltas)"

TEST_SCENES = range(48, 60)
"""The YCB-Video test videos 0048-0059 (BOP's ``ycbv`` test split holds keyframes of these)."""


def bop_split(info: dict, keys) -> str:
    """The BOP split of a run's frames, for the file name: ``test`` when the data is real and every frame is of
    a test video (:data:`TEST_SCENES`), ``train-real`` for real frames of the training videos, ``synt`` for
    SYNTHETIC data (BOP's toolkit reads ``ycbv-synt`` as split ``synt``, which no BOP ycbv split is), ``mixed``
    for real frames of both."""
    if info.get("synthetic"):
        return "synt"
    scenes = {int(str(k).split("/")[0]) for k in keys}
    test = {s in TEST_SCENES for s in scenes}
    return "test" if test == {True} else "train-real" if test == {False} else "mixed"


BOP_SCORE = 1.0
"""``score`` of every exported row: the refiner gives no confidence, and the init's score is not carried."""


def bop_file_name(label: str, dataset: str = "ycbv", split: str = "test") -> str:
    """BOP's ``METHOD_DATASET-SPLIT.csv`` for a run label (or its stem): ``arc6d-<label>`` with no underscore in
    METHOD; ``split`` from :func:`bop_split`."""
    return f"arc6d-{_safe(label).replace('_', '-')}_{dataset}-{split}.csv"


def _safe(label: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", label).strip("_") or "run"


def report(run_dirs: list[str | Path], out: str | Path, *, figure_frames: int = 3) -> dict[str, Path]:
    """Write Table I (CSV/Markdown/LaTeX), BOP CSVs and qualitative figures for ``run_dirs`` into ``out``."""
    from bench.runner.merge import method_caption
    from bench.tables_io import atomic_write_text, write_provenance

    if not run_dirs:
        raise InputError(None, "give at least one run directory", "RUN_DIR")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    runs = [load_run(d) for d in run_dirs]
    resolved = [r.run_dir.resolve() for r in runs]
    if len(set(resolved)) < len(resolved):
        raise InputError(
            next(d for d in resolved if resolved.count(d) > 1), "given twice; give each run once", "RUN_DIR"
        )
    for r, label in zip(runs, run_labels([r.info for r in runs], [r.run_dir for r in runs])):
        r.label = label
    stems = run_file_stems([r.label for r in runs])
    table = table_one(runs)
    caption = (
        "AUC (percent) of ADD and ADD-S, initial and refined; ALL pools every instance, MEAN is the "
        "class mean. " + " ".join(f"[{r.label}] {method_caption(r.info)}." for r in runs)
    )
    paths = {"csv": out / "table1.csv", "md": out / "table1.md", "tex": out / "table1.tex"}
    atomic_write_text(paths["csv"], table.to_csv(index=False, float_format=CSV_FLOAT_FORMAT, lineterminator="\n"))
    atomic_write_text(paths["md"], f"{caption}\n\n" + table_one_markdown(table))
    atomic_write_text(paths["tex"], table_one_latex(table, caption))
    paths["provenance"] = write_provenance(paths["csv"], caption)
    for r, stem in zip(runs, stems):
        split = bop_split(r.info, r.instances["key"].unique())
        paths[f"bop:{r.label}"] = export_bop(r, out / "bop" / bop_file_name(stem, split=split))
        if figure_frames > 0:
            paths[f"figure:{r.label}"] = qualitative_figure(r, out / f"qualitative_{stem}.png", figure_frames)
    return paths


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("run_dirs", nargs="+", metavar="RUN_DIR", help="finished run directories (side by side)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--figure-frames", type=int, default=3, help="frames in each qualitative figure (0 = none)")


def main(args) -> int:
    from bench.runner.lock import run_lock
    from bench.runner.processes import terminated_status

    def body():
        with run_lock(Path(args.out), command="report"):  # one report per --out at a time
            return report(args.run_dirs, args.out, figure_frames=args.figure_frames)

    paths = terminated_status("report", body, "files written so far are complete (each is written atomically)")
    if isinstance(paths, int):
        return paths
    log.info((Path(args.out) / "table1.md").read_text())
    log.info("bench report: wrote " + ", ".join(str(p) for p in paths.values()))
    return 0
