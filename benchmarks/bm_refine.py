"""Benchmark: refinement ms per frame at 640×480, the full-frame path against today's default.

Frames: ``--frames`` keyframes spread over the embedded synthetic set ``synth-mini`` (``bench.synth``, 640×480,
generated on first use), PoseCNN-like init (``--init posecnn``), ``--abstraction oracle``, 50 iterations, one
process, torch and llvmpipe on one thread each (``--workers 1``). Per frame = what ``Pipeline.refine_frame``
does: the observation (the oracle render) plus ``refine_scene``; the refine part alone is printed too.

Variants, interleaved frame by frame in every round (each frame runs every variant, the order rotating):

- ``full``: today's code with ``RefineConfig(crop=False)`` and the full render detail
  (``refiner.presets.RENDER_DETAILS["full"]``), the full-frame path (every iteration renders, compares and
  differentiates the whole 640×480 image with the full meshes);
- ``detail``: the full render detail with the exact crop (``crop=True``: only each iteration's region of
  interest; the same poses as ``full``, bit for bit);
- ``default``: today's defaults (the crop, and render detail ``lod``: coarse-to-fine 1/4, 1/2, full resolution,
  meshes decimated to 2048 faces);
- ``cull`` (``--cull``): the default plus ``cull_back_faces=True`` (opt-in, not exact);
- earlier revisions (``--refs REV ...``; none by default): an export of each (``git archive``) in a subprocess
  started once per preset it has (an old revision may lack a preset: it is not asked for it) and asked frame by
  frame, in turn with the in-process variants; its pipeline's own ``refine_frame`` is timed (start-up and one
  warm-up frame excluded). The first one given is the baseline of the speed target; without any, the ``full``
  path on today's code stands in for it. CHANGELOG.md names the revision the published figures compare with.

For every variant: median ms per frame over the frames and rounds (process time is not used: the subprocess
and this process would not compare), the ratio to ``full`` and to each reference, and the refined ADD / ADD-S
AUC (VOCAP, 0.1 m, percent; misses count as failures) over the frames, with the initial poses' AUC.

    python benchmarks/bm_refine.py [--frames 12] [--rounds 2] [--presets paper robust] [--cull] [--refs REV ...]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
os.environ.setdefault("LP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
TARGET_RATIO = 2.5
"""The speed target: refinement >= 2.5x faster per frame than the baseline (the first ``--refs``); the refined AUC
may drop by <= 1 point."""

BASELINE_DRIVER = r"""
import json, os, sys, time
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
import numpy as np, torch
torch.set_num_threads(1)
import refiner.refine as rr
from bench.pipeline import Pipeline
from bench.runner.config import RunConfig
root, preset, positions = sys.argv[1], sys.argv[2], [int(p) for p in sys.argv[3].split(",")]
p = Pipeline(RunConfig(init="posecnn", data_root=root, abstraction="oracle", refine_preset=preset, iterations=50))
inner = rr.refine_scene
spent = []
def timed(*a, **k):
    res = inner(*a, **k)
    spent.append(res.seconds)
    return res
rr.refine_scene = timed
frames = {pos: p.dataset.frame(pos) for pos in positions}
estimates = {pos: p.init.estimates(f) for pos, f in frames.items()}
p.refine_frame(frames[positions[0]], estimates[positions[0]])   # warm-up: GL context, meshes, shaders
print("ready", flush=True)
for line in sys.stdin:   # one position per line, answered by one JSON line
    pos = int(line)
    spent.clear()
    t0 = time.perf_counter()
    res = p.refine_frame(frames[pos], estimates[pos])
    dt = time.perf_counter() - t0
    print(json.dumps({"position": pos, "seconds": dt, "refine_seconds": sum(spent),
                      "poses": {str(r.class_id): None if r.T_refined is None else np.asarray(r.T_refined).tolist()
                                for r in res}}), flush=True)
