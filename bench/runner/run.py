"""``run(config, out, ...)``: refine an initialization on a dataset in resumable shards and merge the results."""

from __future__ import annotations

import contextlib
import json
import logging
import os
import re
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import pandas as pd
from tqdm import tqdm

from bench.errors import InputError, RunFailed
from bench.runner.config import (
    CONFIG_FILE,
    METHOD_ABSTRACTIONS,
    RunConfig,
    config_difference,
    config_hash,
    text_sha256,
    versions,
)
from bench.runner.executors import LocalPool, run_inprocess, run_local_pool, run_ray
from bench.runner.lock import run_lock
from bench.runner.merge import MergedRun, frame_outcome, merge, read_run_info
from bench.runner.shards import (
    finished_shards,
    make_plan,
    planned_shards,
    read_rows,
    remove_leftovers,
    select_slice,
    shard_path,
)
from bench.runner.worker import COLUMNS, FRAME_RENDER_THREADS, load_factory, set_pipeline
from bench.tables_io import atomic_write_text

log = logging.getLogger(__name__)

EXECUTORS = ("local", "ray")
ON_ERROR = ("skip", "fail")
EXIT_SOME_FRAMES_FAILED = 4
"""CLI exit status of a run that finished (tables written) while some frames failed (``--on-error skip``)."""


@runtime_checkable
class ChecksInputs(Protocol):
    """A pipeline that can refuse its inputs before any frame is refined (:class:`bench.pipeline.Pipeline` is
    one; a pipeline without the method is run as it is)."""

    def check_inputs(self) -> None: ...


@runtime_checkable
class KnowsTrainingDomains(Protocol):
    """An abstraction that names the images its networks were trained on (:class:`bench.abstractions.Abstraction`
    is one); a run warns when the data is outside them (:func:`bench.abstractions.domain_warning`)."""

    def training_domains(self) -> dict[str, str]: ...


@dataclass
class RunResult:
    run_dir: Path
    shards_run: int  # shards computed by this call
    shards_skipped: int  # finished shards found and kept (resume)
    shards_total: int  # shards of the whole run (all slices)
    merged: MergedRun | None  # None while other slices are unfinished
    frames: int = 0  # frames of the shards this call covers (the whole run once merged)
    frames_failed: int = 0  # of those, frames with an error row (see merge.frame_outcome)


def check_device(device: str) -> None:
    """:class:`InputError` (``--device``) when a CUDA device is asked for and this machine has none (or fewer)."""
    if not device.startswith("cuda"):
        return
    import torch

    if not torch.cuda.is_available():
        raise InputError(
            None,
            f"{device!r} asked for, but CUDA is not available here (torch {torch.__version__}, "
            f"torch.cuda.is_available() is False); use --device cpu",
            "--device",
        )
    index = int(device.split(":", 1)[1]) if ":" in device else 0
    if index >= torch.cuda.device_count():
        raise InputError(
            None, f"{device!r} asked for, but only {torch.cuda.device_count()} CUDA device(s) exist", "--device"
        )


GT_DRIFT_NOTE = (
    "--init gt starts at the ground truth, but the refiner moves every pose to the minimum of its "
    "loss, which sits off the ground truth wherever the observed abstraction (the network's features "
    "and masks) differs from the rendered one: refined scores below 100 measure that bias; "
    "`bench eval --init gt` scores the ground truth itself (100)"
)
"""Why refining the ground truth does not score 100 (printed by a ``--init gt`` run that refines)."""


def pipeline_domain_warning(pipeline) -> str | None:
    """:func:`bench.abstractions.domain_warning` of a pipeline that has an abstraction (None otherwise)."""
    abstraction = getattr(pipeline, "abstraction", None)
    if abstraction is None or not isinstance(abstraction, KnowsTrainingDomains):
        return None
    from bench.abstractions import domain_warning

    return domain_warning(abstraction, pipeline.dataset)


def default_run_dir(init: str, root: Path = Path("runs")) -> Path:
    """``runs/<init>-<UTC timestamp>`` with the init spec made file-name safe."""
    safe = re.sub(r"[^A-Za-z0-9._-]+", "_", init).strip("_")[:40] or "run"
    return root / f"{safe}-{time.strftime('%Y%m%d-%H%M%S', time.gmtime())}"


