"""The README's results table and presets table, written from the committed runs in ``results/``.

Each table sits in README.md between a pair of markers (``<!-- readme_tables:NAME begin -->`` and ``... end -->``);
the script replaces what is between them and leaves the rest of the file alone, so the prose around the tables
is edited by hand and the numbers never are. ``tests/test_readme_tables.py`` fails when README.md differs from
what this script writes.

Usage, from the repository root::

    python scripts/readme_tables.py            # rewrite the tables in README.md
    python scripts/readme_tables.py --check    # exit 1 (and say which table) when README.md is out of date
"""

from __future__ import annotations

import argparse
import csv
import json
import re
import sys
from dataclasses import dataclass
from pathlib import Path

from refiner.presets import DEFAULT_PRESET, PRESET_ALIASES, PRESET_NAMES

REPO = Path(__file__).resolve().parents[1]

RUNS: dict[str, str | None] = {
    "synth_mini_posecnn_default": None,
    "synth_mini_posecnn_learned": None,
    "synth_mini_posecnn_learned/arc6d_preset": None,
    "synth_mini_posecnn_rgbd": None,
    "synth_mini_posecnn_learned/rgbd_preset": "ray-pyramid-depth",
    "synth_mini_posecnn_depth_only": "ray-pyramid-depth",
    "synth_mini_posecnn_oracle": "paper",
    "synth_mini_posecnn_oracle/arc6d_preset": "ray-pyramid",
}
"""The runs of ``bench run --init posecnn`` on the embedded synthetic data that the results table lists, in order
(folders under ``results/``, each with ``config.json``, ``init/table.csv`` and ``refined/table.csv``), each with
the preset it is today where its ``config.json`` predates the ``refine_preset`` field (from the run's README) or
names a preset that has since changed (``rgbd`` before it was chosen on real frames: ``ray-pyramid-depth``)."""

PRESETS: dict[str, tuple[str, str]] = {
    "paper": (
        "exactly the paper's setting: AdaGrad per parameter on the object-frame pose, one-level loss over "
        "the union of the dilated masks, full render (full resolution, full meshes)",
        "reproducing the paper",
    ),
    "paper-lod": (
        "`paper` with the default render schedule (coarse-to-fine, decimated meshes)",
        "the paper's optimiser about 2.5x faster on a CPU",
    ),
    "ray-pyramid": (
        "AdaGrad state on ray-frame translation and radius-unit rotation, 5-level loss pyramid (formerly `arc6d`)",
        "accurate abstractions and masks (a much larger basin; masks a few pixels off break it)",
    ),
    "robust": (
        "`ray-pyramid` + the mask-robust loss: features compared where rendered and observed masks agree, "
        "bounded silhouette term with a 4-px dead zone",
        "imprecise masks with the per-parameter optimiser",
    ),
    "rgb": (
        "`robust` with block AdaGrad (one accumulator per object for translation, one for rotation) and a "
        "2-px dead zone",
        "RGB only, no registered depth (the default; on real frames with the texture abstraction)",
    ),
    "ray-pyramid-depth": (
        "`ray-pyramid`'s optimiser + the depth term (weight 0.1; the `rgbd` preset until it was chosen on real frames)",
        "frames with depth and an abstraction that is accurate on them (synthetic frames)",
    ),
    "rgbd": (
        "`rgb` + the depth term (weight 1)",
        "frames with registered depth (the best on real images)",
    ),
}
"""What each preset adds and when to use it (the presets table); the keys must be exactly
:data:`refiner.presets.PRESET_NAMES`, so a new preset cannot be left out of the README."""

PRESET_NOTE = (
    "The measured columns are refined − init ADD / ADD-S AUC (MEAN) of the default abstraction of the data: the "
    "learned one on synth-mini (from the results table), the texture one on real YCB-Video video 0000 (the "
    "validation video, 60 objects, init `perturbed:15,0.02`, acceptance check on; `results/real_frames/val0000`, "
    "`scripts/real_frames.sh`, where the learned abstraction's rows are `learned_rgb` and `learned_rgbd`); — where "
    "`results/` holds no such run."
)
REAL_SUMMARY = "real_frames/val0000/summary.json"
"""The real-frame report (``scripts/real_frames.sh``): per run name (a preset's name for its run with the default
abstraction on real frames) the refined − init AUCs with the acceptance check on and off."""


@dataclass(frozen=True)
class Run:
    folder: str  # under results/
    method: str
    preset: str
    data: str
    init: dict[str, dict[str, float]]  # row (ALL, MEAN) -> metric -> AUC
    refined: dict[str, dict[str, float]]


def _read_table(path: Path) -> dict[str, dict[str, float]]:
    with path.open(newline="") as f:
        return {row["object"]: {k: float(v) for k, v in row.items() if k != "object"} for row in csv.DictReader(f)}


