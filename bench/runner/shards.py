"""Shard files of a run: ``RUN_DIR/shards/NNNN.parquet``, each written atomically with a JSON header.

A shard is a contiguous block of frame positions. Its file exists only once the whole block is done
(temp file + ``os.replace``), so a killed run never leaves a half shard that looks finished; the temp files a
killed run leaves are removed when it resumes (:func:`remove_leftovers`). The header holds a SHA-256 of the
rows (:func:`rows_sha256`), checked by :func:`read_rows`: damaged bytes are an error, never numbers.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from bench.errors import InputError

HEADER_KEY = b"arc6d"
CHECKSUM_FIELD = "rows_sha256"


@dataclass(frozen=True)
class Shard:
    """Shard ``index`` covers frame positions ``start <= i < stop`` of the run's frame list."""

    index: int
    start: int
    stop: int

    @property
    def positions(self) -> range:
        return range(self.start, self.stop)


MAX_AUTO_SHARD_SIZE = 8
"""Largest shard the runner picks by itself (a shard is the unit of resume: an interrupt loses at most one)."""

GUIDED_DIVISOR = 2
"""Guided plans: each shard takes about ``1 / (GUIDED_DIVISOR * workers)`` of the frames still unplanned, so
shards shrink toward the end of the run (:func:`guided_shard_sizes`)."""

SLICE_SHARDS = 3
"""Equal shards of ``--shard i/N`` slices: about this many for the whole run (at most ``MAX_AUTO_SHARD_SIZE``
frames each), so small runs still reach several slices."""


