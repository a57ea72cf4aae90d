"""What one worker does: build the pipeline once per process, refine the frames of a shard, score them,
and write the shard file. Used in-process, by local worker processes and by Ray tasks alike.
"""

from __future__ import annotations

import contextlib
import importlib
import os
import random
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np
import pandas as pd

from bench.runner.config import RunConfig
from bench.runner.shards import Shard, shard_path, write_shard

STATUS_OK, STATUS_MISS, STATUS_ERROR = "ok", "miss", "error"
NAN_POSE = [float("nan")] * 16

# One pipeline (dataset, meshes, network, GL context) per process, keyed by the run hash.
_PIPELINES: dict[str, object] = {}
_PIPELINE_READY: list[float] = []  # when this process's pipeline was built (Unix time, s)


class FrameFailed(RuntimeError):
    """A frame failed under ``--on-error fail``; its shard was not written."""


@dataclass
class ShardOutcome:
    index: int
    frames: int
    errors: int
    path: str


def load_factory(spec: str):
    """``"module:function"`` -> the pipeline factory ``function(config: RunConfig) -> pipeline``."""
    module_name, _, func = spec.partition(":")
    return getattr(importlib.import_module(module_name), func or "build_pipeline")


# A pipeline a pool worker built as soon as it started, before the run hash was known: (config dict, pipeline).
_PREBUILT: list[tuple[dict, object]] = []


def get_pipeline(config: RunConfig, run_hash: str):
    """The process's pipeline for this run (built on first use, or the one :func:`prebuild_pipeline` built for
    the same config; each process owns its own GL context)."""
    if run_hash not in _PIPELINES:
        _PIPELINES.clear()
        prebuilt = _PREBUILT.pop() if _PREBUILT else None
        if prebuilt is not None and prebuilt[0] == config.to_dict():
            _PIPELINES[run_hash] = prebuilt[1]
        else:
            _PIPELINES[run_hash] = load_factory(config.pipeline)(config)
            _PIPELINE_READY[:] = [time.time()]
    return _PIPELINES[run_hash]


def prebuild_pipeline(config_dict: dict) -> None:
    """Build the pipeline of ``config_dict`` now, for the first :func:`get_pipeline` of a run with that config
    (a pool worker does this while the parent still prepares the run). A failure is not reported here: the
    first shard builds again and records the error as usual."""
    _PREBUILT.clear()
    try:
        config = RunConfig.from_dict(config_dict)
        with frame_threads():
            _PREBUILT.append((config.to_dict(), load_factory(config.pipeline)(config)))
        _PIPELINE_READY[:] = [time.time()]
    except Exception:  # noqa: BLE001  (reported by the shard that builds it again)
        _PREBUILT.clear()


def set_pipeline(run_hash: str, pipeline, ready: float | None = None) -> None:
    """Register an already built pipeline (the in-process executor reuses the parent's; ``ready``: when it was
    built, Unix time)."""
    _PIPELINES.clear()
    _PIPELINES[run_hash] = pipeline
    _PIPELINE_READY[:] = [time.time() if ready is None else ready]


FRAME_TORCH_THREADS = 1
"""Torch CPU threads while a frame is refined and scored, in every executor: float sums depend on the thread
count, so a frame's numbers are the same with ``--workers 1`` (in-process) and with pool workers."""

FRAME_RENDER_THREADS = 0
"""``LP_NUM_THREADS`` of every process that refines frames (pool workers, the ``bench run`` process beside them or
alone with ``--workers 1``), unless the user set it: 0 = Mesa llvmpipe rasterises in the calling thread. Its
default, one render thread per core, hands every draw and read-back to those threads and waits for them, which
costs a lone process more CPU and wall time for the same frames, and beside other workers only adds hand-offs
(docs/benchmarks.md has the measurement). The poses are the same bit for bit."""

_PROGRESS = None  # the pool's progress queue in a worker process (set by init_worker_process)