"""


def export_commit(commit: str, dest: Path) -> Path | None:
    """``git archive commit`` of this checkout into ``dest``; None when git or the commit is missing."""
    try:
        archive = subprocess.run(["git", "-C", str(REPO), "archive", commit], check=True, capture_output=True).stdout
        dest.mkdir(parents=True, exist_ok=True)
        subprocess.run(["tar", "-x", "-C", str(dest)], input=archive, check=True, capture_output=True)
        return dest
    except (OSError, subprocess.CalledProcessError):
        return None


def presets_of(repo: Path) -> set[str]:
    """The refinement presets an exported commit knows (``refiner.refine.REFINE_PRESETS``, asked in a subprocess)."""
    env = {**os.environ, "PYTHONPATH": str(repo)}
    out = subprocess.run(
        [sys.executable, "-c", "import refiner.refine as r; print(' '.join(r.REFINE_PRESETS))"],
        cwd=repo,
        env=env,
        check=True,
        capture_output=True,
        text=True,
    ).stdout
    return set(out.split())


class Reference:
    """An exported commit's pipeline in a subprocess, started once (imports, GL, one warm-up frame), then asked
    frame by frame, so that its frames interleave with the in-process variants'."""

    def __init__(self, repo: Path, root: Path, preset: str, positions: list[int]):
        env = {**os.environ, "PYTHONPATH": str(repo), "OMP_NUM_THREADS": "1"}  # LP_NUM_THREADS: this process's
        self.proc = subprocess.Popen(
            [sys.executable, "-c", BASELINE_DRIVER, str(root), preset, ",".join(map(str, positions))],
            cwd=repo,
            env=env,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )
        while self.proc.stdout.readline().strip() != "ready":
            if self.proc.poll() is not None:
                raise RuntimeError(f"the {repo.name} driver exited with status {self.proc.returncode}")

    def frame(self, position: int) -> dict:
        """``{"seconds", "refine_seconds", "poses": {class_id: (4, 4) or None}}`` of one frame."""
        self.proc.stdin.write(f"{position}\n")
        self.proc.stdin.flush()
        row = json.loads(self.proc.stdout.readline())
        return {
            "seconds": row["seconds"],
            "refine_seconds": row["refine_seconds"],
            "poses": {int(c): None if T is None else np.asarray(T) for c, T in row["poses"].items()},
        }

    def close(self) -> None:
        self.proc.stdin.close()
        self.proc.wait(timeout=60)


def time_frame(pipeline, frame, estimates, transform) -> dict:
    """One frame as ``Pipeline.refine_frame`` does it (observation + ``refine_scene``), the config changed by
    ``transform``; wall seconds of both parts, the refined poses by class id and the mean crop fraction."""
    from refiner.refine import refine_scene

    present = [o.class_id for o in frame.objects if estimates.get(o.class_id) is not None]
    t0 = time.perf_counter()
    args, kwargs = pipeline.refine_inputs(frame, present, estimates)
    args = (*args[:5], transform(args[5]))
    t1 = time.perf_counter()
    res = refine_scene(*args, **kwargs)
    t2 = time.perf_counter()
    return {
        "seconds": t2 - t0,
        "refine_seconds": t2 - t1,
        "crop_fraction": res.crop_fraction,
        "poses": {c: res.poses[i] for i, c in enumerate(present)},
    }


