"""Benchmark: ms per LightDR refinement iteration (forward + backward) at 640×480 with 5 YCB objects.

Scene: YCB-Video keyframe 0048/000001 (5 objects) from ``../shared/ycbv``, oracle observation (GT render of
the feature-annotated meshes), initial poses perturbed by 5° / 1 cm. One iteration = G-buffer render +
loss + occlusion test + dilation + pose gradient + AdaGrad update (``refine_scene``), broken down into
render / gradient / update. Torch threads are set explicitly (1 and 2); on CUDA (when available) the
maths runs on the GPU (render stays OpenGL), synchronised before every timestamp, warm-up excluded. Targets:
60 ms per iteration on the CPU; 10 ms on CUDA. The GL renderer string is printed first: on a
GPU machine it must name the GPU, else the render figures are Mesa llvmpipe (CPU) figures.

The depth term (``RefineConfig.depth_weight``, :mod:`refiner.depth`; observed depth = the GT render's depth)
against the same setting without it, in the same run, 1 thread: presets ``paper`` and ``rgbd`` (with its
depth weight set to 0 as the reference); the ratio of process CPU ms per iteration is the figure to quote.

Also the coarse-to-fine schedules (2, 1) and (4, 2, 1) (``RefineConfig.coarse_to_fine``; off by default
because they converge less often) against full resolution in the same run, 1 thread.

    python benchmarks/bm_lightdr.py [--iterations 20] [--repeats 3]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

import numpy as np  # noqa: E402
import torch  # noqa: E402

from bench.datasets.ycbv import YCBVideo  # noqa: E402
from bench.paths import shared_dir  # noqa: E402
from refiner.gbuffer import GBufferRenderer  # noqa: E402
from refiner.geometry import axis_angle_to_rot  # noqa: E402
from refiner.lightdr import gbuffer_pixels, pose_gradient_from_pixels  # noqa: E402
from refiner.mesh import load_mesh  # noqa: E402
from refiner.oracle import OracleAbstraction, with_oracle_features  # noqa: E402
from refiner.refine import REFINE_PRESETS, RefineConfig, refine_scene  # noqa: E402

SHARED = shared_dir()
TARGET_MS = 60.0
CUDA_TARGET_MS = 10.0


def scene(key: str = "0048/000001"):
    ds = YCBVideo(SHARED / "ycbv")
    frame = ds.frame(key)
    T_gt = np.stack([o.T_cam_obj for o in frame.objects])
    meshes = with_oracle_features([load_mesh(ds.mesh_path(o.class_id)) for o in frame.objects])
    rng = np.random.default_rng(0)
    T0 = T_gt.copy()
    for i in range(len(T0)):
        T0[i, :3, :3] = axis_angle_to_rot(rng.normal(size=3), np.deg2rad(5.0)) @ T0[i, :3, :3]
        d = rng.normal(size=3)
        T0[i, :3, 3] += 0.01 * d / np.linalg.norm(d)
    return meshes, T_gt, T0, frame.K


def time_refine(
    renderer,
    meshes,
    T0,
    K,
    A_obs,
    iterations: int,
    repeats: int,
    coarse_to_fine: tuple[int, ...] = (),
    preset: str = "paper",
    depth_obs=None,
    **overrides,
) -> dict[str, float]:
    """Median over ``repeats`` of the per-iteration ms: wall (total, render, gradient, update) and the
    process CPU time (``cpu``; robust to other processes on a shared machine, sums all threads).
    ``RefineConfig.preset(preset)`` apart from ``iterations``, ``coarse_to_fine`` and ``overrides``."""
    cfg = RefineConfig.preset(preset, iterations=iterations, coarse_to_fine=coarse_to_fine, **overrides)
    warm = RefineConfig.preset(preset, iterations=len(coarse_to_fine) or 2, coarse_to_fine=coarse_to_fine, **overrides)
    refine_scene(renderer, meshes, T0, K, A_obs, warm, depth_obs=depth_obs)  # warm-up
    runs = []
    for _ in range(repeats):
        cpu0 = time.process_time()
        res = refine_scene(renderer, meshes, T0, K, A_obs, cfg, depth_obs=depth_obs)
        per = {k: 1000 * v / iterations for k, v in res.timings.items()}
        per["total"] = 1000 * res.seconds / iterations
        per["cpu"] = 1000 * (time.process_time() - cpu0) / iterations  # all threads of this process, GL included
        runs.append(per)
    return {k: statistics.median(r[k] for r in runs) for k in runs[0]}


def time_gradient_parts(renderer, meshes, T0, K, A_obs, repeats: int = 20) -> dict[str, float]:
    """Median ms of the backward parts on one G-buffer: occlusion test + dilation, pose gradient."""
    device = A_obs.device
    g = renderer.render(meshes, T0, K)
    feat = torch.as_tensor(g.feat, device=device).permute(2, 0, 1)
    H, W = g.inst.shape
    A_flat = A_obs.permute(1, 2, 0).reshape(H * W, -1)
    F_flat = feat.permute(1, 2, 0).reshape(H * W, -1)
    sync = torch.cuda.synchronize if device.type == "cuda" else (lambda: None)
    t_px, t_grad = [], []
    for i in range(repeats + 2):
        sync()
        t0 = time.perf_counter()
        px = gbuffer_pixels(g, device)
        sync()
        t1 = time.perf_counter()
        dl = 2.0 * (F_flat.index_select(0, px.pix) - A_flat.index_select(0, px.pix))
        pose_gradient_from_pixels(px, feat, dl, T0, K).cpu()
        t2 = time.perf_counter()
        if i >= 2:
            t_px.append(1000 * (t1 - t0))
            t_grad.append(1000 * (t2 - t1))
    return {
        "pixels": int(px.pix.numel()),
        "ring": int(px.ring.sum()),
        "occlusion+dilation": statistics.median(t_px),
        "chain rule": statistics.median(t_grad),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--iterations", type=int, default=20)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    meshes, T_gt, T0, K = scene()
    renderer = GBufferRenderer(640, 480)
    from refiner.gl import moderngl_context

    gl_info = moderngl_context().info
    print(f"GL renderer (moderngl EGL): {gl_info['GL_RENDERER']} ({gl_info['GL_VENDOR']})")
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs (wall figures inflate under load)")
    print(f"640x480, {len(meshes)} YCB objects, {args.iterations} iterations x {args.repeats} repeats (median)")
    devices = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])
    for dev in devices:
        A_obs = OracleAbstraction(renderer, meshes, dev).observe(T_gt, K)
        target = CUDA_TARGET_MS if dev == "cuda" else TARGET_MS
        if dev == "cuda":
            torch.cuda.reset_peak_memory_stats()
        for threads in (1, 2):
            torch.set_num_threads(threads)
            it = time_refine(renderer, meshes, T0, K, A_obs, args.iterations, args.repeats)
            parts = time_gradient_parts(renderer, meshes, T0, K, A_obs)
            print(
                f"[{dev}, torch threads {threads}] ms/iteration: total {it['total']:.1f}  "
                f"render {it['render']:.1f}  gradient {it['gradient']:.1f}  update {it['update']:.1f}  "
                f"(process CPU {it['cpu']:.1f}) "
                f"-> {it['total'] / target:.2f} x the {target:.0f} ms target"
            )
            print(
                f"    backward parts: occlusion+dilation {parts['occlusion+dilation']:.1f} ms, "
                f"chain rule + sum {parts['chain rule']:.1f} ms over {parts['pixels']} pixels "
                f"({parts['ring']} ring)"
            )
            if dev == "cuda":
                print(
                    f"    maths on {A_obs.device} ({torch.cuda.get_device_name(A_obs.device)}): peak CUDA memory "
                    f"{torch.cuda.max_memory_allocated() / 2**20:.0f} MiB"
                )
                break  # thread count does not matter for the GPU maths
    torch.set_num_threads(1)
    A_obs = OracleAbstraction(renderer, meshes, "cpu").observe(T_gt, K)
    full = time_refine(renderer, meshes, T0, K, A_obs, args.iterations, args.repeats)
    depth_obs = renderer.render(meshes, T_gt, K).depth
    for preset, weight in (("paper", REFINE_PRESETS["rgbd"]["depth_weight"]), ("rgbd", None)):
        base = time_refine(
            renderer,
            meshes,
            T0,
            K,
            A_obs,
            args.iterations,
            args.repeats,
            preset=preset,
            **({"depth_weight": 0.0} if weight is None else {}),
        )
        extra = {} if weight is None else {"depth_weight": weight}
        it = time_refine(
            renderer, meshes, T0, K, A_obs, args.iterations, args.repeats, preset=preset, depth_obs=depth_obs, **extra
        )
        print(
            f"[cpu, torch threads 1, preset {preset}] depth term on / off: process CPU ms/iteration "
            f"{it['cpu']:.1f} / {base['cpu']:.1f} = {it['cpu'] / base['cpu']:.2f} x (wall total {it['total']:.1f} "
            f"/ {base['total']:.1f}, gradient {it['gradient']:.1f} / {base['gradient']:.1f})"
        )
    for c2f in ((2, 1), (4, 2, 1)):
        it = time_refine(renderer, meshes, T0, K, A_obs, args.iterations, args.repeats, c2f)
        print(
            f"[cpu, torch threads 1, coarse_to_fine={c2f}] ms/iteration (mean over the schedule): total "
            f"{it['total']:.1f}  render {it['render']:.1f}  gradient {it['gradient']:.1f}  "
            f"-> {full['total'] / it['total']:.2f} x faster than full resolution ({full['total']:.1f} ms, same run)"
        )


if __name__ == "__main__":
    main()
