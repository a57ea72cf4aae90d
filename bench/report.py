"""``bench report RUN_DIR [RUN_DIR ...] --out DIR``: the paper's Table I, BOP CSVs and a qualitative figure.

- ``table1.{csv,md,tex}``: per class (then ``ALL`` pooled and ``MEAN`` class mean), for each run side by side:
  init ADD / ADD-S / ADD(-S) / <2cm (shown once for runs that refine the same init) and refined ADD (Δ) /
  ADD-S (Δ) / ADD(-S) / <2cm, AUC percent (``<2cm``: share of instances with ADD-S below 2 cm). LaTeX uses
  booktabs and coloured Δ (``xcolor``). Each run is labelled by its init spec, plus its abstraction where that is not the learned one.
- ``bop/<METHOD>_ycbv-test.csv``: the refined poses of each run as a BOP results CSV (BOP model frame, mm),
  named as the BOP toolkit expects (``METHOD`` = ``arc6d-`` + the run label, no underscores); ``score`` is the
  constant 1.0 (the refiner has no confidence; the init's score is not carried), ``time`` the frame's
  refinement seconds; ``<stem>.provenance.txt`` beside it.
- ``qualitative_<label>.png``: a few frames: observed image, init and refined silhouette outlines (GT in
  white), the observed abstract image A_O and the rendered one A_R at the refined poses.
"""
from __future__ import annotations

import argparse
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from bench.errors import InputError
from bench.tables_io import format_signed, format_value, latex_delta, latex_escape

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
        instances = read_merged_instances(run_dir, info)     # refused unless it is this run's merge
    else:
        from bench.runner.lock import run_lock

        with run_lock(run_dir, command="report", field="RUN_DIR"):
            instances = merge(run_dir, quiet=True).instances
    return ReportRun(run_dir, run_label(info), info, instances)


def run_label(info: dict) -> str:
    """``posecnn`` or ``posecnn [oracle]`` / ``[none]``: the init source, and the abstraction unless learned."""
    c = info["config"]
    return c["init"] + ("" if c["abstraction"] == "learned" else f" [{c['abstraction']}]")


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
        for k in EXTRA_KEYS:                                   # ADD(-S) and <2cm, init and refined
            delta[f"init {k}"] = init[k].to_numpy()
            delta[f"refined {k}"] = ref[k].to_numpy()
        part = delta.rename(columns={k: f"{label} | {k}" for k in ALL_KEYS})
        out = part if out is None else out.merge(part, on="object", sort=False)
    return out