def init_worker_process(parent_pid: int | None = None, progress=None, config_dict: dict | None = None) -> None:
    """Initializer of worker processes: one torch thread each and llvmpipe rendering in that thread
    (:data:`FRAME_RENDER_THREADS`; the workers are the parallelism: Mesa llvmpipe would otherwise start one
    render thread per core in every worker).

    With ``parent_pid`` (local pool) the worker dies with that parent (:func:`processes.die_with_parent`) and
    ignores Ctrl-C (the parent stops it); ``progress`` is a queue told once per finished frame; with
    ``config_dict`` it builds that run's pipeline at once (:func:`prebuild_pipeline`)."""
    global _PROGRESS
    if parent_pid is not None:
        import signal

        from bench.runner.processes import die_with_parent

        die_with_parent(parent_pid)
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    _PROGRESS = progress
    os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
    os.environ["OMP_NUM_THREADS"] = "1"
    os.environ.setdefault("LP_NUM_THREADS", str(FRAME_RENDER_THREADS))
    try:
        import torch

        torch.set_num_threads(FRAME_TORCH_THREADS)
    except ImportError:
        pass
    if config_dict is not None:
        prebuild_pipeline(config_dict)


@contextlib.contextmanager
def frame_threads():
    """Run the block with :data:`FRAME_TORCH_THREADS` torch threads, restoring the caller's count after."""
    try:
        import torch
    except ImportError:
        yield
        return
    before = torch.get_num_threads()
    torch.set_num_threads(FRAME_TORCH_THREADS)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def seed_frame(seed: int, frame_index: int) -> None:
    """Seed every RNG from (run seed, frame index): results do not depend on sharding or workers."""
    s = (int(seed) * 1_000_003 + int(frame_index)) % (2**32)
    random.seed(s)
    np.random.seed(s)
    try:
        import torch

        torch.manual_seed(s)
    except ImportError:
        pass


def _flat(T) -> list[float]:
    return NAN_POSE if T is None else [float(v) for v in np.asarray(T, dtype=np.float64).reshape(16)]


def _score(dataset, class_id: int, T_est, T_gt: np.ndarray) -> tuple[float, float]:
    """(ADD, ADD-S) in metres of one estimate (None or non-finite = a miss: inf), by
    :func:`bench.scoring.score_instances`."""
    from bench.scoring import score_instances

    T = np.full((4, 4), np.nan) if T_est is None else np.asarray(T_est, dtype=np.float64)
    errors = score_instances(dataset, [class_id], T[None], T_gt[None])
    return float(errors["add"][0]), float(errors["adds"][0])


def init_offset(T_init: np.ndarray, T_gt: np.ndarray) -> tuple[float, float]:
    """How far an init is from GT, the basin's axes (not a score): rotation angle in degrees and translation
    distance in metres of two (4, 4) poses.

    Computed on the poses as given (views, not the per-class copies :func:`bench.scoring.score_instances`
    makes): numpy's sums then round as they always did here, so runs keep their numbers bit for bit.
    """
    from refiner.geometry import rotation_angle_rad

    return (
        float(np.degrees(rotation_angle_rad(T_init[:3, :3], T_gt[:3, :3]))),
        float(np.linalg.norm(T_init[:3, 3] - T_gt[:3, 3])),
    )


