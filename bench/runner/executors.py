"""Where shards run: in this process, in local worker processes (spawn), or as Ray tasks.

Every executor calls :func:`bench.runner.worker.run_shard` per shard; a shard file is written by the
worker itself, so finished shards survive whatever happens to the parent. Each returns
``(outcomes, failure)`` where ``failure`` is the first error text under ``--on-error fail`` (else None).
"""

from __future__ import annotations

import collections
import contextlib
import multiprocessing as mp
import os
import queue as queue_mod
import threading
from concurrent.futures import ProcessPoolExecutor, wait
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


class LocalPool:
    """``size`` spawned worker processes (one torch thread and one GL context each), started at once.

    Given the run's ``config_dict``, each worker builds the pipeline as soon as it starts
    (:func:`bench.runner.worker.prebuild_pipeline`), while the parent still builds its own and plans the run.
    Workers die with this process (``PR_SET_PDEATHSIG``); :meth:`kill` stops them now (also once the work is
    done: every shard file is written by then, and nobody waits for the workers to tear down torch and GL). No
    manager process: progress comes back on :attr:`ticks`, a queue handed to each worker when it starts.
    """

    def __init__(self, size: int, config_dict: dict | None = None):
        ctx = mp.get_context("spawn")
        self.size = size
        self.ticks = ctx.Queue()
        self.executor = ProcessPoolExecutor(
            max_workers=size,
            mp_context=ctx,
            initializer=init_worker_process,
            initargs=(os.getpid(), self.ticks, config_dict),
        )
        self.closed = False
        # Processes start on demand: one no-op task each starts them now; it is done once a worker is ready.
        self.ready = [self.executor.submit(int) for _ in range(size)]

    def kill(self) -> None:
        """Cancel queued shards and SIGKILL the workers (their unfinished shards are not written); no-op when
        called again."""
        if not self.closed:
            self.closed = True
            _kill_workers(self.executor)
            self.ticks.close()


def run_local_pool(
    jobs: list[Shard], common: dict, tick: Tick, workers: int | LocalPool, parent_works: bool = False
) -> tuple[list[ShardOutcome], str | None]:
    """Run shards on a :class:`LocalPool` (or on ``workers`` processes started here) and, with
    ``parent_works``, in this process too (its pipeline registered with :func:`worker.set_pipeline`).

    Shards are handed out one at a time from one queue, in order, to whoever is free (this process takes the
    first; a worker once it has started), so a worker that starts late or a slow shard delays the run by at
    most one shard, and a run this process finishes alone does not wait for a worker still starting. Under
    ``--on-error fail`` nobody takes a new shard after the first failure; the running ones finish and are kept.
    Workers are killed once every shard is done (their files are written; their exit would be serial time) and
    when this call is interrupted (Ctrl-C, SIGTERM, an unexpected error).
    """
    pool = workers if isinstance(workers, LocalPool) else LocalPool(workers)
    queue = _ShardQueue(jobs, tick)
    first = queue.take() if parent_works else None
    stop = threading.Event()
    drainer = threading.Thread(target=_drain, args=(pool.ticks, queue.locked_tick, stop), daemon=True)
    feeders = [threading.Thread(target=queue.feed, args=(pool, common, ready), daemon=True) for ready in pool.ready]
    try:
        drainer.start()
        for thread in feeders:
            thread.start()
        shard = first
        while shard is not None:
            queue.run_one(shard, lambda s: run_shard(shard=s, progress=queue.locked_tick, **common))
            shard = queue.take()
        for thread in feeders:
            while thread.is_alive():
                thread.join(timeout=0.2)
        if queue.errors:
            raise queue.errors[0]
    except BaseException:
        stop.set()
        pool.kill()
        raise
    else:
        pool.ticks.put(END_OF_TICKS)  # the ticks in the queue are passed on, then the workers are stopped:
        drainer.join(timeout=2)  # every shard is written, waiting for them to exit would be serial time
        pool.kill()
        with queue.lock:  # ticks a worker had not flushed yet: counted from the shards done
            tick(max(0, sum(o.frames for o in queue.outcomes) - queue.ticked))
    return queue.outcomes, (queue.failures[0] if queue.failures else None)


class _ShardQueue:
    """The shards of :func:`run_local_pool` still to run, handed out in order under one lock, and what came back:
    outcomes, frame failures (``--on-error fail``: nobody takes a new shard after one), unexpected errors of the
    feeder threads, and the progress ticks passed on."""

    def __init__(self, jobs: list[Shard], tick: Tick):
        self.todo, self.lock = collections.deque(jobs), threading.Lock()
        self.tick = tick
        self.outcomes: list[ShardOutcome] = []
        self.failures: list[str] = []
        self.errors: list[BaseException] = []
        self.ticked = 0

    def take(self) -> Shard | None:
        with self.lock:
            return self.todo.popleft() if self.todo and not self.failures and not self.errors else None

    def left(self) -> bool:
        with self.lock:
            return bool(self.todo) and not self.failures and not self.errors

    def locked_tick(self, n: int) -> None:
        with self.lock:
            self.ticked += n
            self.tick(n)

    def run_one(self, shard: Shard, submit) -> None:
        try:
            self.outcomes.append(submit(shard))
        except FrameFailed as exc:
            self.failures.append(str(exc))

    def feed(self, pool: LocalPool, common: dict, ready) -> None:
        """One worker's thread: once the worker has started, run shards on it until none is left."""
        try:
            while not ready.done():  # a worker still starting takes no shard: whoever is free may run it
                if not self.left():
                    return
                wait([ready], timeout=0.2)
            while (shard := self.take()) is not None:
                self.run_one(shard, lambda s: pool.executor.submit(run_shard, shard=s, **common).result())
        except BaseException as exc:  # noqa: BLE001  (re-raised in the main thread)
            self.errors.append(exc)


END_OF_TICKS = None
"""What the parent puts on the ticks queue once every shard is done: the drainer passes on the ticks before it and
returns at once (a drainer that only polled ``stop`` would sit out its poll interval: serial time at the end)."""


def _drain(ticks, tick: Tick, stop: threading.Event) -> None:
    """Pass the workers' progress ticks on to ``tick`` until :data:`END_OF_TICKS` arrives, ``stop`` is set (an
    interrupted run) or the queue is closed."""
    while True:
        try:
            n = ticks.get(timeout=0.2)
        except queue_mod.Empty:
            if stop.is_set():
                return
            continue
        except (EOFError, OSError, ValueError):
            return
        if n is END_OF_TICKS:
            return
        tick(n)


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


def run_ray(
    jobs: list[Shard],
    common: dict,
    tick: Tick,
    address: str | None,
    use_gpu: bool,
) -> tuple[list[ShardOutcome], str | None]:
    """Run shards as Ray tasks (``num_gpus=1`` per task when CUDA is used). Connects to ``address`` unless
    Ray is already initialised in this process (e.g. a local ``ray.init`` in tests)."""
    try:
        import ray
    except ImportError:
        raise InputError(
            None,
            'the Ray executor needs the optional extra: pip install "ray[default]>=2.9,<3" (or pip install arc6d[ray])',
            "--executor",
        ) from None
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
