"""Merge the shards of a run directory: ``instances.parquet``, ``init/table.csv``, ``refined/table.csv`` and a
printed summary (init vs refined ADD / ADD-S, ``ALL`` pooled and ``MEAN`` class mean).
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from bench.errors import InputError, RunFailed
from bench.runner.config import CONFIG_FILE
from bench.runner.shards import check_shard, planned_shards, read_header, read_rows, shard_path, write_shard
from bench.runner.worker import COLUMNS, STATUS_ERROR, STATUS_MISS
from bench.scoring import auc_tables
from bench.tables_io import caption_spec, data_label

log = logging.getLogger(__name__)

INSTANCES_FILE = "instances.parquet"


@dataclass
class MergedRun:
    """The merged outputs of a run (also written to disk)."""

    run_dir: Path
    instances: pd.DataFrame  # one row per GT object (columns: worker.COLUMNS)
    init_table: pd.DataFrame  # metrics.auc_table of the initial poses (percent)
    refined_table: pd.DataFrame  # metrics.auc_table of the refined poses (percent)
    info: dict  # config.json contents


def read_run_info(run_dir: str | Path) -> dict:
    path = Path(run_dir) / CONFIG_FILE
    if not path.is_file():
        raise InputError(path, "not a run directory (no config.json)")
    try:
        info = json.loads(path.read_text(encoding="utf-8"))
    except (ValueError, OSError) as exc:  # UnicodeDecodeError is a ValueError
        raise InputError(path, f"not valid JSON ({exc})") from None
    if not isinstance(info, dict):
        raise InputError(path, f"expected a JSON object, got {type(info).__name__}")
    for field, kind in RUN_INFO_FIELDS.items():
        if not isinstance(info.get(field), kind):
            raise InputError(path, f"missing or not a {kind.__name__}", field)
    return info


RUN_INFO_FIELDS = {"config": dict, "config_hash": str, "plan": dict}
"""Fields of ``config.json`` that every reader relies on, and their JSON types."""


def method_caption(info: dict) -> str:
    """One line saying how the numbers were made: init, abstraction (oracle/none flagged) with its checkpoint,
    refinement preset and iterations, data (SYNTHETIC or real, by folder name: no local path), frames, seed."""
    c = info["config"]
    abstraction = {
        "learned": "learned abstraction",
        "texture": "texture abstraction (image colours against the texture maps, masks segmented at the poses)",
        "oracle": "ORACLE abstraction (GT-rendered features; a diagnostic, not the method)",
        "none": "NO refinement (--abstraction none: refined = init)",
    }[c["abstraction"]]
    pipeline = info.get("inputs", {}).get("pipeline") or {}
    if c["abstraction"] == "learned" and pipeline.get("checkpoint"):
        sha = pipeline.get("checkpoint_sha256") or ""
        abstraction += f" (checkpoint {Path(pipeline['checkpoint']).name}{' ' + sha[:8] if sha else ''})"
    depth_weight = pipeline.get("depth_weight", 0.0)
    if depth_weight and c["abstraction"] == "none":
        abstraction = f"DEPTH ONLY (--abstraction none, depth weight {depth_weight:g})"
    elif depth_weight:
        abstraction += f" + depth (weight {depth_weight:g})"
    data = f"{data_label(bool(info.get('synthetic')))} ({Path(c['data_root']).name})"
    detail = c.get("render_detail", "full")  # runs made before the field rendered every iteration in full
    refine = (
        ""
        if c["abstraction"] == "none" and not depth_weight
        else f"preset {c.get('refine_preset', 'paper')}, {c['iterations']} iterations"
        f"{'' if detail == 'lod' else ', render detail ' + detail}; "
    )
    return (
        f"init {caption_spec(c['init'])}; {abstraction}; {refine}{data}; "
        f"{info['plan']['n_frames']} frames; seed {c['seed']}; run {info['config_hash']}"
    )


def load_instances(run_dir: str | Path, info: dict | None = None, allow_partial: bool = False) -> pd.DataFrame:
    """Concatenate the shard files of ``run_dir`` in frame order (all planned shards unless ``allow_partial``)."""
    run_dir = Path(run_dir)
    info = info or read_run_info(run_dir)
    shards = planned_shards(info["plan"])
    frames, missing, seen = [], [], {}
    for shard in shards:
        path = shard_path(run_dir, shard.index)
        if not path.is_file():
            missing.append(shard.index)
            continue
        header = read_header(path)
        check_shard(path, header, info["config_hash"], shard)
        rows = read_rows(path, header, require_checksum=True)
        frames.append(rows)
        keys = list(dict.fromkeys(rows["key"])) if "key" in rows else []
        if len(keys) > len(shard.positions):
            raise InputError(
                path,
                f"{len(keys)} frames in a shard planned for {len(shard.positions)}; delete it "
                "and resume to recompute it",
                "key",
            )
        for key in keys:  # each planned frame in exactly one shard
            if key in seen:
                raise InputError(
                    path,
                    f"frame {key} is also in shard {seen[key]:04d}; the shards are of different "
                    "plans: delete them and resume",
                    "key",
                )
            seen[key] = shard.index
    if missing and not allow_partial:
        shown = ", ".join(f"{i:04d}" for i in missing[:10]) + (" ..." if len(missing) > 10 else "")
        raise InputError(
            run_dir / "shards",
            f"{len(missing)} of {len(shards)} shards not finished yet ({shown}); "
            "run the missing slices (or resume) before merging",
        )
    if not frames:
        return pd.DataFrame(columns=COLUMNS)
    return pd.concat(frames, ignore_index=True)[COLUMNS]


def write_tables(
    run_dir: Path,
    init_table: pd.DataFrame,
    refined_table: pd.DataFrame,
    info: dict,
    instances: pd.DataFrame | None = None,
) -> None:
    """``RUN_DIR/{init,refined}/table.{csv,md,tex}`` (the ``bench eval`` format) and ``table.provenance.txt``
    beside each, saying how the numbers were made (the CSV itself stays exactly the eval table); with
    ``instances``, the Markdown/LaTeX show the instances per row."""
    from bench.tables_io import instance_counts, write_table

    caption = method_caption(info)
    scored = None if instances is None else instances[instances["class_id"] > 0]
    for part, table in (("init", init_table), ("refined", refined_table)):
        counts = (
            None
            if scored is None or not info.get("class_names")
            else instance_counts(table, scored, info["class_names"])
        )
        write_table(table, run_dir / part, "table", caption=f"{part} poses: {caption}", counts=counts)


def summary_text(instances: pd.DataFrame, init_table: pd.DataFrame, refined_table: pd.DataFrame, info: dict) -> str:
    """A short plain-text summary: AUC init -> refined (ALL pooled, MEAN class mean) and status counts."""
    lines = [method_caption(info), f"{'AUC %':<12}{'init':>8}{'refined':>9}{'delta':>8}"]
    for row in ("ALL", "MEAN"):
        for col in ("ADD", "ADD-S"):
            a = float(init_table.loc[init_table["object"] == row, col].iloc[0])
            b = float(refined_table.loc[refined_table["object"] == row, col].iloc[0])
            lines.append(f"{col + ' ' + row:<12}{a:8.2f}{b:9.2f}{b - a:+8.2f}")
    counts = instances["status"].value_counts()
    unread = int((instances["class_id"] == 0).sum())
    lines.append(
        f"instances: {int((instances['class_id'] > 0).sum())}  ok {int(counts.get('ok', 0))}  "
        f"miss {int(counts.get(STATUS_MISS, 0))}  error {int(counts.get(STATUS_ERROR, 0))}"
        + (f"  unreadable frames {unread}" if unread else "")
    )
    outcome = info.get("outcome") or frame_outcome(instances, info["plan"]["n_frames"])
    lines.append(f"frames: {outcome['frames']}  ok {outcome['frames_ok']}  failed {outcome['frames_failed']}")
    if outcome["first_error"]:
        lines.append(f"first error: {outcome['first_error']}")
    return "\n".join(lines)


def frame_outcome(instances: pd.DataFrame, n_frames: int) -> dict:
    """How many of ``n_frames`` frames failed (a frame fails when any of its rows has status ``error``,
    including an unreadable frame), with the first error; written into ``config.json`` as ``outcome``."""
    errors = instances[instances["status"] == STATUS_ERROR]
    failed = int(errors["key"].nunique())
    return {
        "frames": int(n_frames),
        "frames_failed": failed,
        "frames_ok": int(n_frames) - failed,
        "instances": int((instances["class_id"] > 0).sum()),
        "instances_error": int(len(errors)),
        "first_error": "" if errors.empty else f"frame {errors.iloc[0]['key']}: {errors.iloc[0]['error']}",
    }


def merge(run_dir: str | Path, *, quiet: bool = False) -> MergedRun:
    """Merge all shards of ``run_dir`` into ``instances.parquet`` and the two ``table.csv`` files, and record
    the frame outcome in ``config.json`` (``outcome``).

    Raises :class:`InputError` if a shard is missing, damaged or belongs to another configuration, and
    :class:`bench.errors.RunFailed` when no frame succeeded (then no tables are written: nothing to score).
    """
    from bench.datasets import YCBVideo
    from bench.tables_io import atomic_write_text

    run_dir = Path(run_dir)
    info = read_run_info(run_dir)
    instances = load_instances(run_dir, info)
    for leftover in run_dir.glob(f".{INSTANCES_FILE}.*.tmp"):  # a merge killed while writing
        leftover.unlink(missing_ok=True)
    info["outcome"] = frame_outcome(instances, info["plan"]["n_frames"])
    atomic_write_text(run_dir / CONFIG_FILE, json.dumps(info, indent=2, sort_keys=True, default=str) + "\n")
    outcome = info["outcome"]
    if outcome["frames"] and not outcome["frames_ok"]:
        for stale in [
            run_dir / INSTANCES_FILE,
            *(run_dir / p / f"table.{x}" for p in ("init", "refined") for x in ("csv", "md", "tex")),
        ]:
            stale.unlink(missing_ok=True)
        raise RunFailed(
            f"{run_dir}: no frame succeeded ({outcome['frames_failed']} of {outcome['frames']} "
            f"failed; first error: {outcome['first_error']}); no tables written"
        )
    class_names = info.get("class_names") or YCBVideo(info["config"]["data_root"]).class_names
    init_table, refined_table = auc_tables(instances, class_names)
    write_tables(run_dir, init_table, refined_table, info, instances)
    header = {
        k: info[k] for k in ("config", "config_hash", "abstraction", "synthetic", "versions", "inputs") if k in info
    }
    header["caption"] = method_caption(info)
    header["plan"] = info["plan"]
    write_shard(run_dir / INSTANCES_FILE, instances, header)
    if not quiet:
        log.info(summary_text(instances, init_table, refined_table, info))
    return MergedRun(run_dir, instances, init_table, refined_table, info)


def read_merged_instances(run_dir: str | Path, info: dict) -> pd.DataFrame:
    """The rows of ``RUN_DIR/instances.parquet``, checked to belong to this run: its header's run hash and plan
    are ``config.json``'s (files of older versions have no plan: the hash decides), it is a merge (not a shard),
    and its rows match their checksum. :class:`InputError` naming the file otherwise."""
    path = Path(run_dir) / INSTANCES_FILE
    header = read_header(path)
    if header.get("config_hash") != info["config_hash"]:
        raise InputError(
            path,
            f"not this run's merge (run {header.get('config_hash')}, config.json says "
            f"{info['config_hash']}); delete it and run `bench merge {run_dir}`",
            "config_hash",
        )
    if "shard" in header or ("plan" in header and header["plan"] != info["plan"]):
        raise InputError(
            path,
            "not the merge of this run's planned shards (a shard file, or another plan); "
            f"delete it and run `bench merge {run_dir}`",
            "plan",
        )
    rows = read_rows(path, header)
    missing = [c for c in COLUMNS if c not in rows.columns]
    if missing:
        raise InputError(path, f"missing columns {missing}; delete it and run `bench merge {run_dir}`", "columns")
    return rows


def instance_key_columns() -> list[str]:
    """Columns that are identical run to run for the same config and seed (all but the timing)."""
    return [c for c in COLUMNS if c != "seconds"]


def same_results(a: pd.DataFrame, b: pd.DataFrame) -> bool:
    """True when two merged instance tables hold identical numbers (timing excluded)."""
    cols = instance_key_columns()
    if len(a) != len(b):
        return False
    for c in cols:
        x, y = a[c].to_numpy(), b[c].to_numpy()
        if c.startswith("T_"):
            x, y = np.stack(x), np.stack(y)
        if x.dtype.kind == "f" or (x.dtype == object and c.startswith("T_")):
            if not np.array_equal(np.asarray(x, float), np.asarray(y, float), equal_nan=True):
                return False
        elif not (x == y).all():
            return False
    return True
