"""Where shards run: in this process, in local worker processes (spawn), or as Ray tasks.

Every executor calls :func:`bench.runner.worker.run_shard` per shard; a shard file is written by the
worker itself, so finished shards survive whatever happens to the parent. Each returns
``(outcomes, failure)`` where ``failure`` is the first error text under ``--on-error fail`` (else None).
"""
from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
import queue as queue_mod
import threading
from concurrent.futures import FIRST_EXCEPTION, ProcessPoolExecutor, wait
from typing import Callable

from bench.errors import InputError
from bench.runner.shards import Shard
from bench.runner.worker import FrameFailed, ShardOutcome, init_worker_process, run_shard

Tick = Callable[[int], None]


def run_inprocess(jobs: list[Shard], common: dict, tick: Tick) -> tuple[list[ShardOutcome], str | None]:
    """Run shards one after another in this process (``--workers 1``: no start-up cost)."""
    outcomes = []
    for shard in jobs:
        try:
            outcomes.append(run_shard(shard=shard, progress=tick, **common))
        except FrameFailed as exc:
            return outcomes, str(exc)
    return outcomes, None


def run_local_pool(jobs: list[Shard], common: dict, tick: Tick, workers: int) -> tuple[list[ShardOutcome], str | None]:
    """Run shards on ``workers`` spawned processes (one torch thread and one GL context each).

    Workers die with this process (``PR_SET_PDEATHSIG``) and are killed when this call is interrupted (Ctrl-C,
    SIGTERM, an unexpected error); shards they finished stay on disk. No manager process: progress comes back
    on a queue handed to each worker when it starts.
    """
    ctx = mp.get_context("spawn")
    outcomes: list[ShardOutcome] = []
    failure = None
    ticks = ctx.Queue()
    stop = threading.Event()

    def drain():
        while not stop.is_set():
            try:
                tick(ticks.get(timeout=0.2))
            except queue_mod.Empty:
                continue
            except (EOFError, OSError, ValueError):
                return

    drainer = threading.Thread(target=drain, daemon=True)
    drainer.start()
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=init_worker_process,
                               initargs=(os.getpid(), ticks))
    try:
        pending = {pool.submit(run_shard, shard=s, **common) for s in jobs}
        while pending:
            done, pending = wait(pending, return_when=FIRST_EXCEPTION)
            for fut in done:
                exc = fut.exception()
                if exc is None:
                    outcomes.append(fut.result())
                elif isinstance(exc, FrameFailed):
                    failure = failure or str(exc)
                else:
                    raise exc
            if failure:  # stop handing out new shards; the ones running finish and are kept
                for fut in pending:
                    fut.cancel()
    except BaseException:
        _kill_workers(pool)
        raise
    else:
        pool.shutdown(wait=True)
    finally:
        stop.set()
        drainer.join(timeout=2)
        ticks.close()
    return outcomes, failure


def _kill_workers(pool: ProcessPoolExecutor) -> None:
    """Stop a pool now: cancel queued shards and SIGKILL its workers (their unfinished shards are not written)."""
    processes = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in processes:
        with contextlib.suppress(Exception):
            proc.kill()
    for proc in processes:
        with contextlib.suppress(Exception):
            proc.join(timeout=5)


def run_ray(jobs: list[Shard], common: dict, tick: Tick, address: str | None, use_gpu: bool,
            ) -> tuple[list[ShardOutcome], str | None]:
    """Run shards as Ray tasks (``num_gpus=1`` per task when CUDA is used). Connects to ``address`` unless
    Ray is already initialised in this process (e.g. a local ``ray.init`` in tests)."""
    try:
        import ray
    except ImportError:
        raise InputError(None, "the Ray executor needs the optional extra: pip install \"ray[default]>=2.9,<3\" "
                               "(or pip install arc6d[ray])", "--executor") from None
    if not ray.is_initialized():
        ray.init(address=address, log_to_driver=False)
    task = ray.remote(num_cpus=1, num_gpus=1 if use_gpu else 0, max_retries=2)(_ray_shard)
    refs = {task.remote(shard=s, **common): s for s in jobs}
    outcomes, failure = [], None
    pending = list(refs)
    while pending:
        done, pending = ray.wait(pending, num_returns=1)
        for ref in done:
            result = ray.get(ref)
            if isinstance(result, str):
                failure = failure or result
                for r in pending:
                    ray.cancel(r)
                pending = []
            else:
                outcomes.append(result)
                tick(result.frames)
    return outcomes, failure


def _ray_shard(**kwargs) -> ShardOutcome | str:
    init_worker_process()
    try:
        return run_shard(**kwargs)
    except FrameFailed as exc:
        return str(exc)
