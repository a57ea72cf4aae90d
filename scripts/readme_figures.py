"""The figures the README shows, remade from the current default method by one script, with the settings of
each recorded in ``docs/figures.json`` (``tests/test_readme_figures.py`` fails when a recorded setting
differs from the current default, i.e. when a figure is out of date):

- ``docs/basin_rot_default.png``: ``bench basin --axis rot`` with every default (the default method on the
  SYNTHETIC synth-mini, one stratified draw per object, ``--min-count`` 10), run into
  ``results/basin_readme/`` (its tables, per-instance parquet and the run's ``config.json`` are kept there);
- ``docs/accuracy_curves_posecnn_icp.png``: ``bench eval --plot`` of the public PoseCNN+ICP results on the
  real YCB-Video keyframes in ``../shared`` (no refinement; about 40 s).

Usage: ``python scripts/readme_figures.py [--only basin|curves] [--workers W]`` from the repository root;
``--only`` remakes one figure (the other's record is kept).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
RECORD = REPO / "docs" / "figures.json"
BASIN_FIGURE = "docs/basin_rot_default.png"
CURVES_FIGURE = "docs/accuracy_curves_posecnn_icp.png"
BASIN_RESULTS = "results/basin_readme"
POSECNN_ICP = "../shared/ycbv_public/akeaveny_densefusion/tools/YCB/matlab/results/posecnn"
CURVES_COMMAND = ["eval", "--data-root", "../shared/ycbv", "--init", f"simple:{POSECNN_ICP}", "--plot"]
BASIN_COMMAND = ["basin", "--axis", "rot"]


def _sha256(path) -> str | None:
    from data_manifests import file_sha256

    return None if path is None else file_sha256(Path(path))


def default_basin_settings() -> dict:
    """The settings ``bench basin --axis rot`` uses now, with no option given: the ones a basin figure records.
    Light: parses the defaults and hashes the default checkpoints (no dataset is built)."""
    from bench import basin as b
    from bench import pipeline as p
    from bench.cli import build_parser
    from bench.runner import default_abstraction
    from bench.synth import DEFAULT_DATASET_NAME

    args = build_parser(BASIN_COMMAND).parse_args(BASIN_COMMAND)
    checkpoint = p.default_checkpoint()
    segmentation = None if checkpoint is None else p.default_segmentation_checkpoint(checkpoint)
    strata = len(b.basin_edges(args.axis)) - 1
    return {
        "command": "bench " + " ".join(BASIN_COMMAND),
        "data": DEFAULT_DATASET_NAME if args.data_root is None else Path(args.data_root).name,
        "init": b.init_spec(args.axis, args.seed, strata, 0),
        "samples_per_object": args.samples_per_object,
        "min_count": args.min_count,
        "limit": args.limit,
        "abstraction": args.abstraction or default_abstraction(),
        "iterations": args.iterations,
        "refine_preset": args.refine_preset,
        "render_detail": args.render_detail,
        "seed": args.seed,
        "depth_weight": args.depth_weight,
        "checkpoint_sha256": _sha256(checkpoint),
        "segmentation_checkpoint_sha256": _sha256(segmentation),
        "mask_refinement": _mask_settings(p.DEFAULT_MASK_REFINEMENT),
        "accept_check": p.DEFAULT_ACCEPT_CHECK,
    }


def _mask_settings(name: str):
    """How the observed label map is refined, as a run records it (the GrabCut settings, or ``none``)."""
    if name == "none":
        return "none"
    from refiner.abstraction.segmentation import MaskRefinement

    return MaskRefinement().describe()


def recorded_basin_settings(results: Path) -> dict:
    """The same fields as :func:`default_basin_settings`, read from a finished sweep's ``config.json``."""
    info = json.loads((results / "config_rot.json").read_text())
    c, pipe = info["config"], info["inputs"]["pipeline"]
    seg = pipe.get("segmentation") or {}
    meta = json.loads((results / "figure_settings.json").read_text())
    return {
        "command": meta["command"],
        "data": Path(c["data_root"]).name,
        "init": c["init"],
        "samples_per_object": meta["samples_per_object"],
        "min_count": meta["min_count"],
        "limit": c["limit"],
        "abstraction": c["abstraction"],
        "iterations": c["iterations"],
        "refine_preset": c["refine_preset"],
        "render_detail": c["render_detail"],
        "seed": c["seed"],
        "depth_weight": c["extra"].get("depth_weight"),
        "checkpoint_sha256": pipe.get("checkpoint_sha256"),
        "segmentation_checkpoint_sha256": seg.get("checkpoint_sha256"),
        "mask_refinement": seg.get("mask_refinement") or "none",
        "accept_check": pipe.get("accept_check", False),  # a sweep recorded without it predates the check
    }


