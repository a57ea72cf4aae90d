"""Per-frame randomisation of the image formation: lighting parameters and camera noise on the colour image."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class LightSample:
    """Random lighting of one frame. ``direction_cam`` (3,) unit vector the light travels along, camera frame;
    ``colour`` (3,) RGB in [0, 1]; ``intensity`` (pyrender lux-like units) and ``ambient`` (RGB level in [0, 1]);
    a weaker point light at ``point_position_cam`` (3,) metres, camera frame, of ``point_intensity``."""

    direction_cam: np.ndarray
    colour: np.ndarray
    intensity: float
    ambient: float
    point_position_cam: np.ndarray
    point_intensity: float


def sample_light(rng: np.random.Generator, T_cam_table: np.ndarray) -> LightSample:
    """A light from the upper hemisphere above the table (elevation 25-90 degrees, any azimuth), warm to cool
    white, intensity 1.5-4.5, ambient 0.15-0.45, plus a point light 0.3-0.6 m from the camera (intensity
    0-2); directions and positions are returned in the camera frame."""
    az = rng.uniform(0, 2 * np.pi)
    el = np.deg2rad(rng.uniform(25, 90))
    towards_light = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    direction_cam = T_cam_table[:3, :3] @ (-towards_light)
    temperature = rng.uniform(-1, 1)  # -1 cool, +1 warm
    colour = np.clip(
        np.array([1.0 + 0.12 * temperature, 1.0, 1.0 - 0.15 * temperature]) * rng.uniform(0.93, 1.0, 3), 0, 1
    )
    intensity, ambient = float(rng.uniform(1.5, 4.5)), float(rng.uniform(0.15, 0.45))
    offset = rng.normal(size=3)
    point = 0.3 * offset / np.linalg.norm(offset) * rng.uniform(1.0, 2.0)
    return LightSample(
        direction_cam / np.linalg.norm(direction_cam), colour, intensity, ambient, point, float(rng.uniform(0.0, 2.0))
    )


def camera_noise(rgb: np.ndarray, rng: np.random.Generator, vignetting: bool = True) -> np.ndarray:
    """Sensor effects on a colour image (H, W, 3) uint8: slight Gaussian blur (sigma 0.3-1.1 px), optional
    vignetting (up to 35 % darker corners), white-balance gain jitter (±4 %) and Gaussian noise (sigma 1.5-5
    grey levels). Returns a new uint8 image; depth and labels are never touched."""
    img = cv2.GaussianBlur(rgb, (0, 0), float(rng.uniform(0.3, 1.1))).astype(np.float32)
    h, w = img.shape[:2]
    if vignetting:
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
        r2 = ((xx - w / 2) / (w / 2)) ** 2 + ((yy - h / 2) / (h / 2)) ** 2
        img *= (1.0 - rng.uniform(0.0, 0.35) * r2 / 2.0)[..., None]
    img *= rng.uniform(0.96, 1.04, size=3).astype(np.float32)
    img += rng.normal(0.0, rng.uniform(1.5, 5.0), size=img.shape).astype(np.float32)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def light_spec(sample: LightSample):
    """Translate a :class:`LightSample` into the renderer's LightSpec."""
    from refiner.render import LightSpec

    return LightSpec(
        directional_intensity=sample.intensity,
        directional_direction=tuple(float(x) for x in sample.direction_cam),
        directional_color=tuple(float(x) for x in sample.colour),
        point_intensity=sample.point_intensity,
        point_position_m=tuple(float(x) for x in sample.point_position_cam),
        point_color=tuple(float(x) for x in sample.colour),
    )
