"""Runner throughput: frames per minute with 1 and 2 local workers in one run, and the speedup ratio.

The same run (default synthetic benchmark: all 24 frames, ``posecnn`` init, 50 iterations, default abstraction
unless ``--abstraction``, the runner's guided shard plan unless ``--shard-size``) is executed into fresh run
directories as ``bench run --init posecnn --limit 24 --workers W`` commands (a fresh process each; ``--in-process``
calls ``bench.runner.run`` here instead), ``--workers 1`` (in-process) and ``--workers 2`` (the ``bench run``
process and one spawned worker, one torch thread and one GL context each; the worker starts at once and builds
its pipeline while the parent builds its own; every process renders in its own thread) ``--repeat`` times, in
the order 1 2, 2 1, 1 2, ... (a steady drift of the host's speed cancels in pairs of rounds). Wall time includes
everything a user waits for: imports, pipeline start-up, refinement, scoring, shard writes and the merge. The
machine's load average is sampled every 5 s during each run and printed (other processes share the cores). After
each run its timeline (:func:`timeline`, from the shard headers' ``timing``): per process when its pipeline was
ready, its busy wall and CPU seconds, its idle time at the end, and the time after the last shard.

Each round prints the raw ratio (1-worker wall / 2-worker wall) and the ratio at equal CPU speed (the 2-worker
wall scaled by the frames' CPU seconds on 1 vs 2 workers), since the host's speed can drift between runs; the
medians over the rounds follow. The ratio is only meaningful on an otherwise idle machine: beside other jobs each
process gets a share of the cores, not a core. The current figures and the machine they were taken on are in
docs/benchmarks.md.

    python benchmarks/bm_runner.py [--frames 24] [--iterations 50] [--abstraction oracle] [--shard-size S] [--repeat 2]
                                   [--workers 1,2] [--repo DIR] [--in-process]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import pandas as pd

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
REPO = Path(__file__).resolve().parents[1]


def _sample_load(loads: list, stop: threading.Event) -> None:
    loads.append(os.getloadavg()[0])
    while not stop.wait(5.0):
        loads.append(os.getloadavg()[0])


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=24)
    p.add_argument("--iterations", type=int, default=50)
    p.add_argument("--abstraction", default=None, choices=("learned", "oracle", "none"))
    p.add_argument("--shard-size", type=int, default=None, help="default: the runner's choice")
    p.add_argument("--init", default="posecnn")
    p.add_argument("--repeat", type=int, default=1, help="alternate 1 and 2 workers this many times")
    p.add_argument(
        "--in-process",
        action="store_true",
        help="call bench.runner.run() in this process instead of a fresh `bench run` process per run "
        "(then torch is imported once, and this process's GL context is made by the first run)",
    )
    p.add_argument("--workers", default="1,2", help="worker counts to alternate (default 1,2)")
    p.add_argument(
        "--repo",
        type=Path,
        default=REPO,
        help="checkout whose `bench run` is timed (default this one; e.g. an export of an older commit)",
    )
    args = p.parse_args(argv)
    counts = [int(w) for w in args.workers.split(",")]
    from bench.runner import default_abstraction

    abstraction = args.abstraction or default_abstraction()
    print(
        f"bm_runner: {args.frames} frames, {args.iterations} iterations, abstraction {abstraction}, "
        f"init {args.init}, shard size {args.shard_size or 'auto'}, {os.cpu_count()} cores, "
        f"{'in this process' if args.in_process else f'a fresh `bench run` process of {args.repo} per run'}, "
        f"load average {os.getloadavg()[0]:.1f} (other processes share these cores)"
    )
    rates: dict[int, list[float]] = {w: [] for w in counts}
    costs: dict[int, tuple[float, float] | None] = {}
    corrected: list[float] = []
    walls: dict[int, float] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.repeat):  # interleaved 1, 2, 2, 1, 1, 2, ... workers: a steady drift
            for workers in counts if r % 2 == 0 else counts[::-1]:  # of the host's speed cancels in pairs
                loads, stop = [], threading.Event()
                sampler = threading.Thread(target=_sample_load, args=(loads, stop), daemon=True)
                sampler.start()
                out = Path(tmp) / f"w{workers}-{r}"
                t0, launched = time.perf_counter(), time.time()
                (_run_in_process if args.in_process else _run_command)(args, abstraction, workers, out)
                seconds = time.perf_counter() - t0
                stop.set()
                sampler.join()
                n = pd.read_parquet(out / "instances.parquet", columns=["key"])["key"].nunique()
                plan = json.loads((out / "config.json").read_text())["plan"]
                sizes = plan.get("shard_sizes") or plan["shard_size"]  # guided plan, or equal shards
                rates[workers].append(60.0 * n / seconds)
                print(
                    f"  run {r + 1}, workers={workers}: {n} frames in {seconds:6.1f} s = {rates[workers][-1]:6.2f} "
                    f"frames/min ({plan['n_shards']} shards of {sizes}); load average during the "
                    f"run min {min(loads):.1f} / mean {sum(loads) / len(loads):.1f} / max {max(loads):.1f}",
                    flush=True,
                )
                print(timeline(out, launched, launched + seconds), flush=True)
                costs[workers] = balanced_seconds(out, launched, launched + seconds)
                walls[workers] = seconds
            if {1, 2} <= set(counts):
                line = f"  run {r + 1}: speedup 2 vs 1 workers {rates[2][-1] / rates[1][-1]:.2f}x"
                if costs.get(1) and costs.get(2):
                    (cpu1, _), (cpu2, wall2) = costs[1], costs[2]
                    corrected.append(speed_corrected_ratio(walls[1], walls[2], cpu1, cpu2))
                    line += (
                        f"; the same frames took {cpu1:.1f} CPU s on 1 worker, {cpu2:.1f} on 2 "
                        f"({cpu2 / cpu1:.2f}x: above 1, a core is slower while both are busy); with the busy "
                        f"time split evenly 2 workers would take {wall2:.1f} s "
                        f"({walls[1] / wall2:.2f}x vs the 1-worker run); at the 1-worker run's CPU speed "
                        f"{corrected[-1]:.2f}x"
                    )
                print(line, flush=True)
    if {1, 2} <= set(counts):
        raw = [two / one for one, two in zip(rates[1], rates[2])]
        print(
            f"  speedup 2 vs 1 workers per round: {' '.join(f'{r:.2f}x' for r in raw)}, median "
            f"{statistics.median(raw):.2f}x; best rates of {args.repeat}: {max(rates[2]) / max(rates[1]):.2f}x "
            f"(target >= 1.8x; load average now {os.getloadavg()[0]:.1f}; with 2 workers the `bench run` process "
            "is one of them and the spawned one builds its pipeline meanwhile; every process renders in its own "
            "thread)"
        )
        if corrected:
            print(
                f"  speedup at equal CPU speed (each round's 2-worker wall scaled by its frames' CPU seconds on 1 "
                f"vs 2 workers): {' '.join(f'{c:.2f}x' for c in corrected)}, mean "
                f"{sum(corrected) / len(corrected):.2f}x, median {statistics.median(corrected):.2f}x"
            )
    return 0


def speed_corrected_ratio(wall1: float, wall2: float, cpu1: float, cpu2: float) -> float:
    """1-worker wall over 2-worker wall with the 2-worker run brought to the 1-worker run's machine speed: the
    same frames' CPU seconds measure it (``cpu2 / cpu1`` above 1 = the machine was slower during the 2-worker
    run, e.g. other jobs on the host), so ``wall1 / (wall2 * cpu1 / cpu2)``. On a host whose speed drifts
    between runs (same frames 64-83 CPU s within minutes) it separates the runner's scaling from the drift;
    both ratios are printed."""
    return wall1 * cpu2 / (wall2 * cpu1)


def shard_timings(run_dir: Path) -> list[dict] | None:
    """The ``timing`` records of a run's shard headers (None if one has none: a version before the timeline)."""
    from bench.runner.shards import read_header

    timings = [read_header(p).get("timing") for p in sorted((run_dir / "shards").glob("[0-9]*.parquet"))]
    return None if None in timings else timings


