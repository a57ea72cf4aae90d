"""Runner throughput: frames per minute with 1 and 2 local workers in one run, and the speedup ratio.

The same run (default synthetic benchmark: all 24 frames, ``posecnn`` init, 50 iterations, default abstraction
unless ``--abstraction``, shard size chosen by the runner unless ``--shard-size``) is executed into fresh run
directories with ``--workers 1`` (in-process) and ``--workers 2`` (this process and one spawned worker, one
torch thread and one GL context each; the worker starts at once and builds its pipeline while this process
builds its own), i.e. ``bench run --init posecnn --workers W``, alternated ``--repeat`` times. Wall time
includes everything a user waits for but this process's torch import: pipeline start-up, refinement, scoring,
shard writes and the merge. The machine's load
average is sampled every 5 s during each run and printed (other processes share the cores).

    python benchmarks/bm_runner.py [--frames 24] [--iterations 50] [--abstraction oracle] [--shard-size S] [--repeat 2]
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import threading
import time
from pathlib import Path

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")


def _sample_load(loads: list, stop: threading.Event) -> None:
    loads.append(os.getloadavg()[0])
    while not stop.wait(5.0):
        loads.append(os.getloadavg()[0])


def main(argv=None) -> int:
    import torch

    torch.set_num_threads(1)
    from bench.datasets import resolve_data_root
    from bench.runner import RunConfig, default_abstraction, run

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=24)
    p.add_argument("--iterations", type=int, default=50)
    p.add_argument("--abstraction", default=None, choices=("learned", "oracle", "none"))
    p.add_argument("--shard-size", type=int, default=None, help="default: the runner's choice")
    p.add_argument("--init", default="posecnn")
    p.add_argument("--repeat", type=int, default=1, help="alternate 1 and 2 workers this many times")
    args = p.parse_args(argv)

    config = RunConfig(init=args.init, data_root=str(resolve_data_root(None).resolve()), limit=args.frames,
                       abstraction=args.abstraction or default_abstraction(), iterations=args.iterations,
                       shard_size=args.shard_size)
    print(f"bm_runner: {args.frames} frames, {args.iterations} iterations, abstraction {config.abstraction}, "
          f"init {config.init}, shard size {args.shard_size or 'auto'}, {os.cpu_count()} cores, "
          f"load average {os.getloadavg()[0]:.1f} (other processes share these cores)")
    rates: dict[int, list[float]] = {1: [], 2: []}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.repeat):                 # interleaved: 1, 2, 1, 2, ... workers
            for workers in (1, 2):
                loads, stop = [], threading.Event()
                sampler = threading.Thread(target=_sample_load, args=(loads, stop), daemon=True)
                sampler.start()
                t0 = time.perf_counter()
                res = run(config, Path(tmp) / f"w{workers}-{r}", workers=workers, progress=False, quiet=True)
                seconds = time.perf_counter() - t0
                stop.set()
                sampler.join()
                n = res.merged.instances["key"].nunique()
                rates[workers].append(60.0 * n / seconds)
                plan = res.merged.info["plan"]
                print(f"  run {r + 1}, workers={workers}: {n} frames in {seconds:6.1f} s = {rates[workers][-1]:6.2f} "
                      f"frames/min ({plan['n_shards']} shards of {plan['shard_size']}); load average during the "
                      f"run min {min(loads):.1f} / mean {sum(loads) / len(loads):.1f} / max {max(loads):.1f}",
                      flush=True)
            print(f"  run {r + 1}: speedup 2 vs 1 workers {rates[2][-1] / rates[1][-1]:.2f}x", flush=True)
    print(f"  speedup 2 vs 1 workers, best rates of {args.repeat}: {max(rates[2]) / max(rates[1]):.2f}x (target "
          f">= 1.8x; load average now {os.getloadavg()[0]:.1f}; with 2 workers this process is one of them and the "
          "spawned one builds its pipeline meanwhile; with 1, Mesa llvmpipe renders on every core)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
