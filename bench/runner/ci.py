"""The CI regression run and its baseline ``results/ci_baseline.json``.

The run: ``bench run --init posecnn --limit 12`` (the main job on its first 12 frames) on the embedded synthetic
benchmark with the DEFAULT method (the learned abstraction once its reference checkpoint exists, else the oracle,
said in the baseline; the default preset and label map), 50 iterations, seed 0. The regression test re-runs it
and requires every refined AUC (ADD / ADD-S, ALL and MEAN) within ``tolerance_auc`` points of the baseline and
refined − init at least ``RGB_MIN_GAIN`` on MEAN and ALL, so CI fails when the main job's gain is lost.

A second run guards the RGB-D method's gain on the main job's init (``RGBD_RUN``: ``bench run --init posecnn
--limit 12 --refine-preset rgbd``): its refined AUCs stay within ``tolerance_auc`` of the baseline's
``rgbd_posecnn`` block and refined − init stays at least ``RGBD_MIN_GAIN`` on MEAN and ALL.

A third run guards the texture abstraction (the default on real frames) on the same frames (``TEXTURE_RUN``:
``--abstraction texture``): the baseline's ``texture_posecnn`` block, with ``TEXTURE_MIN_GAIN``.

Regenerate: ``python -m bench.runner.ci [--out results/ci_baseline.json] [--workers 2]``.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import platform
import socket
import sys
import tempfile
import time
from pathlib import Path

from refiner.presets import DEFAULT_ITERATIONS  # torch-free

log = logging.getLogger(__name__)

REPO = Path(__file__).resolve().parents[2]
BASELINE = REPO / "results" / "ci_baseline.json"
CI_RUN = {"init": "posecnn", "limit": 12, "iterations": DEFAULT_ITERATIONS, "shard_size": 3, "seed": 0}
RGBD_RUN = {
    "init": "posecnn",
    "limit": 12,
    "iterations": DEFAULT_ITERATIONS,
    "shard_size": 3,
    "seed": 0,
    "refine_preset": "rgbd",
}
TEXTURE_RUN = dict(CI_RUN)
TEXTURE_ABSTRACTION = "texture"
RGB_MIN_GAIN = {"ADD": 5.0, "ADD-S": 1.0}
"""Smallest refined − init AUC (points) the default RGB run must keep, on MEAN and ALL: the
method's required ADD gain (+5); the baseline gains +8.2 / +9.6 ADD and +2.7 / +3.4 ADD-S (MEAN / ALL) on these
12 frames, so ADD-S must keep
at least +1 (per-parameter AdaGrad, the previous default `robust`, gave +4.9 / +5.3 ADD and +0.8 / +0.35 ADD-S
here)."""
RGBD_MIN_GAIN = {"ADD": 12.0, "ADD-S": 6.0}
"""Smallest refined − init AUC (points) the rgbd run must keep, on MEAN and ALL: the baseline gains +14.8 / +17.3
ADD and +8.2 / +8.6 ADD-S (MEAN / ALL) on these 12 frames (``rgbd`` is tuned for real frames; the former ``rgbd``,
now ``ray-pyramid-depth``, gained +18.7 / +22.6 and +8.8 / +11.2 here)."""
TEXTURE_MIN_GAIN = {"ADD": 5.0, "ADD-S": 1.0}
"""Smallest refined − init AUC (points) the texture abstraction must keep on these 12 frames, on MEAN and ALL (the
same floor as the default's; its own gains are in the baseline's ``texture_posecnn`` block)."""
TOLERANCE_AUC = 2.0
"""Allowed |refined AUC - baseline| in percentage points (GL rasterisation and float summation order differ
slightly between machines and drivers; same machine + seed gives identical numbers)."""
SCORES = [("ADD", "ALL"), ("ADD-S", "ALL"), ("ADD", "MEAN"), ("ADD-S", "MEAN")]


def ci_config(abstraction: str | None = None, run: dict = CI_RUN):
    """The :class:`RunConfig` of a CI run (default data root, default abstraction; ``run``: ``CI_RUN`` or
    ``RGBD_RUN``)."""
    from bench.datasets import resolve_data_root
    from bench.runner import RunConfig, default_abstraction

    return RunConfig(
        data_root=str(resolve_data_root(None).resolve()), abstraction=abstraction or default_abstraction(), **run
    )


def scores(merged) -> dict:
    """``{"init": {"ADD ALL": ..}, "refined": {..}}`` AUC percent from a :class:`MergedRun`."""
    out = {}
    for part, table in (("init", merged.init_table), ("refined", merged.refined_table)):
        t = table.set_index("object")
        out[part] = {f"{col} {row}": round(float(t.loc[row, col]), 4) for col, row in SCORES}
    return out


def ci_run(out_dir: str | Path, workers: int = 2, abstraction: str | None = None, run_spec: dict = CI_RUN):
    """Run a CI configuration into ``out_dir``; returns ``(config, MergedRun, seconds)``."""
    from bench.runner import run

    config = ci_config(abstraction, run_spec)
    t0 = time.perf_counter()
    res = run(config, out_dir, workers=workers, progress=False, quiet=True)
    return config, res.merged, time.perf_counter() - t0


def regenerate(path: str | Path = BASELINE, workers: int = 2) -> dict:
    """Re-run the CI configuration and write the baseline JSON (with how it was produced)."""
    from bench.runner.config import METHOD_ABSTRACTIONS, git_commit, versions

    with tempfile.TemporaryDirectory() as tmp:
        config, merged, seconds = ci_run(Path(tmp) / "run", workers)
        rgbd_config, rgbd_merged, rgbd_seconds = ci_run(Path(tmp) / "rgbd", workers, run_spec=RGBD_RUN)
        texture = ci_run(Path(tmp) / "texture", workers, TEXTURE_ABSTRACTION, TEXTURE_RUN)
    shown_path = Path(path).relative_to(REPO) if Path(path).is_relative_to(REPO) else path
    baseline = {
        "what": "CI regression baseline: refined AUC (percent) of the CI run; tests/test_ci_regression.py re-runs "
        "it and requires each refined score within tolerance_auc of these and refined - init >= min_gain "
        "on MEAN and ALL",
        "command": f"python -m bench.runner.ci --out {shown_path} --workers {workers}",
        "equivalent_bench_run": f"bench run --init {CI_RUN['init']} --limit {CI_RUN['limit']} --iterations "
        f"{CI_RUN['iterations']} --shard-size {CI_RUN['shard_size']} --seed {CI_RUN['seed']} "
        f"--abstraction {config.abstraction} --refine-preset {config.refine_preset}",
        "abstraction": config.abstraction,
        "abstraction_is_method": config.abstraction in METHOD_ABSTRACTIONS,
        "dataset": "embedded synthetic default (bench.synth.ensure_default_dataset), first 12 keyframes",
        "dataset_name": Path(config.data_root).name,
        "keyframes_sha256": merged.info["inputs"]["keyframes_sha256"],
        "config": {k: v for k, v in config.to_dict().items() if k != "data_root"},
        "tolerance_auc": TOLERANCE_AUC,
        "min_gain": RGB_MIN_GAIN,
        "scores": scores(merged),
        "instances": int(len(merged.instances)),
        "rgbd_posecnn": {
            "what": "RGB-D method (preset rgbd: learned abstraction + depth) on the PoseCNN-like init of the same "
            "12 frames; the test requires refined within tolerance_auc of these and refined - init >= "
            "min_gain on MEAN and ALL",
            "equivalent_bench_run": f"bench run --init {RGBD_RUN['init']} --limit {RGBD_RUN['limit']} --refine-preset "
            f"{RGBD_RUN['refine_preset']} --shard-size {RGBD_RUN['shard_size']}",
            "config": {k: v for k, v in rgbd_config.to_dict().items() if k != "data_root"},
            "min_gain": RGBD_MIN_GAIN,
            "scores": scores(rgbd_merged),
            "seconds": round(rgbd_seconds, 1),
        },
        "texture_posecnn": {
            "what": "the texture abstraction (the default on real frames) on the PoseCNN-like init of the same 12 "
            "frames; the test requires refined within tolerance_auc of these and refined - init >= min_gain on "
            "MEAN and ALL",
            "equivalent_bench_run": f"bench run --init {TEXTURE_RUN['init']} --limit {TEXTURE_RUN['limit']} "
            f"--abstraction {TEXTURE_ABSTRACTION} --shard-size {TEXTURE_RUN['shard_size']}",
            "config": {k: v for k, v in texture[0].to_dict().items() if k != "data_root"},
            "min_gain": TEXTURE_MIN_GAIN,
            "scores": scores(texture[1]),
            "seconds": round(texture[2], 1),
        },
        "produced": {
            "commit": git_commit(),
            "date_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "machine": f"{socket.gethostname()} ({platform.machine()}, {os.cpu_count()} cores)",
            "seconds": round(seconds, 1),
            "workers": workers,
            "versions": versions(),
        },
    }
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Path(path).write_text(json.dumps(baseline, indent=2, sort_keys=False) + "\n")
    return baseline


def main(argv: list[str] | None = None) -> int:
    from bench.logs import show_on_std_streams

    show_on_std_streams()  # a command line: the library's records on stdout / stderr, as `bench` shows them
    p = argparse.ArgumentParser(prog="python -m bench.runner.ci", description=__doc__.splitlines()[0])
    p.add_argument("--out", default=str(BASELINE))
    p.add_argument("--workers", type=int, default=2)
    args = p.parse_args(argv)
    b = regenerate(args.out, args.workers)
    log.info(json.dumps(b["scores"], indent=2))
    log.info(f"wrote {args.out} ({b['abstraction']} abstraction, {b['produced']['seconds']} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
