"""Image-formation statistics of a dataset in the YCB-Video layout, to compare synthetic frames with real ones.

The synthetic generator's appearance (exposure, white balance, saturation, sensor noise, blur, depth holes) is
set to match these figures on real YCB-Video frames; :func:`frame_statistics` measures one frame,
:func:`dataset_statistics` the median over frames, :func:`format_table` prints several datasets side by side.

What each figure is (colour in 8-bit grey levels, images as stored, 640x480 for YCB-Video):

- ``luma_mean`` / ``luma_std``: mean and standard deviation of the luma (Rec. 601) over the frame.
- ``object_luma`` / ``background_luma``: mean luma inside the annotated objects (label > 0) and outside.
- ``red_over_green`` / ``blue_over_green``: ratio of the mean red (blue) to the mean green level: white balance.
- ``saturation``: mean HSV saturation in [0, 1].
- ``noise_sigma``: sensor noise, Immerkaer's estimate (the mean absolute response of a Laplacian-difference
  kernel that cancels smooth image structure), grey levels.
- ``sharpness``: mean gradient magnitude on the 5 % strongest-gradient pixels divided by the same after a
  Gaussian blur of sigma 1.5 px; 1 = already as blurry as that blur, larger = sharper edges.
- ``clipped``: fraction of pixels with a channel at 0 or 255.
- ``depth_missing`` / ``object_depth_missing``: fraction of pixels without depth (0), over the frame and on
  the objects.
- ``object_distance_m``: median camera distance of the annotated object origins (metres).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

FIGURES = (
    "luma_mean",
    "luma_std",
    "object_luma",
    "background_luma",
    "red_over_green",
    "blue_over_green",
    "saturation",
    "noise_sigma",
    "sharpness",
    "clipped",
    "depth_missing",
    "object_depth_missing",
    "object_distance_m",
)

_IMMERKAER = np.array([[1, -2, 1], [-2, 4, -2], [1, -2, 1]], np.float32)


def noise_sigma(grey: np.ndarray) -> float:
    """Immerkaer's fast noise estimate (grey levels) of a float32 grey image (H, W)."""
    h, w = grey.shape
    response = np.abs(cv2.filter2D(grey, -1, _IMMERKAER, borderType=cv2.BORDER_REFLECT))[1:-1, 1:-1]
    # edges inflate the estimate: ignore the 10 % strongest gradients
    gx, gy = cv2.Sobel(grey, cv2.CV_32F, 1, 0), cv2.Sobel(grey, cv2.CV_32F, 0, 1)
    magnitude = np.hypot(gx, gy)[1:-1, 1:-1]
    flat = magnitude <= np.quantile(magnitude, 0.9)
    return float(np.sqrt(np.pi / 2.0) / 6.0 * response[flat].mean()) if flat.any() else float("nan")


def sharpness(grey: np.ndarray) -> float:
    """Edge gradient on the strongest 5 % of pixels over the same after a sigma-1.5 px blur (see module)."""

    def strong_gradient(img: np.ndarray) -> float:
        gx, gy = cv2.Sobel(img, cv2.CV_32F, 1, 0), cv2.Sobel(img, cv2.CV_32F, 0, 1)
        magnitude = np.hypot(gx, gy)
        return float(magnitude[magnitude >= np.quantile(magnitude, 0.95)].mean())

    blurred = cv2.GaussianBlur(grey, (0, 0), 1.5)
    return strong_gradient(grey) / max(strong_gradient(blurred), 1e-6)


def frame_statistics(
    rgb: np.ndarray,
    label: np.ndarray | None = None,
    depth_m: np.ndarray | None = None,
    object_distances_m: np.ndarray | None = None,
) -> dict[str, float]:
    """The figures of :data:`FIGURES` for one frame: ``rgb`` (H, W, 3) uint8, ``label`` (H, W) class ids,
    ``depth_m`` (H, W) metres (0 = missing), ``object_distances_m`` (N,); missing inputs give NaN figures."""
    img = rgb.astype(np.float32)
    grey = img @ np.array([0.299, 0.587, 0.114], np.float32)
    mean = img.reshape(-1, 3).mean(axis=0)
    hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
    nan = float("nan")
    objects = label > 0 if label is not None else None
    out = {
        "luma_mean": float(grey.mean()),
        "luma_std": float(grey.std()),
        "object_luma": float(grey[objects].mean()) if objects is not None and objects.any() else nan,
        "background_luma": float(grey[~objects].mean()) if objects is not None and (~objects).any() else nan,
        "red_over_green": float(mean[0] / max(mean[1], 1e-6)),
        "blue_over_green": float(mean[2] / max(mean[1], 1e-6)),
        "saturation": float(hsv[..., 1].mean() / 255.0),
        "noise_sigma": noise_sigma(grey),
        "sharpness": sharpness(grey),
        "clipped": float(((rgb == 0) | (rgb == 255)).any(axis=2).mean()),
        "depth_missing": float((depth_m <= 0).mean()) if depth_m is not None else nan,
        "object_depth_missing": (
            float((depth_m[objects] <= 0).mean())
            if depth_m is not None and objects is not None and objects.any()
            else nan
        ),
        "object_distance_m": (
            float(np.median(object_distances_m)) if object_distances_m is not None and len(object_distances_m) else nan
        ),
    }
    return out


def dataset_statistics(root: str | Path, keys: list[str] | None = None, limit: int | None = None) -> dict[str, float]:
    """Median over the frames of ``root`` (every listed keyframe, or ``keys``; the first ``limit``) of
    :func:`frame_statistics`, plus ``frames``: how many were measured."""
    from bench.datasets import YCBVideo

    dataset = YCBVideo(root)
    rows = []
    for i in range(len(dataset)):
        frame = dataset.frame(i)
        if keys is not None and frame.key not in keys:
            continue
        rgb = cv2.cvtColor(cv2.imread(str(frame.color_path), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
        label = cv2.imread(str(frame.label_path), cv2.IMREAD_UNCHANGED) if frame.label_path.is_file() else None
        depth = None
        if frame.depth_path.is_file():
            depth = cv2.imread(str(frame.depth_path), cv2.IMREAD_UNCHANGED).astype(np.float32) / frame.factor_depth
        distances = np.array([np.linalg.norm(o.T_cam_obj[:3, 3]) for o in frame.objects])
        rows.append(frame_statistics(rgb, label, depth, distances))
        if limit is not None and len(rows) >= limit:
            break
    stats = {name: float(np.nanmedian([r[name] for r in rows])) if rows else float("nan") for name in FIGURES}
    stats["frames"] = float(len(rows))
    return stats


def format_table(columns: dict[str, dict[str, float]]) -> str:
    """A Markdown table: one row per figure, one column per dataset (``columns``: name -> statistics)."""
    names = list(columns)
    lines = ["| figure | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]
    for figure in ("frames", *FIGURES):
        cells = []
        for name in names:
            value = columns[name].get(figure, float("nan"))
            cells.append(
                f"{value:.0f}" if figure == "frames" else f"{value:.3f}" if abs(value) < 10 else f"{value:.1f}"
            )
        lines.append(f"| {figure} | " + " | ".join(cells) + " |")
    return "\n".join(lines)