def frame_rows(pipeline, position: int, config: RunConfig, on_error: str) -> list[dict]:
    """Refine and score one frame (``position`` in the run's frame list) -> one row per GT object.

    Every RNG is seeded from (``config.seed``, ``frame.index``), so a frame's numbers do not depend on the
    shard, worker or subset it ran in. A frame whose meta file cannot be read gives one row with
    ``class_id`` 0 (no GT known; left out of the tables, counted in the summary).

    A failing frame (bad file, exception, NaN pose) gives rows with status ``error`` and the reason; under
    ``on_error == "fail"`` it raises :class:`FrameFailed` instead.
    """
    dataset = pipeline.dataset
    key = dataset.keys[position]
    frame, estimates, results, error = None, {}, None, ""
    t0 = time.perf_counter()
    try:
        frame = dataset.frame(position)
        seed_frame(config.seed, frame.index)
        estimates = pipeline.init.estimates(frame)
        results = {r.class_id: r for r in pipeline.refine_frame(frame, estimates)}
    except Exception as exc:  # recorded, the run goes on (or stops under --on-error fail)
        error = f"{type(exc).__name__}: {exc}"
        if on_error == "fail":
            raise FrameFailed(f"frame {key}: {error}") from exc
    seconds = time.perf_counter() - t0
    if frame is None:
        return [_row(key, position, 0, "", _ObjectOutcome(None, None, None, 0, STATUS_ERROR, error), seconds)]
    rows = []
    for obj in frame.objects:
        cid = int(obj.class_id)
        res = results.get(cid) if results else None
        outcome = _object_outcome(obj, estimates.get(cid) if estimates else None, res, results, error)
        row = _row(key, frame.index, cid, dataset.class_names[cid - 1], outcome, seconds)
        try:
            _score_row(row, pipeline, frame, res, outcome, config)
        except Exception as exc:
            if on_error == "fail":
                raise FrameFailed(f"frame {key} class {cid}: {type(exc).__name__}: {exc}") from exc
            # the refinement's own error (e.g. a bad checkpoint) stays first; the scoring failure follows it
            row["status"] = STATUS_ERROR
            row["error"] = "; ".join(e for e in (row["error"], f"scoring: {type(exc).__name__}: {exc}") if e)
            row["add_refined"] = row["adds_refined"] = float("inf")
        if row["status"] == STATUS_ERROR and on_error == "fail":
            raise FrameFailed(f"frame {key} class {cid}: {row['error']}")
        rows.append(row)
    return rows


@dataclass(frozen=True)
class _ObjectOutcome:
    """One object's result in a frame: GT, init and refined poses (4x4 object-to-camera, metres; None where there
    is none), the refinement's iterations, its status and the error (empty when none)."""

    T_gt: np.ndarray | None
    T_init: np.ndarray | None
    T_ref: np.ndarray | None
    iterations: int
    status: str
    error: str


def _object_outcome(obj, T_init, res, results, error: str) -> _ObjectOutcome:
    """The status of GT object ``obj`` from its init estimate (None: missed) and the pipeline's result ``res``
    (None: none; ``results`` None: the frame failed with ``error``)."""
    T_gt = np.asarray(obj.T_cam_obj, dtype=np.float64)
    status, err, T_ref, iters = STATUS_ERROR, error, None, 0
    if res is not None:
        status, err, T_ref, iters = res.status, res.error, res.T_refined, res.iterations
    elif results is not None:
        status, err = STATUS_ERROR, "pipeline returned no result for this object"
    if status == STATUS_OK and (T_ref is None or not np.isfinite(T_ref).all()):
        status, err = STATUS_ERROR, "non-finite refined pose"
    if T_init is None and status != STATUS_ERROR:
        status = STATUS_MISS
    return _ObjectOutcome(T_gt, T_init, T_ref, iters, status, err)


def _score_row(row: dict, pipeline, frame, res, outcome: _ObjectOutcome, config: RunConfig) -> None:
    """Fill ``row``'s acceptance columns, scores and init offsets (in place)."""
    import metrics

    dataset, cid = pipeline.dataset, row["class_id"]
    T_gt, T_init = outcome.T_gt, outcome.T_init
    if isinstance(res, AcceptDecision):
        row.update({k: getattr(res, k) for k in ACCEPT_COLUMNS})
    if res is not None and getattr(res, "T_optimised", None) is not None:
        row["T_optimised"] = _flat(res.T_optimised)
    row["add_init"], row["adds_init"] = _score(dataset, cid, T_init, T_gt)
    T_scored = outcome.T_ref if outcome.status == STATUS_OK else None
    row["add_refined"], row["adds_refined"] = _score(dataset, cid, T_scored, T_gt)
    if T_init is not None and np.isfinite(T_init).all():
        row["rot_init_deg"], row["trans_init_m"] = init_offset(T_init, T_gt)
        if config.overlap:  # two renders per object: only when asked (basin trans)
            row["overlap_init_pct"] = float(
                metrics.mask_overlap_pct(pipeline.silhouette(frame, cid, T_init), pipeline.silhouette(frame, cid, T_gt))
            )