def unique_labels(runs: list[ReportRun]) -> list[str]:
    """The runs' labels, numbered ``label (1)``, ``label (2)``, ... when two runs share one: table columns and
    output file names (BOP CSV, figure) are then one per run, never overwritten."""
    labels = [r.label for r in runs]
    if len(set(labels)) != len(labels) or len({_safe(lab) for lab in labels}) != len(labels):
        labels = [f"{lab} ({i + 1})" for i, lab in enumerate(labels)]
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
        head += [f"{lab}: refined ADD (Δ)", f"{lab}: refined ADD-S (Δ)", f"{lab}: refined ADD(-S)",
                 f"{lab}: refined <2cm"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" + "---:|" * (len(head) - 1)]
    for _, row in table.iterrows():
        cells = [str(row["object"])]
        for lab, init in zip(labels, show_init):
            g = lambda k: float(row[f"{lab} | {k}"])  # noqa: E731
            if init:
                cells += [format_value(g(k)) for k in INIT_KEYS]
            cells += [f"{format_value(g('refined ADD'))} ({format_signed(g('delta ADD'))})",
                      f"{format_value(g('refined ADD-S'))} ({format_signed(g('delta ADD-S'))})",
                      format_value(g("refined ADD(-S)")), format_value(g("refined <2cm"))]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def table_one_latex(table: pd.DataFrame, caption: str) -> str:
    """booktabs LaTeX of :func:`table_one` (needs ``\\usepackage{booktabs,xcolor}``): per run its init block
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
    lines = [r"\begin{table*}", r"\centering", r"\begin{tabular}{l" + "r" * (col - 2) + "}", r"\toprule",
             " & " + " & ".join(groups) + r" \\", " ".join(rules), "Object & " + " & ".join(names) + r" \\",
             r"\midrule"]
    for _, row in table.iterrows():
        if row["object"] == "ALL":
            lines.append(r"\midrule")
        cells = [latex_escape(str(row["object"]))]
        for lab, init in zip(labels, show_init):
            g = lambda k: float(row[f"{lab} | {k}"])  # noqa: E731
            if init:
                cells += [format_value(g(k)) for k in INIT_KEYS]
            cells += [format_value(g("refined ADD")), latex_delta(g("delta ADD")), format_value(g("refined ADD-S")),
                      latex_delta(g("delta ADD-S")), format_value(g("refined ADD(-S)")), format_value(g("refined <2cm"))]
        lines.append(" & ".join(cells) + r" \\")
    lines += [r"\bottomrule", r"\end{tabular}", rf"\caption{{{latex_escape(caption)}}}", r"\end{table*}"]
    return "\n".join(lines) + "\n"


def export_bop(run: ReportRun, path: Path) -> Path:
    """The run's refined poses (status ok) as a BOP results CSV; ``time`` = the frame's refinement seconds.
    ``<stem>.provenance.txt`` beside it says how they were made (SYNTHETIC on synthetic data)."""
    from bench.runner.merge import method_caption
    from bench.tables_io import write_provenance

    from bench.datasets import YCBVideo
    from bench.inits import BOPRow, write_bop_csv
    from bench.inits.bop import bop_ids

    dataset = YCBVideo(run.info["config"]["data_root"], run.info["config"]["keyframes"])
    rows = []
    for _, r in run.instances[run.instances["status"] == "ok"].iterrows():
        scene, im = bop_ids(r["key"])
        rows.append(BOPRow(scene, im, int(r["class_id"]), BOP_SCORE, np.asarray(r["T_refined"], float).reshape(4, 4),
                           float(r["seconds"])))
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


def qualitative_figure(run: ReportRun, path: Path, n_frames: int = 3) -> Path:
    """Rows = frames; columns = observed image, init outlines, refined outlines, A_O, A_R(refined)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from bench.runner.config import RunConfig
    from bench.runner.merge import method_caption
    from bench.runner.worker import load_factory

    config = RunConfig.from_dict(run.info["config"])
    pipeline = load_factory(config.pipeline)(config)
    ok = run.instances[(run.instances["status"] == "ok") & (run.instances["class_id"] > 0)]
    keys = list(dict.fromkeys(ok["key"]))[:n_frames]
    if not keys:
        raise InputError(run.run_dir, "no refined instance to show")
    fig, axes = plt.subplots(len(keys), 5, figsize=(15, 2.6 * len(keys)), squeeze=False)
    for row, key in zip(axes, keys):
        frame = pipeline.dataset.frame(pipeline.dataset.keys.index(key))
        w, h = pipeline.image_size(frame)
        image = frame.color() / 255.0 if frame.has_images() else np.full((h, w, 3), 0.35)
        inst = ok[ok["key"] == key]
        cids = inst["class_id"].astype(int).tolist()
        poses = {name: np.stack([np.asarray(v, float).reshape(4, 4) for v in inst[col]])
                 for name, col in (("gt", "T_gt"), ("init", "T_init"), ("refined", "T_refined"))}
        for ax, which, colour in ((row[1], "init", (1.0, 0.2, 0.2)), (row[2], "refined", (0.2, 1.0, 0.2))):
            canvas = image.copy()
            for i, c in enumerate(cids):
                canvas[_outline(pipeline.silhouette(frame, c, poses["gt"][i]))] = (1.0, 1.0, 1.0)
                canvas[_outline(pipeline.silhouette(frame, c, poses[which][i]))] = colour
            ax.imshow(canvas)
            ax.set_title(f"{which} (GT white)", fontsize=8)
        row[0].imshow(image)
        row[0].set_title(f"{key}" + ("" if frame.has_images() else " (no image on disk)"), fontsize=8)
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
    fig.suptitle(method_caption(run.info), fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


BOP_SCORE = 1.0
"""``score`` of every exported row: the refiner gives no confidence, and the init's score is not carried."""


def bop_file_name(label: str, dataset: str = "ycbv", split: str = "test") -> str:
    """BOP's ``METHOD_DATASET-SPLIT.csv`` for a run label: ``arc6d-<label>`` with no underscore in METHOD."""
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
    table = table_one(runs)
    caption = "AUC (percent) of ADD and ADD-S, initial and refined; ALL pools every instance, MEAN is the " \
              "class mean. " + " ".join(f"[{r.label}] {method_caption(r.info)}." for r in runs)
    paths = {"csv": out / "table1.csv", "md": out / "table1.md", "tex": out / "table1.tex"}
    atomic_write_text(paths["csv"], table.to_csv(index=False, float_format="%.17g", lineterminator="\n"))
    atomic_write_text(paths["md"], f"{caption}\n\n" + table_one_markdown(table))
    atomic_write_text(paths["tex"], table_one_latex(table, caption))
    paths["provenance"] = write_provenance(paths["csv"], caption)
    for r, label in zip(runs, unique_labels(runs)):
        paths[f"bop:{label}"] = export_bop(r, out / "bop" / bop_file_name(label))
        if figure_frames > 0:
            paths[f"figure:{label}"] = qualitative_figure(r, out / f"qualitative_{_safe(label)}.png", figure_frames)
    return paths


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("run_dirs", nargs="+", metavar="RUN_DIR", help="finished run directories (side by side)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--figure-frames", type=int, default=3, help="frames in each qualitative figure (0 = none)")


def main(args) -> int:
    from bench.runner.lock import run_lock
    from bench.runner.processes import terminated_status

    def body():
        with run_lock(Path(args.out), command="report"):    # one report per --out at a time
            return report(args.run_dirs, args.out, figure_frames=args.figure_frames)

    paths = terminated_status("report", body, "files written so far are complete (each is written atomically)")
    if isinstance(paths, int):
        return paths
    print((Path(args.out) / "table1.md").read_text())
    print("bench report: wrote " + ", ".join(str(p) for p in paths.values()))
    return 0