def guided_shard_sizes(n_frames: int, workers: int) -> list[int]:
    """Frames per shard (in frame order) of a run without ``--shard-size``: each shard is about
    ``1 / (GUIDED_DIVISOR * workers)`` of the frames left, at least 1, at most ``MAX_AUTO_SHARD_SIZE``.

    Shards go, in order, to whichever worker is free; big shards first and single frames last mean the workers
    finish within about one frame of each other, however the frames' costs and the workers' start times differ
    (24 frames on 2 workers: 6 5 4 3 2 1 1 1 1; 2949 on 2: 8-frame shards, then 6 4 3 2 2 1 1 1 1)."""
    sizes, left = [], max(int(n_frames), 0)
    while left:
        size = max(1, min(MAX_AUTO_SHARD_SIZE, -(-left // (GUIDED_DIVISOR * max(workers, 1)))))
        sizes.append(size)
        left -= size
    return sizes


def slice_shard_size(n_frames: int) -> int:
    """Frames per shard of a run split into ``--shard i/N`` slices without ``--shard-size`` (equal shards: slices
    plan without knowing each other's workers): about ``SLICE_SHARDS`` shards, at most ``MAX_AUTO_SHARD_SIZE``."""
    return max(1, min(MAX_AUTO_SHARD_SIZE, -(-max(n_frames, 1) // SLICE_SHARDS)))


def make_plan(n_frames: int, workers: int, shard_size: int | None = None, sliced: bool = False) -> dict:
    """The shard plan recorded in ``config.json`` (a resume keeps it): ``{"n_frames", "shard_size", "n_shards"}``
    for equal shards (``shard_size`` given, or a sliced run), ``{"n_frames", "shard_sizes", "n_shards"}`` for
    the guided plan of ``workers`` (:func:`guided_shard_sizes`)."""
    if shard_size is None and not sliced:
        sizes = guided_shard_sizes(n_frames, workers)
        return {"n_frames": n_frames, "shard_sizes": sizes, "n_shards": len(sizes)}
    shard_size = shard_size or slice_shard_size(n_frames)
    return {"n_frames": n_frames, "shard_size": shard_size, "n_shards": len(plan_shards(n_frames, shard_size))}


def planned_shards(plan: dict) -> list[Shard]:
    """The shards of a recorded plan (:func:`make_plan`; plans of older versions have only ``shard_size``)."""
    if "shard_sizes" in plan:
        sizes = [int(size) for size in plan["shard_sizes"]]
        stops = np.cumsum(sizes, dtype=np.int64).tolist()
        if sum(sizes) != plan["n_frames"] or any(size < 1 for size in sizes):
            raise InputError(None, f"shard sizes {plan['shard_sizes']} do not cover {plan['n_frames']} frames", "plan")
        return [Shard(i, stop - size, stop) for i, (size, stop) in enumerate(zip(sizes, stops))]
    return plan_shards(plan["n_frames"], plan["shard_size"])


def plan_shards(n_frames: int, shard_size: int) -> list[Shard]:
    """Split ``n_frames`` frame positions into consecutive shards of ``shard_size`` (last one shorter)."""
    return [Shard(i, s, min(s + shard_size, n_frames)) for i, s in enumerate(range(0, n_frames, shard_size))]


def parse_slice(text: str) -> tuple[int, int]:
    """``"i/N"`` (0 <= i < N) -> ``(i, N)``; shard ``j`` belongs to slice ``j % N``."""
    try:
        i_s, n_s = text.split("/")
        i, n = int(i_s), int(n_s)
    except ValueError:
        raise InputError(None, f"expected i/N (e.g. 0/4), got {text!r}", "--shard") from None
    if n < 1 or not 0 <= i < n:
        raise InputError(None, f"need 0 <= i < N, got {text!r}", "--shard")
    return i, n


def select_slice(shards: list[Shard], part: tuple[int, int] | None) -> list[Shard]:
    if part is None:
        return list(shards)
    i, n = part
    return [s for s in shards if s.index % n == i]


def shard_path(run_dir: Path, index: int) -> Path:
    return Path(run_dir) / "shards" / f"{index:04d}.parquet"


def write_shard(path: Path, rows: pd.DataFrame, header: dict) -> None:
    """Write ``rows`` to ``path`` atomically with ``header`` (JSON) in the Parquet schema metadata."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    table = pa.Table.from_pandas(rows, preserve_index=False)
    meta = dict(table.schema.metadata or {})
    meta[HEADER_KEY] = json.dumps({**header, CHECKSUM_FIELD: rows_sha256(rows)}, sort_keys=True).encode()
    table = table.replace_schema_metadata(meta)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        pq.write_table(table, tmp)
        with open(tmp, "rb") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:  # a full disk: no half file left behind
        tmp.unlink(missing_ok=True)
        raise


def read_header(path: Path) -> dict:
    """The JSON header of a shard (or merged) Parquet file; :class:`InputError` naming the file when it cannot be
    read or its header is not a JSON object (a damaged file is an error, never a traceback)."""
    try:
        meta = pq.read_schema(path).metadata or {}
    except Exception as exc:  # noqa: BLE001  (OSError, ArrowException, UnicodeDecodeError... on damaged bytes)
        raise InputError(path, f"unreadable Parquet file ({type(exc).__name__}: {_first_line(exc)})") from None
    if HEADER_KEY not in meta:
        raise InputError(path, "no arc6d header in the Parquet metadata", "arc6d")
    try:
        header = json.loads(meta[HEADER_KEY])
    except ValueError as exc:  # JSONDecodeError, UnicodeDecodeError
        raise InputError(
            path, f"damaged header, not JSON ({_first_line(exc)}); delete the file and resume", "arc6d"
        ) from None
    if not isinstance(header, dict) or not isinstance(header.get("config_hash"), str):
        raise InputError(
            path, "damaged header (not a JSON object with a config_hash); delete the file and resume", "arc6d"
        )
    return header


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def read_rows(path: Path, header: dict | None = None, require_checksum: bool = False) -> pd.DataFrame:
    """The rows of a shard (or merged) file, checked against the header's :data:`CHECKSUM_FIELD` (files of
    older versions have none: accepted unless ``require_checksum``, as the merge does for shards)."""
    header = read_header(path) if header is None else header
    try:
        rows = pq.read_table(path).to_pandas()
    except Exception as exc:  # noqa: BLE001  (pyarrow raises OSError, ArrowException, ValueError... on bad bytes)
        raise InputError(
            path,
            f"unreadable Parquet file ({type(exc).__name__}: {_first_line(exc)}); delete it and resume to recompute it",
        ) from None
    expected = header.get(CHECKSUM_FIELD)
    if expected is None:
        if not require_checksum:
            return rows
        raise InputError(
            path,
            "no row checksum in the header (written by an older arc6d); recompute it: delete the file and resume",
            CHECKSUM_FIELD,
        )
    try:
        actual = rows_sha256(rows)
    except Exception:  # noqa: BLE001  (a damaged column type: not the rows that were written)
        actual = None
    if actual != expected:
        raise InputError(
            path,
            "the rows do not match the checksum in the header (damaged file); delete it and "
            "resume to recompute that shard",
            CHECKSUM_FIELD,
        )
    return rows


def check_shard(path: Path, header: dict, run_hash: str, shard: Shard) -> None:
    """:class:`InputError` unless the shard file at ``path`` belongs to this run: its header's run hash is
    ``run_hash`` and it covers exactly the planned frames of ``shard`` (index, first and last position; a shard of
    another plan of the same configuration, or a copy of another shard, holds other frames)."""
    if header.get("config_hash") != run_hash:
        raise InputError(
            path,
            f"shard of another configuration ({header.get('config_hash')} != {run_hash}); use a new --out",
            "config_hash",
        )
    planned = (shard.index, shard.start, shard.stop)
    found = tuple(header.get(k) for k in ("shard", "start", "stop"))
    if found != planned:
        raise InputError(
            path,
            f"shard of another plan (shard {found[0]}, frames {found[1]}..{found[2]}; this run "
            f"plans shard {shard.index} as frames {shard.start}..{shard.stop}); delete "
            f"{path.parent} to recompute, or use a new --out",
            "start",
        )


def rows_sha256(rows: pd.DataFrame) -> str:
    """Hex SHA-256 of a table's column names and values (floats as float64 bytes, pose lists stacked, text as
    UTF-8), identical before writing and after reading back."""
    h = hashlib.sha256()
    for name in rows.columns:
        col = rows[name]
        h.update(f"\x00{name}\x00{len(col)}\x00".encode())
        values = col.to_numpy()
        if values.dtype.kind in "biuf":
            h.update(np.ascontiguousarray(values, dtype=np.float64 if values.dtype.kind == "f" else np.int64).tobytes())
        elif len(values) and all(isinstance(v, (list, tuple, np.ndarray)) for v in values):
            h.update(np.ascontiguousarray(np.stack([np.asarray(v, dtype=np.float64) for v in values])).tobytes())
        else:
            h.update("\x1f".join(map(str, values)).encode("utf-8"))
    return h.hexdigest()


def remove_leftovers(run_dir: Path, shard_indices) -> list[Path]:
    """Delete the temp files (``.NNNN.parquet.PID.tmp``) of the given shards left by a killed run; returns them.

    Only this run's (or slice's) shards: another slice may be writing its own right now."""
    wanted = {f"{i:04d}" for i in shard_indices}
    removed = []
    for path in (Path(run_dir) / "shards").glob(".[0-9][0-9][0-9][0-9].parquet.*.tmp"):
        if path.name[1:5] in wanted:
            path.unlink(missing_ok=True)
            removed.append(path)
    return removed


def finished_shards(run_dir: Path, config_hash: str, plan: list[Shard] | None = None) -> set[int]:
    """Indices of shard files present in ``run_dir`` whose header matches ``config_hash`` (and, given the run's
    ``plan``, its planned frames: :func:`check_shard`).

    A shard of another configuration or plan is an error (never mixed, never silently overwritten); so is a shard
    file the plan has no place for.
    """
    by_index = {s.index: s for s in plan} if plan is not None else None
    done = set()
    for path in sorted((Path(run_dir) / "shards").glob("[0-9][0-9][0-9][0-9].parquet")):
        header = read_header(path)
        index = int(path.stem)
        if by_index is None:
            if header.get("config_hash") != config_hash:
                raise InputError(
                    path,
                    f"shard of another configuration ({header.get('config_hash')} != {config_hash}); use a new --out",
                    "config_hash",
                )
        elif index not in by_index:
            raise InputError(
                path,
                f"shard of another plan (this run plans {len(by_index)} shards); delete it, or use a new --out",
                "shard",
            )
        else:
            check_shard(path, header, config_hash, by_index[index])
        done.add(index)
    return done
