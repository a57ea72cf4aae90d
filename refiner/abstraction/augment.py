"""Appearance augmentation of training images (colour, blur, noise, backgrounds); geometry is never changed,
so labels and per-pixel targets stay valid."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from refiner.abstraction.pairs import random_background


@dataclass(frozen=True)
class AugmentConfig:
    background_prob: float = 0.3  # replace every background pixel (label 0) by random clutter
    brightness: float = 0.25  # gain U(1 - b, 1 + b)
    contrast: float = 0.25  # around the image mean, U(1 - c, 1 + c)
    saturation: float = 0.3  # blend with grey, U(1 - s, 1 + s)
    channel_gain: float = 0.08  # per-channel white-balance gain U(1 +- g)
    blur_prob: float = 0.3  # Gaussian blur with sigma U(blur_sigma)
    blur_sigma: tuple[float, float] = (0.4, 1.5)
    noise_sigma: tuple[float, float] = (0.0, 6.0)  # additive Gaussian noise, grey levels


def augment_appearance(
    rgb: np.ndarray, label: np.ndarray, rng: np.random.Generator, config: AugmentConfig = AugmentConfig()
) -> np.ndarray:
    """rgb (H, W, 3) uint8, label (H, W) int (0 = background) -> augmented (H, W, 3) uint8; draws from ``rng``
    in a fixed order (same rng state, same result)."""
    c = config
    h, w = label.shape
    img = rgb.astype(np.float32)
    replace = rng.uniform() < c.background_prob
    clutter = random_background(rng, w, h)
    if replace:
        img = np.where((label == 0)[..., None], clutter.astype(np.float32), img)
    gain = rng.uniform(1 - c.brightness, 1 + c.brightness)
    contrast = rng.uniform(1 - c.contrast, 1 + c.contrast)
    saturation = rng.uniform(1 - c.saturation, 1 + c.saturation)
    channels = rng.uniform(1 - c.channel_gain, 1 + c.channel_gain, 3).astype(np.float32)
    img = img * gain
    img = (img - img.mean()) * contrast + img.mean()
    grey = img.mean(axis=2, keepdims=True)
    img = (img - grey) * saturation + grey
    img = img * channels
    blur = rng.uniform() < c.blur_prob
    sigma = rng.uniform(*c.blur_sigma)
    if blur:
        img = cv2.GaussianBlur(img, (0, 0), float(sigma))
    img = img + rng.normal(0.0, rng.uniform(*c.noise_sigma), img.shape).astype(np.float32)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)
