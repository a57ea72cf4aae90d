"""Frames per second of ``bench synth`` at 640x480 on one thread.

Runs the same dataset (2 scenes x 8 frames, seed 0) twice in one process: the cold run includes the GL
context, mesh loading, texture generation and stable-pose search; the warm run reuses the process caches
and measures the steady per-frame cost (render + noise + PNG/MAT encoding + init files).

    python benchmarks/bm_synth.py [--scenes 2 --frames-per-scene 8 --width 640 --height 480]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

import torch  # noqa: E402

torch.set_num_threads(1)
import cv2  # noqa: E402

cv2.setNumThreads(1)

from bench.synth import generate  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=2)
    ap.add_argument("--frames-per-scene", type=int, default=8)
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=480)
    a = ap.parse_args()
    n = a.scenes * a.frames_per_scene
    with tempfile.TemporaryDirectory() as tmp:
        times = []
        for run in ("cold", "warm"):
            t0 = time.perf_counter()
            generate(
                Path(tmp) / run,
                scenes=a.scenes,
                frames_per_scene=a.frames_per_scene,
                seed=0,
                width=a.width,
                height=a.height,
                progress=False,
            )
            times.append(time.perf_counter() - t0)
        size = sum(p.stat().st_size for p in (Path(tmp) / "warm").rglob("*") if p.is_file())
    cold, warm = times
    print(f"bench synth {a.width}x{a.height}, {a.scenes} scenes x {a.frames_per_scene} frames, 1 thread")
    print(f"cold run: {cold:7.2f} s  {n / cold:6.2f} frames/s  (GL init, meshes, textures, stable poses)")
    print(f"warm run: {warm:7.2f} s  {n / warm:6.2f} frames/s  ({1000 * warm / n:.0f} ms/frame)")
    print(f"cold/warm time ratio: {cold / warm:.2f}; dataset size {size / 1e6:.1f} MB ({size / n / 1e3:.0f} kB/frame)")


if __name__ == "__main__":
    main()
