"""Rendering passes at 640x480 with five real YCB-Video meshes (16k faces each), timed in one run.

Passes: pyrender lit colour + depth (the colour pass of ``render_rgb``; with pyrender's 4x MSAA and without),
pyrender SEG (instance colours), the
moderngl float G-buffer (inst + depth + xyz, and with D = 3 / 16 features) and the whole ``render_rgb``.
Prints the median wall time per pass over ``--reps`` rounds (passes interleaved within each round, after
warm-up), each pass's ratio to the G-buffer, and the machine load (timings on a shared machine drift). Run:
``python benchmarks/bm_render.py [--reps 20]``.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from bench.paths import shared_dir

REPO = Path(__file__).resolve().parents[1]
SHARED = shared_dir()
MODELS = ["002_master_chef_can", "003_cracker_box", "006_mustard_bottle", "011_banana", "035_power_drill"]
W, H = 640, 480
K = np.array([[1066.778, 0.0, 312.9869], [0.0, 1067.487, 241.3109], [0.0, 0.0, 1.0]])


def scene_poses() -> np.ndarray:
    from refiner.geometry import axis_angle_to_rot, make_T

    trans = [(-0.12, 0.04, 0.85), (0.06, -0.05, 0.95), (-0.02, 0.06, 0.75), (0.10, 0.07, 0.80), (0.15, -0.06, 1.0)]
    axes = [(1, 0, 0), (0, 1, 0), (0, 0, 1), (1, 1, 0), (0, 1, 1)]
    return np.stack(
        [
            make_T(axis_angle_to_rot(np.asarray(a, float) / np.linalg.norm(a), 0.5 + 0.4 * i), np.asarray(t))
            for i, (a, t) in enumerate(zip(axes, trans))
        ]
    )


def time_passes_ms(passes: dict, reps: int, warmup: int = 2) -> dict[str, float]:
    """Median ms per pass; passes are interleaved round by round so load drift affects all alike."""
    for fn in passes.values():
        for _ in range(warmup):
            fn()
    samples: dict[str, list[float]] = {name: [] for name in passes}
    for _ in range(reps):
        for name, fn in passes.items():
            t0 = time.perf_counter()
            fn()
            samples[name].append(1e3 * (time.perf_counter() - t0))
    return {name: statistics.median(s) for name, s in samples.items()}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reps", type=int, default=20)
    parser.add_argument("--models-dir", type=Path, default=SHARED / "ycbv" / "models")
    args = parser.parse_args(argv)
    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(1)

    from refiner.gbuffer import GBufferRenderer
    from refiner.gl import import_pyrender, moderngl_context
    from refiner.mesh import load_mesh
    from refiner.render import LightSpec, _scene, render_rgb

    meshes = [load_mesh(args.models_dir / name / "textured.obj") for name in MODELS]
    T = scene_poses()
    faces = sum(len(m.faces) for m in meshes)
    pyrender = import_pyrender()
    scene = _scene((W, H))
    light, ambient, flat = LightSpec(), (0.3, 0.3, 0.3), (170, 170, 170)

    def pyrender_lit():
        scene.render(meshes, T, K, light, ambient, flat)

    scene_no_msaa = _scene((W, H), antialias=False)

    def pyrender_lit_no_msaa():
        scene_no_msaa.render(meshes, T, K, light, ambient, flat)

    scene.render(meshes, T, K, light, ambient, flat)  # place the nodes once
    seg_map = {scene._meshes[id(m)][2]: np.array([i + 1, 0, 0], np.uint8) for i, m in enumerate(meshes)}

    def pyrender_seg():
        scene.renderer.render(scene.scene, flags=pyrender.RenderFlags.SEG, seg_node_map=seg_map)

    def pyrender_depth():
        scene.renderer.render(scene.scene, flags=pyrender.RenderFlags.DEPTH_ONLY)

    gbuf = GBufferRenderer(W, H)
    feat3 = [m.with_features(m.vertices.copy()) for m in meshes]
    feat16 = [m.with_features(np.tile(m.vertices, (1, 6))[:, :16]) for m in meshes]
    gl_renderer = moderngl_context().info.get("GL_RENDERER", "?")
    passes = {
        "pyrender lit colour+depth": pyrender_lit,
        "pyrender lit colour+depth, MSAA off": pyrender_lit_no_msaa,
        "pyrender SEG": pyrender_seg,
        "pyrender depth only": pyrender_depth,
        "G-buffer inst+depth+xyz (D=0)": lambda: gbuf.render(meshes, T, K),
        "G-buffer + features D=3": lambda: gbuf.render(feat3, T, K),
        "G-buffer + features D=16": lambda: gbuf.render(feat16, T, K),
        "render_rgb (pyrender colour + G-buffer inst/depth)": lambda: render_rgb(meshes, T, K, W, H),
    }
    print(f"bm_render: {W}x{H}, {len(meshes)} YCB meshes ({faces} faces), median of {args.reps} interleaved rounds")
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(
        f"GL renderer: {gl_renderer}; CPUs: {os.cpu_count()}; load average {load:.1f}; "
        f"python {platform.python_version()}"
    )
    results = time_passes_ms(passes, args.reps)
    base = results["G-buffer inst+depth+xyz (D=0)"]
    for name, ms in results.items():
        print(f"  {name:<52s} {ms:8.1f} ms   x{ms / base:5.2f} of G-buffer")
    seg, gb, full = results["pyrender SEG"], base, results["render_rgb (pyrender colour + G-buffer inst/depth)"]
    print(
        f"inst/depth source for render_rgb: G-buffer {gb:.1f} ms (inst + pixel-centre depth, the refiner's own "
        f"maps) vs pyrender SEG {seg:.1f} ms (inst only; depth would stay pyrender's MSAA-sample depth): "
        f"SEG/G-buffer = {seg / gb:.2f}, difference = {100 * (gb - seg) / full:+.1f}% of render_rgb"
    )
    print("float G-buffer (xyz, features): moderngl only; pyrender has no float targets (8-bit colour, 1/255 steps)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