def balanced_seconds(run_dir: Path, launched: float, ended: float) -> tuple[float, float] | None:
    """``(CPU s of all shards, wall s the run would take with its shards' busy time split evenly)``: the mean
    first-shard start, plus the busy seconds over the processes, plus the time after the last shard."""
    timings = shard_timings(run_dir)
    if timings is None:
        return None
    pids = sorted({t["pid"] for t in timings})
    start = sum(min(t["started"] for t in timings if t["pid"] == q) for q in pids) / len(pids) - launched
    busy = sum(t["finished"] - t["started"] for t in timings)
    return sum(t.get("cpu_s", float("nan")) for t in timings), start + busy / len(pids) + (
        ended - max(t["finished"] for t in timings)
    )


def timeline(run_dir: Path, launched: float, ended: float) -> str:
    """Where the wall time of a run went, per process, from its shard headers' ``timing`` (Unix times): when
    the pipeline was ready, the first shard began, the frames of its shards took, the last one ended, and how
    long the process then waited for the others, and the merge and exit after the last shard (all seconds)."""
    timings = shard_timings(run_dir)
    if timings is None:
        return "    (no timing in the shard headers: a version before the timeline)"
    last = max(t["finished"] for t in timings)
    lines = []
    for pid in sorted({t["pid"] for t in timings}, key=lambda q: min(t["started"] for t in timings if t["pid"] == q)):
        mine = [t for t in timings if t["pid"] == pid]
        ready = mine[0]["pipeline_ready"] or float("nan")
        first, done = min(t["started"] for t in mine), max(t["finished"] for t in mine)
        busy = sum(t["finished"] - t["started"] for t in mine)
        cpu = sum(t.get("cpu_s", float("nan")) for t in mine)
        lines.append(
            f"    process {pid}: pipeline ready {ready - launched:5.1f} s, first shard at "
            f"{first - launched:5.1f} s, {len(mine)} shards busy {busy:6.1f} s ({cpu:6.1f} CPU s), done at "
            f"{done - launched:6.1f} s, then idle {last - done:5.1f} s"
        )
    lines.append(f"    after the last shard: {ended - last:4.1f} s (shard write, merge, scoring tables, exit)")
    return "\n".join(lines)


