"""Contact sheet of a few frames (colour | label colours | depth) for a visual check of a synthetic dataset."""
from __future__ import annotations

import cv2
import numpy as np


def label_colours(label: np.ndarray) -> np.ndarray:
    """Colour-code a class-id label image (H, W) uint8 -> (H, W, 3) uint8 RGB (background black)."""
    rng = np.random.default_rng(12345)
    palette = rng.integers(60, 256, size=(256, 3), dtype=np.uint8)
    palette[0] = 0
    return palette[label]


def depth_colours(depth_m: np.ndarray) -> np.ndarray:
    """Colour-map a depth image (H, W) metres (0 = no reading, shown black) -> (H, W, 3) uint8 RGB."""
    valid = depth_m > 0
    out = np.zeros(depth_m.shape + (3,), np.uint8)
    if valid.any():
        lo, hi = np.percentile(depth_m[valid], [1, 99])
        scaled = np.clip((depth_m - lo) / max(hi - lo, 1e-6), 0, 1)
        bgr = cv2.applyColorMap((255 * scaled).astype(np.uint8), cv2.COLORMAP_TURBO)
        out[valid] = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)[valid]
    return out


def contact_sheet(frames: list[tuple[np.ndarray, np.ndarray, np.ndarray]], tile_width: int = 320) -> np.ndarray:
    """One row per frame of ``(colour (H, W, 3) uint8, label (H, W) uint8, depth (H, W) metres)``, each shown as
    colour | label colours | depth, tiles scaled to ``tile_width`` px. Returns (rows*h, 3*w, 3) uint8 RGB."""
    rows = []
    for colour, label, depth in frames:
        h = int(round(colour.shape[0] * tile_width / colour.shape[1]))
        tiles = [colour, label_colours(label), depth_colours(depth)]
        interp = [cv2.INTER_AREA, cv2.INTER_NEAREST, cv2.INTER_NEAREST]
        rows.append(np.concatenate([cv2.resize(t, (tile_width, h), interpolation=i) for t, i in zip(tiles, interp)], axis=1))
    return np.concatenate(rows, axis=0)