def _method(info: dict) -> str:
    config = info["config"]
    depth = config.get("extra", {}).get("depth_weight")
    abstraction = config.get("abstraction", info.get("abstraction"))
    if abstraction == "none":
        return f"depth only (weight {depth:g})" if depth else "no refinement"
    name = {"learned": "learned abstraction", "oracle": "oracle (ground-truth diagnostic)"}.get(
        abstraction, abstraction
    )
    return name + (f", depth weight {depth:g}" if depth else "")


def read_run(results: Path, folder: str, unrecorded_preset: str | None = None) -> Run:
    """One committed run: its method, preset and data (from ``config.json``) and its MEAN / ALL AUCs."""
    path = results / folder
    info = json.loads((path / "config.json").read_text())
    config = info["config"]
    preset = unrecorded_preset or config.get("refine_preset")
    preset = PRESET_ALIASES.get(preset, preset)  # a run recorded under a deprecated name: the preset it is
    if preset is None:
        raise SystemExit(
            f"readme_tables.py: {path / 'config.json'}: field 'refine_preset' missing; name the preset "
            "the run used in RUNS"
        )
    return Run(
        folder=folder,
        method=_method(info),
        preset=preset,
        data=Path(config["data_root"]).name,
        init=_read_table(path / "init" / "table.csv"),
        refined=_read_table(path / "refined" / "table.csv"),
    )


def _cell(run: Run, row: str, metric: str) -> str:
    before, after = run.init[row][metric], run.refined[row][metric]
    return f"{before:.1f} → {after:.1f} ({after - before:+.1f})"


def results_table(runs: list[Run]) -> str:
    lines = [
        "| method | preset | data | ADD MEAN | ADD-S MEAN | ADD ALL | ADD-S ALL | run |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for run in runs:
        cells = [_cell(run, row, metric) for row in ("MEAN", "ALL") for metric in ("ADD", "ADD-S")]
        lines.append(
            f"| {run.method} | `{run.preset}` | {run.data} | "
            + " | ".join(cells)
            + f" | [{run.folder}](results/{run.folder}/) |"
        )
    return "\n".join(lines)


def presets_table(runs: list[Run], real: dict) -> str:
    if set(PRESETS) != set(PRESET_NAMES):
        raise SystemExit(
            f"readme_tables.py: PRESETS names {sorted(PRESETS)}, refiner.presets has "
            f"{sorted(PRESET_NAMES)}: describe every preset"
        )
    lines = [
        "| preset | adds | use when | synth-mini (MEAN, ADD / ADD-S) | real video 0000 (MEAN, ADD / ADD-S) |",
        "|---|---|---|---|---|",
    ]
    for name in PRESET_NAMES:
        adds, when = PRESETS[name]
        learned = [r for r in runs if r.preset == name and r.method.startswith("learned")]
        measured = "—"
        if learned:
            r = learned[0]
            gains = [r.refined["MEAN"][m] - r.init["MEAN"][m] for m in ("ADD", "ADD-S")]
            measured = f"{gains[0]:+.1f} / {gains[1]:+.1f} ({r.data})"
        on = real.get(name, {}).get("on")
        measured_real = f"{on['ADD MEAN']:+.1f} / {on['ADD-S MEAN']:+.1f}" if on else "—"
        label = f"`{name}`" + (" (default)" if name == DEFAULT_PRESET else "")
        lines.append(f"| {label} | {adds} | {when} | {measured} | {measured_real} |")
    return "\n".join(lines) + "\n\n" + PRESET_NOTE


def tables(results: Path) -> dict[str, str]:
    runs = [read_run(results, folder, preset) for folder, preset in RUNS.items()]
    summary = results / REAL_SUMMARY
    real = json.loads(summary.read_text()) if summary.is_file() else {}
    return {"results": results_table(runs), "presets": presets_table(runs, real)}


def render(readme: str, results: Path) -> str:
    """``readme`` with the text between each table's markers replaced by the table written from ``results``."""
    for name, table in tables(results).items():
        pattern = re.compile(
            rf"(<!-- readme_tables:{name} begin -->\n)(?:.*?\n)?(<!-- readme_tables:{name} end -->)", re.S
        )
        if not pattern.search(readme):
            raise SystemExit(f"readme_tables.py: README.md: no '<!-- readme_tables:{name} begin/end -->' markers")
        readme = pattern.sub(lambda m: m.group(1) + table + "\n" + m.group(2), readme)
    return readme


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--check", action="store_true", help="only compare; exit 1 when README.md is out of date")
    ap.add_argument("--readme", type=Path, default=REPO / "README.md")
    ap.add_argument("--results", type=Path, default=REPO / "results")
    args = ap.parse_args(argv)
    old = args.readme.read_text()
    new = render(old, args.results)
    if args.check:
        if new != old:
            print(
                f"readme_tables.py: {args.readme}: the tables differ from results/; run "
                "python scripts/readme_tables.py",
                file=sys.stderr,
            )
            return 1
        return 0
    if new != old:
        args.readme.write_text(new)
        print(f"rewrote the tables in {args.readme}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