def _run_command(args, abstraction: str, workers: int, out: Path) -> None:
    cmd = [
        sys.executable,
        "-m",
        "bench.cli",
        "run",
        "--init",
        args.init,
        "--limit",
        str(args.frames),
        "--iterations",
        str(args.iterations),
        "--abstraction",
        abstraction,
        "--workers",
        str(workers),
        "--out",
        str(out),
        "--no-progress",
    ]
    if args.shard_size:
        cmd += ["--shard-size", str(args.shard_size)]
    env = {**os.environ, "PYTHONPATH": str(args.repo)}
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=args.repo)
    if proc.returncode != 0:
        raise SystemExit(f"bench run --workers {workers} failed ({proc.returncode}): {proc.stderr.strip()[-2000:]}")


def _run_in_process(args, abstraction: str, workers: int, out: Path) -> None:
    import torch

    torch.set_num_threads(1)
    from bench.datasets import resolve_data_root
    from bench.runner import RunConfig, run

    config = RunConfig(
        init=args.init,
        data_root=str(resolve_data_root(None).resolve()),
        limit=args.frames,
        abstraction=abstraction,
        iterations=args.iterations,
        shard_size=args.shard_size,
    )
    run(config, out, workers=workers, progress=False, quiet=True)


if __name__ == "__main__":
    sys.exit(main())