def _run_info(config: RunConfig, pipeline, workers: int = 1, sliced: bool = False) -> dict:
    """The contents of ``config.json``: config, hashes of the inputs, versions, the shard plan
    (:func:`shards.make_plan`: equal shards of ``config.shard_size`` or for a ``sliced`` run, else guided for
    ``workers``)."""
    dataset = pipeline.dataset
    keys = list(dataset.keys)
    n_frames = len(keys) if config.limit is None else min(config.limit, len(keys))
    described = pipeline.describe()
    inputs = {"keyframes_sha256": text_sha256(keys[:n_frames]), "init": pipeline.init.describe(), "pipeline": described}
    cfg = config.to_dict()
    run_hash = config_hash(
        RunConfig.from_dict(
            {**cfg, "extra": {**cfg["extra"], "_inputs": json.dumps(inputs, sort_keys=True, default=str)}}
        )
    )
    return {
        "config": cfg,
        "config_hash": run_hash,
        "abstraction": config.abstraction,
        "abstraction_is_method": config.abstraction in METHOD_ABSTRACTIONS,
        "synthetic": bool(dataset.synthetic),
        "class_names": list(dataset.class_names),
        "inputs": inputs,
        "versions": versions(),
        "plan": make_plan(n_frames, workers, config.shard_size, sliced),
    }


def input_difference(old: dict, new: dict, config: dict) -> list[str]:
    """The input entries (``init``, ``pipeline``, ``keyframes_sha256``) that differ, leaving out the fields that
    merely repeat a config field (e.g. the pipeline's ``iterations``), which the config difference names."""
    out = []
    for name in sorted(set(old) | set(new)):
        a, b = old.get(name), new.get(name)
        if isinstance(a, dict) and isinstance(b, dict):
            keys = [k for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k) and k not in config]
            if keys:
                out.append(f"input {name} changed ({', '.join(keys)})")
        elif a != b:
            out.append(f"input {name} changed")
    return out


def _prepare_run_dir(run_dir: Path, info: dict) -> dict:
    """Write ``config.json`` for a new run, or check an existing one holds the same config and inputs; returns
    the info in force (an existing run keeps its shard plan, also when resumed with other ``--workers``)."""
    path = run_dir / CONFIG_FILE
    if path.is_file():
        old = read_run_info(run_dir)
        if old.get("config_hash") != info["config_hash"]:
            diff = config_difference(old.get("config", {}), info["config"])
            diff += input_difference(old.get("inputs", {}), info["inputs"], info["config"])
            raise InputError(
                path,
                "this run directory holds a different configuration ("
                + "; ".join(diff or ["hash differs"])
                + "); use a new --out",
                "config",
            )
        return {**info, "plan": old["plan"]}
    run_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, json.dumps(info, indent=2, sort_keys=True, default=str) + "\n")
    return info


def run(
    config: RunConfig,
    out: str | Path | None = None,
    *,
    workers: int | None = None,
    executor: str = "local",
    address: str | None = None,
    part: tuple[int, int] | None = None,
    resume: bool = True,
    on_error: str = "skip",
    progress: bool = True,
    quiet: bool = False,
    keep_failed: bool = False,
) -> RunResult:
    """Refine ``config.init`` on ``config``'s dataset into the run directory ``out`` (shards, then merge).

    ``workers``: local processes (default all cores; 1 = in this process). ``part=(i, N)`` runs only the
    shards ``j`` with ``j % N == i`` (Slurm arrays; merge later with :func:`bench.runner.merge`).
    ``resume`` skips shards already finished for the same config (``False`` recomputes them), except those with
    failed frames, which are computed again unless ``keep_failed`` (one line on stderr says so). Under
    ``on_error="fail"`` the first failing frame stops the run with :class:`RunFailed` after the running
    shards finish; finished shards are kept. :class:`RunFailed` also when no frame succeeded.

    Before any frame: the device exists, the pipeline's inputs check out (``check_inputs``), ``out`` is a
    writable directory and no other live run holds its lock (:func:`bench.runner.lock.run_lock`, held until
    the return). Temp files of a killed run of these shards are removed.
    """
    if executor not in EXECUTORS:
        raise InputError(None, f"unknown executor {executor!r}; choose one of {EXECUTORS}", "--executor")
    if on_error not in ON_ERROR:
        raise InputError(None, f"choose one of {ON_ERROR}", "--on-error")
    if part is not None and out is None:
        raise InputError(None, "--shard i/N needs an explicit --out shared by all slices", "--out")
    run_dir = Path(out) if out is not None else default_run_dir(config.init)
    if workers is not None and workers < 1:
        raise InputError(None, f"must be >= 1, got {workers}", "--workers")
    workers = workers or os.cpu_count() or 1

    check_device(config.device)
    # Local workers start now and build their pipelines while this process builds its own (it is one of them).
    pool = LocalPool(workers - 1, config.to_dict()) if executor == "local" and workers > 1 else None
    try:
        pipeline = load_factory(config.pipeline)(config)
        if isinstance(pipeline, ChecksInputs):
            pipeline.check_inputs()
        warning = pipeline_domain_warning(pipeline)
        if warning:
            log.warning(f"bench run: {warning}")
        if config.init == "gt" and getattr(pipeline, "refines", False) and not quiet:
            log.info(f"bench run: note: {GT_DRIFT_NOTE}")
        ready = time.time()
        # Slices of one run (--shard i/N) must agree on the plan without knowing each other's workers.
        info = _run_info(config, pipeline, workers, sliced=part is not None)
        with run_lock(run_dir, part):  # also checks that --out can be written, before any work
            how = _Execution(workers, executor, address, resume, on_error, progress, quiet, keep_failed)
            return _run_locked(config, _Started(pipeline, info, pool, ready), run_dir, part, how)
    finally:
        if pool is not None:
            pool.kill()  # workers left unused (nothing to run, an error); no-op once
            # run_local_pool stopped them