def stale_settings(record: dict) -> list[str]:
    """``figure: field recorded -> current`` for every recorded setting of ``docs/figures.json`` (``record``)
    that differs from the current default; empty when every figure is up to date."""
    current = {"basin": default_basin_settings, "curves": default_curves_settings}
    out = []
    for figure, entry in sorted(record.items()):
        now = current[entry["kind"]]()
        for key in sorted(set(now) | set(entry["settings"])):
            if entry["settings"].get(key) != now.get(key):
                out.append(f"{figure}: {key} {entry['settings'].get(key)!r} -> {now.get(key)!r}")
    return out


def default_curves_settings() -> dict:
    """What ``bench eval --plot`` of the README figure uses now (its command and the eval defaults)."""
    from bench.cli import build_parser

    args = build_parser(CURVES_COMMAND).parse_args(CURVES_COMMAND + ["--out", "x"])
    return {"command": "bench " + " ".join(CURVES_COMMAND), "symmetric": args.symmetric, "limit": args.limit}


def basin_figure(workers: int | None) -> dict:
    """Run the default rotation sweep into :data:`BASIN_RESULTS` and copy its plot to :data:`BASIN_FIGURE`."""
    from bench.cli import main

    results = REPO / BASIN_RESULTS
    with tempfile.TemporaryDirectory() as tmp:
        extra = ["--no-progress"] + ([] if workers is None else ["--workers", str(workers)])
        assert main(BASIN_COMMAND + ["--out", tmp] + extra) == 0
        results.mkdir(parents=True, exist_ok=True)
        for suffix in ("csv", "md", "png", "parquet", "provenance.txt"):
            shutil.copyfile(Path(tmp) / f"basin_rot.{suffix}", results / f"basin_rot.{suffix}")
        shutil.copyfile(Path(tmp) / "run_rot" / "config.json", results / "config_rot.json")
    settings = default_basin_settings()
    (results / "figure_settings.json").write_text(
        json.dumps({k: settings[k] for k in ("command", "samples_per_object", "min_count")}, indent=2) + "\n"
    )
    shutil.copyfile(results / "basin_rot.png", REPO / BASIN_FIGURE)
    return recorded_basin_settings(results)


def curves_figure() -> dict:
    from bench.cli import main

    with tempfile.TemporaryDirectory() as tmp:
        assert main(CURVES_COMMAND + ["--out", tmp]) == 0
        shutil.copyfile(Path(tmp) / "accuracy_curves.png", REPO / CURVES_FIGURE)
    return default_curves_settings()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", choices=("basin", "curves"))
    parser.add_argument("--workers", type=int, default=None)
    args = parser.parse_args()
    os.chdir(REPO)  # relative paths, so no caption names a local folder
    record = json.loads(RECORD.read_text()) if RECORD.is_file() else {}
    if args.only in (None, "basin"):
        record[BASIN_FIGURE] = {"kind": "basin", "results": BASIN_RESULTS, "settings": basin_figure(args.workers)}
        print(BASIN_FIGURE)
    if args.only in (None, "curves"):
        record[CURVES_FIGURE] = {"kind": "curves", "settings": curves_figure()}
        print(CURVES_FIGURE)
    RECORD.write_text(json.dumps(record, indent=2, sort_keys=True) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
