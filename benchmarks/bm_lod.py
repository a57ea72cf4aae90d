"""Level of detail (``refiner.lod``): what decimating the YCB-Video meshes costs in surface and saves in render time.

For every model of ``../shared/ycbv/models`` and each face budget (``--faces``, default 1024 and 2048; the
refinement's default ``RefineConfig.lod_faces`` is 2048): the decimation's wall time and the distance between the
decimated and the original surface, both ways (a random sample of one surface against a dense sample of the other,
``--points`` each; the dense sample's own spacing, about 0.2-0.4 mm, is part of the figure, so it is an upper bound).

Then the float G-buffer render (``refiner.gbuffer.GBufferRenderer``, D = 3 features, llvmpipe on this process's
threads; ``LP_NUM_THREADS=1`` for one) of ``benchmarks/bm_lightdr.py``'s scene (YCB-Video keyframe 0048/000001,
5 objects) with the full and the decimated meshes at 640×480, 320×240 and 160×120, median ms over ``--reps``
interleaved rounds: llvmpipe pays per triangle, so at the coarse levels of the coarse-to-fine schedule the full
meshes cost more than half as much as at full resolution (figures: docs/benchmarks.md).

    LP_NUM_THREADS=1 python benchmarks/bm_lod.py [--faces 1024 2048] [--points 200000] [--reps 20]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from pathlib import Path

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

import numpy as np  # noqa: E402

from bench.paths import shared_dir  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
SHARED = shared_dir()


def surface_deviation_mm(a, b, points: int, seed: int = 0) -> tuple[float, float]:
    """(p99, max) in mm of the distance from a random sample of mesh ``a``'s surface to a dense sample of ``b``'s."""
    import trimesh
    from pykdtree.kdtree import KDTree

    ta = trimesh.Trimesh(a.vertices, a.faces, process=False)
    tb = trimesh.Trimesh(b.vertices, b.faces, process=False)
    dense = trimesh.sample.sample_surface(tb, points, seed=seed)[0]
    probe = trimesh.sample.sample_surface(ta, 5000, seed=seed + 1)[0]
    d, _ = KDTree(np.asarray(dense, dtype=np.float64)).query(np.asarray(probe, dtype=np.float64))
    return 1000 * float(np.percentile(d, 99)), 1000 * float(d.max())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--faces", type=int, nargs="+", default=[1024, 2048])
    ap.add_argument("--points", type=int, default=200000, help="dense sample per surface (default 200000)")
    ap.add_argument("--reps", type=int, default=20)
    args = ap.parse_args()

    from refiner.lod import decimated
    from refiner.mesh import load_mesh

    print(
        f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs; LP_NUM_THREADS="
        f"{os.environ.get('LP_NUM_THREADS')}"
    )
    print("surface distance (mm, p99 / max), decimated -> original and original -> decimated; decimation ms")
    worst = {F: 0.0 for F in args.faces}
    for path in sorted((SHARED / "ycbv" / "models").glob("*/textured.obj")):
        mesh = load_mesh(path)
        cells = []
        for F in args.faces:
            t0 = time.perf_counter()
            low = decimated(mesh, F)
            ms = 1000 * (time.perf_counter() - t0)
            p_do, m_do = surface_deviation_mm(low, mesh, args.points)
            p_od, m_od = surface_deviation_mm(mesh, low, args.points)
            worst[F] = max(worst[F], p_do, p_od)
            cells.append(f"{F}: {len(low.faces)} faces {p_do:.2f} / {m_do:.2f} | {p_od:.2f} / {m_od:.2f} ({ms:.0f} ms)")
        print(f"  {mesh.name:22s} {len(mesh.faces)} faces  " + "   ".join(cells), flush=True)
    print("  worst p99 over the models: " + ", ".join(f"{F} faces {worst[F]:.2f} mm" for F in args.faces))

    from bm_lightdr import scene

    from refiner.gbuffer import GBufferRenderer
    from refiner.geometry import scale_intrinsics

    meshes, _, T0, K = scene()
    sets = {"full": meshes, **{f"{F} faces": [decimated(m, F) for m in meshes] for F in args.faces}}
    for scale in (1, 2, 4):
        r = GBufferRenderer(640 // scale, 480 // scale)
        Ks = scale_intrinsics(K, 1.0 / scale)
        for ms in sets.values():
            r.render(ms, T0, Ks)  # warm-up: uploads, shaders
        times = {k: [] for k in sets}
        for rep in range(args.reps):
            order = list(sets.items())
            order = order[rep % len(order) :] + order[: rep % len(order)]
            for k, ms in order:
                t0 = time.perf_counter()
                r.render(ms, T0, Ks)
                times[k].append(1000 * (time.perf_counter() - t0))
        med = {k: statistics.median(v) for k, v in times.items()}
        print(
            f"G-buffer {640 // scale}x{480 // scale}, 5 objects: "
            + ", ".join(f"{k} {v:.1f} ms ({med['full'] / v:.2f}x)" for k, v in med.items())
        )


if __name__ == "__main__":
    main()