def _row(key, position, cid, name, outcome: _ObjectOutcome, seconds: float) -> dict:
    inf, nan = float("inf"), float("nan")
    return {
        "key": key,
        "index": int(position),
        "class_id": int(cid),
        "object": name,
        "T_gt": _flat(outcome.T_gt),
        "T_init": _flat(outcome.T_init),
        "T_refined": _flat(outcome.T_ref),
        "add_init": inf,
        "adds_init": inf,
        "add_refined": inf,
        "adds_refined": inf,
        "rot_init_deg": nan,
        "trans_init_m": nan,
        "overlap_init_pct": nan,
        "iterations": int(outcome.iterations),
        "seconds": float(seconds),
        "status": outcome.status,
        "error": outcome.error or "",
        "T_optimised": _flat(outcome.T_ref),
        "accepted": True,
        "accept_basis": "",
        **{k: nan for k in ACCEPT_COLUMNS if k.endswith(("_init", "_refined"))},
    }


ACCEPT_COLUMNS = (
    "accepted",
    "accept_basis",
    "accept_score_init",
    "accept_score_refined",
    "depth_score_init",
    "depth_score_refined",
    "mask_score_init",
    "mask_score_refined",
    "edge_score_init",
    "edge_score_refined",
)
"""The acceptance check's columns of ``instances.parquet`` (:class:`bench.pipeline.ObjectResult`,
:mod:`bench.accept`); ``T_optimised`` beside them is the optimiser's pose (``T_refined`` the one kept).
``accept_basis`` is ``""`` where no check ran (``--no-accept-check``, no refinement, a miss)."""


@runtime_checkable
class AcceptDecision(Protocol):
    """A refinement result that carries the acceptance check's decision and scores, one attribute per
    :data:`ACCEPT_COLUMNS` entry (:class:`bench.pipeline.ObjectResult` is one); a result without them keeps the
    columns' defaults (accepted, no basis, NaN scores)."""

    accepted: bool
    accept_basis: str
    accept_score_init: float
    accept_score_refined: float
    depth_score_init: float
    depth_score_refined: float
    mask_score_init: float
    mask_score_refined: float
    edge_score_init: float
    edge_score_refined: float


COLUMNS = list(_row("", 0, 0, "", _ObjectOutcome(None, None, None, 0, STATUS_OK, ""), 0.0).keys())


def shard_timing(started: float, cpu_started: float) -> dict:
    """A shard header's ``timing``: ``pid`` of the process that ran it, Unix times in seconds of when that
    process's pipeline was ready (``pipeline_ready``), the shard began (``started``) and its frames were done
    (``finished``, before the file is written), and ``cpu_s``, the CPU seconds of the process (all its threads)
    meanwhile (``time.process_time`` since ``cpu_started``): less than the wall time when other processes take
    the cores, more when llvmpipe renders on several."""
    return {
        "pid": os.getpid(),
        "pipeline_ready": _PIPELINE_READY[0] if _PIPELINE_READY else None,
        "started": started,
        "finished": time.time(),
        "cpu_s": time.process_time() - cpu_started,
    }


def run_shard(
    run_dir: str, config_dict: dict, run_hash: str, shard: Shard, header: dict, on_error: str, progress=None
) -> ShardOutcome:
    """Refine the frames of ``shard`` and write ``RUN_DIR/shards/NNNN.parquet`` atomically.

    ``progress`` is an optional queue (or callable) told once per finished frame (default: the pool's queue).
    Frames run with :data:`FRAME_TORCH_THREADS` torch threads whatever the executor. The header's ``timing``
    (:func:`shard_timing`) says which process ran the shard and when: the run's timeline, never its numbers.
    """
    config = RunConfig.from_dict(config_dict)
    progress = _PROGRESS if progress is None else progress
    rows: list[dict] = []
    started, cpu_started = time.time(), time.process_time()
    with frame_threads():
        pipeline = get_pipeline(config, run_hash)
        for position in shard.positions:
            rows.extend(frame_rows(pipeline, position, config, on_error))
            if progress is not None:
                (progress if callable(progress) else progress.put)(1)
    df = pd.DataFrame(rows, columns=COLUMNS)
    path = shard_path(Path(run_dir), shard.index)
    write_shard(
        path,
        df,
        {
            **header,
            "shard": shard.index,
            "start": shard.start,
            "stop": shard.stop,
            "timing": shard_timing(started, cpu_started),
        },
    )
    return ShardOutcome(shard.index, len(shard.positions), int((df["status"] == STATUS_ERROR).sum()), str(path))