def aucs(dataset, frames, poses_by_position) -> tuple[float, float]:
    """(ADD, ADD-S) VOCAP AUC in percent of the poses ``{position: {class_id: (4, 4) or None}}`` over every GT
    object of ``frames`` (position, frame); a missing pose is a failure."""
    from bench.scoring import score_instances
    from metrics.auc import vocap_auc

    add, adds = [], []
    for pos, frame in frames:
        cids = [o.class_id for o in frame.objects]
        T = np.stack(
            [
                np.full((4, 4), np.nan)
                if poses_by_position[pos].get(c) is None
                else np.asarray(poses_by_position[pos][c], dtype=np.float64)
                for c in cids
            ]
        )
        errors = score_instances(dataset, cids, T, np.stack([o.T_cam_obj for o in frame.objects]))
        add += list(errors["add"])
        adds += list(errors["adds"])
    return 100 * vocap_auc(np.array(add)), 100 * vocap_auc(np.array(adds))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=12, help="keyframes spread over synth-mini (default 12)")
    ap.add_argument("--rounds", type=int, default=2, help="interleaved rounds (default 2)")
    ap.add_argument("--presets", nargs="+", default=["paper", "robust"])
    ap.add_argument("--cull", action="store_true", help="also time cull_back_faces=True (opt-in, not exact)")
    ap.add_argument(
        "--refs",
        nargs="*",
        default=[],
        help="earlier revisions to time in a subprocess (git archive into a temporary folder), or "
        "NAME=DIR for an export at hand; the first is the speed target's baseline",
    )
    ap.add_argument("--no-refs", action="store_true", help="skip the reference subprocesses")
    args = ap.parse_args()

    import torch

    from bench.pipeline import Pipeline
    from bench.runner.config import RunConfig
    from bench.synth import ensure_default_dataset
    from refiner.presets import RENDER_DETAILS

    torch.set_num_threads(1)
    root = ensure_default_dataset()
    tmp = tempfile.TemporaryDirectory(prefix="bm_refine_")
    refs: dict[str, Path] = {}
    for ref in [] if args.no_refs else args.refs:
        name, _, given = ref.partition("=")
        path = Path(given) if given else export_commit(name, Path(tmp.name) / name)
        if path is None:
            print(f"no export of {name} (git archive failed): skipped")
        else:
            refs[name] = path
    known = {r: presets_of(path) for r, path in refs.items()}
    baseline = next(iter(refs), None)
    if baseline is None:
        print("no baseline revision (--refs): the full-frame path on today's code stands in for it")
    print(
        f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs; data {root}; "
        f"torch threads 1, LP_NUM_THREADS={os.environ.get('LP_NUM_THREADS')}"
    )
    full_detail = RENDER_DETAILS["full"]
    variants = {
        "full": lambda c: dataclasses.replace(c, crop=False, **full_detail),
        "detail": lambda c: dataclasses.replace(c, **full_detail),
        "default": lambda c: c,
    }
    if args.cull:
        variants["cull"] = lambda c: dataclasses.replace(c, cull_back_faces=True)
    for preset in args.presets:
        pipeline = Pipeline(
            RunConfig(init="posecnn", data_root=str(root), abstraction="oracle", refine_preset=preset, iterations=50)
        )
        n = len(pipeline.dataset)
        positions = sorted({int(round(p)) for p in np.linspace(0, n - 1, min(args.frames, n))})
        frames = [(p, pipeline.dataset.frame(p)) for p in positions]
        estimates = {p: pipeline.init.estimates(f) for p, f in frames}
        frames = [(p, f) for p, f in frames if any(v is not None for v in estimates[p].values())]
        time_frame(pipeline, frames[0][1], estimates[frames[0][0]], lambda c: c)  # warm-up
        run_refs = {r: path for r, path in refs.items() if preset in known[r]}
        names = list(variants) + list(run_refs)
        secs = {v: [] for v in names}
        refine_secs = {v: [] for v in names}
        poses = {v: {} for v in names}
        crop = []
        drivers = {r: Reference(path, root, preset, [p for p, _ in frames]) for r, path in run_refs.items()}
        for rnd in range(args.rounds):
            for k, (p, f) in enumerate(frames):
                shift = (k + rnd) % len(names)  # every variant takes every place in the order in turn
                for v in names[shift:] + names[:shift]:
                    r = drivers[v].frame(p) if v in drivers else time_frame(pipeline, f, estimates[p], variants[v])
                    secs[v].append(r["seconds"])
                    refine_secs[v].append(r["refine_seconds"])
                    poses[v][p] = r["poses"]
                    if v == "default":
                        crop.append(r["crop_fraction"])
        for d in drivers.values():
            d.close()
        init_auc = aucs(pipeline.dataset, frames, {p: estimates[p] for p, _ in frames})
        med = {v: 1000 * statistics.median(secs[v]) for v in names}
        print(
            f"\n[preset {preset}] {len(frames)} frames x {args.rounds} rounds, 640x480, oracle, posecnn init, "
            f"50 iterations; default renders {100 * np.mean(crop):.0f} % of the image on average "
            f"(load average now {os.getloadavg()[0]:.1f})"
        )
        print(f"  init: ADD AUC {init_auc[0]:.2f}  ADD-S AUC {init_auc[1]:.2f}")
        for v in names:
            a = aucs(pipeline.dataset, frames, poses[v])
            ratios = ", ".join(f"{r} / this {med[r] / med[v]:.2f}x" for r in ["full", *run_refs])
            same = (
                " (poses = full's bit for bit)"
                if v in variants
                and v != "full"
                and all(np.array_equal(poses[v][p][c], poses["full"][p][c]) for p in poses[v] for c in poses[v][p])
                else ""
            )
            print(
                f"  {v:8s} {med[v]:7.0f} ms/frame (refine_scene {1000 * statistics.median(refine_secs[v]):6.0f} ms)"
                f"  {ratios}  refined ADD AUC {a[0]:.2f}  ADD-S AUC {a[1]:.2f}{same}"
            )
        goal = baseline if baseline in med else "full"
        best = min(variants, key=lambda v: med[v])
        print(
            f"  speed target: {goal} / default = {med[goal] / med['default']:.2f}x "
            f"(target >= {TARGET_RATIO}x; fastest variant {best}: {med[goal] / med[best]:.2f}x)"
        )
    tmp.cleanup()


if __name__ == "__main__":
    main()