@contextlib.contextmanager
def _render_threads(n: int):
    """Run the block with ``LP_NUM_THREADS=n`` unless the caller set it: this process refines its frames the way
    pool workers do, alone or beside them (:data:`worker.FRAME_RENDER_THREADS`; Mesa llvmpipe reads it once, when
    the process's GL context, made at its first frame, gets its screen)."""
    if "LP_NUM_THREADS" in os.environ:
        yield
        return
    os.environ["LP_NUM_THREADS"] = str(n)
    try:
        yield
    finally:
        os.environ.pop("LP_NUM_THREADS", None)


@dataclass(frozen=True)
class _Execution:
    """How :func:`run` runs its shards (its keyword arguments of the same names): local processes, executor and
    Ray address, resume, error policy, progress bar, quiet, and whether finished shards with failed frames are
    kept."""

    workers: int
    executor: str
    address: str | None
    resume: bool
    on_error: str
    progress: bool
    quiet: bool
    keep_failed: bool


@dataclass(frozen=True)
class _Started:
    """What :func:`run` has made before it takes the run directory's lock: the pipeline and the run's info, the
    local worker pool (None: no pool) and the time the pipeline was ready."""

    pipeline: Any
    info: dict
    pool: LocalPool | None = None
    ready: float | None = None


def _run_locked(config, started: _Started, run_dir: Path, part, how: _Execution) -> RunResult:
    info = _prepare_run_dir(run_dir, started.info)
    run_hash = info["config_hash"]
    all_shards = planned_shards(info["plan"])
    mine = select_slice(all_shards, part)
    removed = remove_leftovers(run_dir, [s.index for s in mine])
    jobs = _jobs_to_run(run_dir, run_hash, all_shards, mine, how)
    header = {k: info[k] for k in ("config", "config_hash", "abstraction", "synthetic", "versions", "inputs")}
    common = {
        "run_dir": str(run_dir),
        "config_dict": config.to_dict(),
        "run_hash": run_hash,
        "header": header,
        "on_error": how.on_error,
    }
    if not how.quiet:
        log.info(
            f"bench run: {run_dir}: {len(jobs)} shard(s) to run, {len(mine) - len(jobs)} already finished; "
            f"{_what_runs(config, info)}"
            f"{'; SYNTHETIC data' if info['synthetic'] else ''}"
            f"{f'; removed {len(removed)} temp file(s) of a killed run' if removed else ''}"
        )
    failure = _execute(jobs, common, config, started, how)
    if failure:
        raise RunFailed(f"{failure} (finished shards kept in {run_dir / 'shards'}; fix and rerun to resume)")
    merged, outcome = _merged_or_slice_outcome(run_dir, run_hash, all_shards, mine, how.quiet)
    return RunResult(
        run_dir, len(jobs), len(mine) - len(jobs), len(all_shards), merged, outcome["frames"], outcome["frames_failed"]
    )


