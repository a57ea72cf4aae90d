"""Contact sheet of a few frames (colour | label colours | depth) for a visual check of a synthetic dataset.

The sheet carries a SYNTHETIC title band, column titles, each row's frame key, the depth range of each depth
tile and a legend of the label colours (class names), drawn with OpenCV's Hershey font (deterministic bytes).
"""

from __future__ import annotations

import cv2
import numpy as np

COLUMNS = ("colour (camera noise)", "label (class colours)", "depth (turbo, near = blue)")
FONT = cv2.FONT_HERSHEY_SIMPLEX
INK, PAPER = (20, 20, 20), (250, 250, 250)


def label_colours(label: np.ndarray) -> np.ndarray:
    """Colour-code a class-id label image (H, W) uint8 -> (H, W, 3) uint8 RGB (background black)."""
    return _palette()[label]


def _palette() -> np.ndarray:
    rng = np.random.default_rng(12345)
    palette = rng.integers(60, 256, size=(256, 3), dtype=np.uint8)
    palette[0] = 0
    return palette


def depth_range(depth_m: np.ndarray) -> tuple[float, float] | None:
    """The 1st / 99th percentile (metres) of the valid depth, used as the colour scale; None without depth."""
    valid = depth_m > 0
    if not valid.any():
        return None
    lo, hi = np.percentile(depth_m[valid], [1, 99])
    return float(lo), float(hi)


def depth_colours(depth_m: np.ndarray) -> np.ndarray:
    """Colour-map a depth image (H, W) metres (0 = no reading, shown black) -> (H, W, 3) uint8 RGB."""
    valid = depth_m > 0
    out = np.zeros(depth_m.shape + (3,), np.uint8)
    rng = depth_range(depth_m)
    if rng is not None:
        lo, hi = rng
        scaled = np.clip((depth_m - lo) / max(hi - lo, 1e-6), 0, 1)
        bgr = cv2.applyColorMap((255 * scaled).astype(np.uint8), cv2.COLORMAP_TURBO)
        out[valid] = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)[valid]
    return out


def _band(width: int, height: int) -> np.ndarray:
    return np.full((height, width, 3), PAPER, np.uint8)


def _text(
    img: np.ndarray,
    text: str,
    xy: tuple[int, int],
    scale: float = 0.45,
    colour=INK,
    thickness: int = 1,
    box: bool = False,
) -> None:
    if box:
        (w, h), base = cv2.getTextSize(text, FONT, scale, thickness)
        cv2.rectangle(img, (xy[0] - 3, xy[1] - h - 4), (xy[0] + w + 3, xy[1] + base + 1), (0, 0, 0), -1)
    cv2.putText(img, text, xy, FONT, scale, colour, thickness, cv2.LINE_AA)


def contact_sheet(
    frames: list[tuple[str, np.ndarray, np.ndarray, np.ndarray]],
    class_names: list[str],
    title: str,
    tile_width: int = 320,
) -> np.ndarray:
    """Rows of ``(key, colour (H, W, 3) uint8, label (H, W) uint8, depth (H, W) metres)``, each shown as
    colour | label colours | depth with tiles scaled to ``tile_width`` px, under a title band (``title``, which
    should say SYNTHETIC) and column titles, over a legend of the label colours (``class_names``, 1-based ids).
    Returns (H_total, 3 * tile_width, 3) uint8 RGB."""
    width = 3 * tile_width
    head = _band(width, 52)
    _text(head, title, (8, 20), 0.5, (180, 0, 0), 1)
    for c, name in enumerate(COLUMNS):
        _text(head, name, (c * tile_width + 8, 44), 0.45)
    rows, seen = [head], set()
    for key, colour, label, depth in frames:
        h = int(round(colour.shape[0] * tile_width / colour.shape[1]))
        tiles = [colour, label_colours(label), depth_colours(depth)]
        interp = [cv2.INTER_AREA, cv2.INTER_NEAREST, cv2.INTER_NEAREST]
        row = np.concatenate([cv2.resize(t, (tile_width, h), interpolation=i) for t, i in zip(tiles, interp)], axis=1)
        _text(row, f"frame {key}", (8, 18), 0.45, (255, 255, 255), box=True)
        rng = depth_range(depth)
        if rng is not None:
            _text(row, f"{rng[0]:.2f}-{rng[1]:.2f} m", (2 * tile_width + 8, 18), 0.45, (255, 255, 255), box=True)
        rows.append(np.ascontiguousarray(row))
        seen.update(int(v) for v in np.unique(label) if v > 0)
    rows.append(_legend(sorted(seen), class_names, width))
    return np.concatenate(rows, axis=0)


def _legend(class_ids: list[int], class_names: list[str], width: int) -> np.ndarray:
    per_row, cell = 3, width // 3
    n_rows = max(1, -(-len(class_ids) // per_row))
    band = _band(width, 26 + 20 * n_rows)
    _text(band, "label colours:", (8, 18), 0.45)
    palette = _palette()
    for i, c in enumerate(class_ids):
        x, y = 8 + (i % per_row) * cell, 26 + 20 * (i // per_row)
        cv2.rectangle(band, (x, y), (x + 14, y + 14), tuple(int(v) for v in palette[c]), -1)
        _text(band, f"{c} {class_names[c - 1]}", (x + 20, y + 12), 0.42)
    return band
