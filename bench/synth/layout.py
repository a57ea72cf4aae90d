"""Scene sampling: objects resting on a table plane without interpenetration, and cameras looking at them.

Frames: the table frame has its origin on the table top, z up (the table plane is z = 0). A layout holds
``T_table_obj`` per object; a camera pose is ``T_cam_table`` (OpenCV camera: x right, y down, z forward).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from refiner.geometry import invert_T, make_T

FOOTPRINT_CELL_M = 0.002
"""Resolution of the 2-D occupancy grid used to reject overlapping footprints (metres per cell)."""
FOOTPRINT_MARGIN_M = 0.004
"""Minimum gap kept between the footprints of two objects (metres)."""
STABLE_POSE_GRID_M = 0.004
"""Vertices are snapped to this grid before the (costly) stable-pose search; the result is then placed exactly."""


UPRIGHT_TOLERANCE_DEG = 15.0
"""A resting pose is "upright" when the model's +z axis (YCB-Video models: the object's natural up) is within
this angle of the table normal."""
P_UPRIGHT = 0.5
"""Probability that an object with an upright resting pose is placed upright (people stand bottles up)."""


@dataclass(frozen=True)
class StablePoses:
    """Resting poses of one model on the plane z = 0: ``transforms`` (S, 4, 4) table<-model, ``probs`` (S,);
    ``upright`` indexes the most probable upright pose in ``transforms`` (-1 if the model has none)."""

    transforms: np.ndarray
    probs: np.ndarray
    hull_vertices: np.ndarray  # (H, 3) float64 convex-hull vertices, model frame, metres
    upright: int = -1


def stable_poses(vertices: np.ndarray, max_poses: int = 8) -> StablePoses:
    """Stable resting poses of the convex hull of ``vertices`` (V, 3) metres (trimesh quasi-static estimate on
    the hull of the vertices snapped to a ``STABLE_POSE_GRID_M`` grid, 10-30x faster than on the full hull).

    Each transform puts the hull's lowest point exactly on z = 0. Poses of negligible probability are dropped and
    the rest re-weighted by their squared probability (objects on a table mostly stand the natural way up).
    """
    import trimesh  # here, not at the top: `bench run` imports this package (the default dataset) but never
    #                  samples a scene, and trimesh with scipy.spatial costs about 0.8 s of every command's start

    vertices = np.asarray(vertices, np.float64)
    hull = trimesh.Trimesh(vertices=vertices).convex_hull
    coarse = np.unique(np.round(vertices / STABLE_POSE_GRID_M), axis=0) * STABLE_POSE_GRID_M
    transforms, probs = trimesh.poses.compute_stable_poses(trimesh.Trimesh(vertices=coarse).convex_hull, n_samples=1)
    order = np.argsort(-probs)
    transforms, probs = transforms[order], probs[order]
    upright_all = np.flatnonzero(transforms[:, 2, 2] > np.cos(np.deg2rad(UPRIGHT_TOLERANCE_DEG)))
    keep = np.zeros(len(probs), bool)
    keep[:max_poses] = probs[:max_poses] >= 0.02 * probs[0]
    if len(upright_all):
        keep[upright_all[0]] = True
    upright = int(np.cumsum(keep)[upright_all[0]] - 1) if len(upright_all) else -1
    probs = np.maximum(probs[keep], 1e-3) ** 2  # favour the likely resting poses (boxes on a large face)
    transforms, probs = transforms[keep], probs / probs.sum()
    hv = np.asarray(hull.vertices, np.float64)
    fixed = []
    for T in transforms:
        z = (hv @ T[:3, :3].T + T[:3, 3])[:, 2]
        T = T.copy()
        T[2, 3] -= z.min()
        fixed.append(T)
    return StablePoses(np.stack(fixed), probs, hv, upright)


@lru_cache(maxsize=64)
def _cached_stable(key: str, vertices_bytes: bytes) -> StablePoses:
    return stable_poses(np.frombuffer(vertices_bytes, np.float64).reshape(-1, 3))


def cached_stable_poses(name: str, vertices: np.ndarray) -> StablePoses:
    """:func:`stable_poses`, cached per class name (and vertex content) for the process lifetime."""
    return _cached_stable(name, np.ascontiguousarray(vertices, np.float64).tobytes())


@dataclass(frozen=True)
class Layout:
    """One object arrangement: ``class_ids`` (N,) 1-based and ``T_table_obj`` (N, 4, 4) metres."""

    class_ids: np.ndarray
    T_table_obj: np.ndarray


def _footprint_mask(hull_xy: np.ndarray, extent_m: float) -> np.ndarray:
    """Rasterise the convex footprint (P, 2) metres, dilated by the margin, on the occupancy grid."""
    n = int(np.ceil(2 * extent_m / FOOTPRINT_CELL_M))
    px = (hull_xy + extent_m) / FOOTPRINT_CELL_M
    poly = cv2.convexHull(np.round(px * 16).astype(np.int32))
    mask = np.zeros((n, n), np.uint8)
    cv2.fillConvexPoly(mask, poly, 1, lineType=cv2.LINE_8, shift=4)
    r = int(np.ceil(FOOTPRINT_MARGIN_M / FOOTPRINT_CELL_M))
    return cv2.dilate(mask, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1)))


def yaw_T(yaw_rad: float, x: float, y: float) -> np.ndarray:
    """Table-frame transform (4, 4): rotation ``yaw_rad`` about z, then translation (x, y, 0) metres."""
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    return make_T(np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]]), np.array([x, y, 0.0]))


def draw_classes(
    rng: np.random.Generator, count_range: tuple[int, int], n_classes: int, include_class: int | None = None
) -> np.ndarray:
    """A scene's candidate class ids: a count uniform in ``count_range`` (inclusive), that many distinct ids of
    ``1..n_classes``; ``include_class`` replaces the first unless already drawn (the draws stay the same, so
    ``None`` gives the same scene as without it)."""
    n_obj = int(rng.integers(count_range[0], count_range[1] + 1))
    candidates = rng.choice(np.arange(1, n_classes + 1), size=n_obj, replace=False)
    if include_class is not None and include_class not in candidates:
        candidates[0] = include_class
    return candidates


def sample_layout(
    rng: np.random.Generator,
    stable: dict[int, StablePoses],
    n_objects: int,
    radius_m: float = 0.22,
    max_tries: int = 200,
) -> Layout:
    """Place up to ``n_objects`` distinct classes from ``stable`` (class_id -> poses) on the table.

    Each object takes a stable pose (its upright one with probability ``P_UPRIGHT`` if it has one, else drawn
    by probability), a uniform yaw and a uniform position in a disc of
    ``radius_m``; a placement whose footprint (plus margin) overlaps an earlier one is re-drawn, so objects
    never interpenetrate. Classes that find no free spot in ``max_tries`` are dropped (at least one remains).
    """
    candidates = np.array(sorted(stable))
    chosen = rng.choice(candidates, size=min(n_objects, len(candidates)), replace=False)
    extent = radius_m + 0.2
    occupied = None
    ids, poses = [], []
    for cid in chosen:
        sp = stable[int(cid)]
        for _ in range(max_tries):
            k = rng.choice(len(sp.probs), p=sp.probs)
            if sp.upright >= 0 and rng.random() < P_UPRIGHT:
                k = sp.upright
            T_rest = sp.transforms[k]
            r, phi = radius_m * np.sqrt(rng.random()), rng.uniform(0, 2 * np.pi)
            T = yaw_T(rng.uniform(0, 2 * np.pi), r * np.cos(phi), r * np.sin(phi)) @ T_rest
            xy = (sp.hull_vertices @ T[:3, :3].T + T[:3, 3])[:, :2]
            mask = _footprint_mask(xy, extent)
            if occupied is None or not np.any(occupied & mask):
                occupied = mask if occupied is None else occupied | mask
                ids.append(int(cid))
                poses.append(T)
                break
    return Layout(np.array(ids, np.int64), np.stack(poses))


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray = np.array([0.0, 0.0, 1.0])) -> np.ndarray:
    """Camera pose ``T_cam_table`` (4, 4) of an OpenCV camera at ``eye`` looking at ``target`` (table frame)."""
    z = target - eye
    z = z / np.linalg.norm(z)
    x = np.cross(-up, z)
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    return invert_T(make_T(np.stack([x, y, z], axis=1), eye))


def sample_camera_path(
    rng: np.random.Generator,
    n_frames: int,
    target: np.ndarray,
    distance_m: tuple[float, float] = (0.6, 1.1),
    elevation_deg: tuple[float, float] = (30.0, 75.0),
) -> np.ndarray:
    """``n_frames`` camera poses ``T_cam_table`` (M, 4, 4) along a video-like arc around ``target``.

    Azimuth sweeps a random arc (60-200 degrees); distance and elevation drift smoothly within the ranges;
    the look-at point jitters by a few centimetres and the camera rolls by a few degrees.
    """
    az0 = rng.uniform(0, 2 * np.pi)
    sweep = np.deg2rad(rng.uniform(60, 200)) * rng.choice([-1, 1])
    s = np.linspace(0, 1, n_frames) if n_frames > 1 else np.zeros(1)
    d0, d1 = rng.uniform(*distance_m, size=2)
    e0, e1 = np.deg2rad(rng.uniform(*elevation_deg, size=2))
    out = []
    for k, u in enumerate(s):
        az = az0 + sweep * u + rng.normal(0, 0.03)
        el = e0 + (e1 - e0) * u
        d = d0 + (d1 - d0) * u
        eye = target + d * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        aim = target + rng.normal(0, 0.03, size=3) * np.array([1, 1, 0.3])
        roll = np.deg2rad(rng.normal(0, 4))
        c, sn = np.cos(roll), np.sin(roll)
        T_roll = make_T(np.array([[c, -sn, 0], [sn, c, 0], [0, 0, 1.0]]), np.zeros(3))
        out.append(T_roll @ look_at(eye, aim))
    return np.stack(out)


CAMERA_PATH_TRIES = 20
"""Camera paths :func:`visible_camera_path` draws before it keeps the last one drawn."""


def visible_camera_path(rng, n_frames, target, T_table_obj, K, width, height, **path_ranges):
    """A camera path along which every object origin projects inside the image with a 20 px border
    (``path_ranges``: distance / elevation ranges of :func:`sample_camera_path`); after
    :data:`CAMERA_PATH_TRIES` draws, the last one."""
    origins = np.concatenate([T_table_obj[:, :3, 3], np.ones((len(T_table_obj), 1))], axis=1)
    for _ in range(CAMERA_PATH_TRIES):
        path = sample_camera_path(rng, n_frames, target, **path_ranges)
        cam = np.einsum("mij,nj->mni", path, origins)[..., :3]
        uv = cam[..., :2] / cam[..., 2:] * K[[0, 1], [0, 1]] + K[:2, 2]
        if (
            (uv[..., 0] > 20).all()
            and (uv[..., 0] < width - 20).all()
            and (uv[..., 1] > 20).all()
            and (uv[..., 1] < height - 20).all()
        ):
            return path
    return path