def _jobs_to_run(run_dir: Path, run_hash: str, all_shards: list, mine: list, how: _Execution) -> list:
    """This slice's shards not yet finished for this config (all of them without ``resume``); finished shards
    with failed frames run again unless ``keep_failed`` (one line on stderr says so)."""
    done = finished_shards(run_dir, run_hash, all_shards) if how.resume else set()
    if done and not how.keep_failed:
        retried = _failed_shards(run_dir, [s for s in mine if s.index in done])
        if retried:
            done -= set(retried)
            log.warning(
                f"bench run: retrying {sum(retried.values())} failed frame(s) of {len(retried)} finished shard(s) "
                "(--keep-failed keeps them)"
            )
    return [s for s in mine if s.index not in done]


def _what_runs(config, info: dict) -> str:
    """The run's abstraction as the start line names it; a diagnostic one in capitals."""
    depth_weight = float((info["inputs"].get("pipeline") or {}).get("depth_weight", 0.0) or 0.0)
    if config.abstraction in METHOD_ABSTRACTIONS:
        return f"{config.abstraction} abstraction" + (f" + depth (weight {depth_weight:g})" if depth_weight else "")
    if config.abstraction == "none" and depth_weight:
        return f"DEPTH ONLY (--abstraction none, depth weight {depth_weight:g}; the depth-only baseline)"
    return f"ABSTRACTION {config.abstraction.upper()} (diagnostic)"


def _execute(jobs: list, common: dict, config, started: _Started, how: _Execution):
    """Run ``jobs`` on the chosen executor with a progress bar; the first failure's message, or None."""
    n_frames = sum(len(s.positions) for s in jobs)
    bar = tqdm(total=n_frames, unit="frame", desc="refine", disable=not how.progress or n_frames == 0, smoothing=0.1)
    run_hash, pool = common["run_hash"], started.pool
    try:
        with _render_threads(FRAME_RENDER_THREADS):  # this process refines like the pool workers do
            if not jobs:
                failure = None
            elif how.executor == "ray":
                _, failure = run_ray(jobs, common, bar.update, how.address, config.device.startswith("cuda"))
            elif how.workers == 1 or len(jobs) == 1 or pool is None:
                set_pipeline(run_hash, started.pipeline, started.ready)
                _, failure = run_inprocess(jobs, common, bar.update)
            else:  # this process is one of the workers, with the pipeline it built for the header
                set_pipeline(run_hash, started.pipeline, started.ready)
                _, failure = run_local_pool(jobs, common, bar.update, pool, parent_works=True)
    finally:
        bar.close()
    return failure


def _merged_or_slice_outcome(run_dir: Path, run_hash: str, all_shards: list, mine: list, quiet: bool):
    """``(merged run, outcome)`` once every shard is finished; else ``(None, this slice's outcome)``, RunFailed
    when no frame of the slice succeeded."""
    finished = finished_shards(run_dir, run_hash, all_shards)
    if len(finished) == len(all_shards):
        merged = merge(run_dir, quiet=quiet)
        return merged, merged.info["outcome"]
    if not quiet:
        log.info(
            f"bench run: {len(finished)}/{len(all_shards)} shards finished; run the other slices, then "
            f"`bench merge {run_dir}`"
        )
    outcome = _slice_outcome(run_dir, mine)
    if outcome["frames"] and outcome["frames_failed"] == outcome["frames"]:
        raise RunFailed(
            f"{run_dir}: no frame of this slice succeeded ({outcome['frames_failed']} of "
            f"{outcome['frames']} failed; first error: {outcome['first_error']})"
        )
    return None, outcome


def _failed_shards(run_dir: Path, shards: list) -> dict[int, int]:
    """Shard index -> frames with an error row, of the finished ``shards`` that hold any (a resume recomputes them:
    the cause may be fixed by now)."""
    from bench.runner.worker import STATUS_ERROR

    out = {}
    for s in shards:
        rows = read_rows(shard_path(run_dir, s.index), require_checksum=True)
        failed = int(rows.loc[rows["status"] == STATUS_ERROR, "key"].nunique())
        if failed:
            out[s.index] = failed
    return out


def _slice_outcome(run_dir: Path, mine: list) -> dict:
    """:func:`merge.frame_outcome` of this slice's shards (all finished when this is called)."""
    frames = [read_rows(shard_path(run_dir, s.index), require_checksum=True) for s in mine]
    instances = pd.concat(frames, ignore_index=True) if frames else pd.DataFrame(columns=COLUMNS)
    return frame_outcome(instances, sum(len(s.positions) for s in mine))
