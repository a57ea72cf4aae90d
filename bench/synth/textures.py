"""Procedural textures for the synthetic benchmark: per-object UV textures, table tops and backgrounds.

Everything is a pure function of a seed (object textures: of the class name), built with numpy and
OpenCV only, so the same arguments give byte-identical images on every machine.
"""

from __future__ import annotations

import hashlib
import string

import cv2
import numpy as np

OBJECT_TEXTURE_SIZE_PX = 512


def name_seed(name: str) -> int:
    """Stable 63-bit seed derived from a string (sha256; independent of Python's hash randomisation)."""
    return int.from_bytes(hashlib.sha256(name.encode("utf-8")).digest()[:8], "little") >> 1


def value_noise(rng: np.random.Generator, height: int, width: int, cells: int) -> np.ndarray:
    """Smooth value noise ``(height, width)`` float32 in [0, 1]: a random ``cells``-wide grid, bicubic-upsampled."""
    gh = max(2, int(round(cells * height / max(height, width))))
    gw = max(2, int(round(cells * width / max(height, width))))
    grid = rng.random((gh + 1, gw + 1)).astype(np.float32)
    up = cv2.resize(grid, (width, height), interpolation=cv2.INTER_CUBIC)
    return np.clip(up, 0.0, 1.0)


def fractal_noise(
    rng: np.random.Generator, height: int, width: int, base_cells: int = 4, octaves: int = 5
) -> np.ndarray:
    """Multi-scale (fBm) value noise ``(height, width)`` float32 normalised to [0, 1]."""
    acc = np.zeros((height, width), np.float32)
    amp, total = 1.0, 0.0
    for k in range(octaves):
        acc += amp * value_noise(rng, height, width, base_cells * 2**k)
        total += amp
        amp *= 0.55
    acc /= total
    lo, hi = float(acc.min()), float(acc.max())
    return (acc - lo) / max(hi - lo, 1e-6)


def _random_colour(rng: np.random.Generator, sat=(0.35, 1.0), val=(0.35, 1.0)) -> np.ndarray:
    """An RGB colour (3,) float32 in [0, 1] from a random hue and the given saturation/value ranges."""
    hsv = np.uint8([[[rng.integers(0, 180), int(255 * rng.uniform(*sat)), int(255 * rng.uniform(*val))]]])
    return cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)[0, 0].astype(np.float32) / 255.0


def _stripes(rng: np.random.Generator, size: int) -> np.ndarray:
    """Soft stripe pattern ``(size, size)`` in [0, 1] along a random direction."""
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float32) / size
    theta = rng.uniform(0, np.pi)
    freq = rng.uniform(6, 40)
    phase = np.cos(theta) * xx + np.sin(theta) * yy
    return (0.5 + 0.5 * np.sin(2 * np.pi * freq * phase)) ** rng.uniform(0.5, 3.0)


def _draw_print(img: np.ndarray, rng: np.random.Generator) -> None:
    """Draw one "printed" patch in place: a label box with text lines, a bar code or a checker tile."""
    h, w = img.shape[:2]
    pw, ph = int(rng.integers(w // 10, w // 3)), int(rng.integers(h // 14, h // 4))
    x0, y0 = int(rng.integers(0, w - pw)), int(rng.integers(0, h - ph))
    ink = tuple(int(c) for c in (255 * _random_colour(rng, val=(0.0, 0.5))))
    paper = tuple(int(c) for c in (255 * _random_colour(rng, sat=(0.0, 0.4), val=(0.7, 1.0))))
    kind = rng.integers(0, 3)
    if kind == 0:  # label with text
        cv2.rectangle(img, (x0, y0), (x0 + pw, y0 + ph), paper, -1)
        lines = int(rng.integers(1, 4))
        scale = max(0.3, ph / (lines * 30.0))
        for i in range(lines):
            text = "".join(rng.choice(list(string.ascii_uppercase + string.digits), size=int(rng.integers(3, 9))))
            org = (x0 + 3, y0 + int((i + 0.8) * ph / lines))
            cv2.putText(img, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, ink, max(1, int(scale * 2)), cv2.LINE_AA)
    elif kind == 1:  # bar code
        cv2.rectangle(img, (x0, y0), (x0 + pw, y0 + ph), paper, -1)
        x = x0 + 2
        while x < x0 + pw - 2:
            bw = int(rng.integers(1, 5))
            if rng.random() < 0.5:
                cv2.rectangle(img, (x, y0 + 2), (min(x + bw, x0 + pw - 2), y0 + ph - 2), ink, -1)
            x += bw
    else:  # checker tile
        cell = max(2, int(rng.integers(4, 16)))
        for iy in range(0, ph, cell):
            for ix in range(0, pw, cell):
                colour = ink if ((ix // cell + iy // cell) % 2) else paper
                cv2.rectangle(
                    img, (x0 + ix, y0 + iy), (min(x0 + ix + cell, x0 + pw), min(y0 + iy + cell, y0 + ph)), colour, -1
                )


def object_texture(class_name: str, size: int = OBJECT_TEXTURE_SIZE_PX) -> np.ndarray:
    """Fixed, detailed texture ``(size, size, 3)`` uint8 RGB for an untextured model, seeded by its class name.

    A base and a second colour mixed by multi-scale noise, stripes, blobs and "printed" patches (labels with
    text, bar codes, checkers) plus fine grain, so every surface region has distinctive local structure.
    """
    rng = np.random.default_rng(name_seed("arc6d-object-texture:" + class_name))
    base, second, accent = _random_colour(rng), _random_colour(rng), _random_colour(rng)
    mix = fractal_noise(rng, size, size, base_cells=int(rng.integers(2, 6)))
    mix = np.clip((mix - 0.5) * rng.uniform(1.5, 4.0) + 0.5, 0, 1)[..., None]
    img = base * (1 - mix) + second * mix
    stripe_mask = (value_noise(rng, size, size, 3) > rng.uniform(0.45, 0.7)).astype(np.float32)
    stripe_mask = cv2.GaussianBlur(stripe_mask, (0, 0), 3)[..., None]
    img = (
        img * (1 - 0.6 * stripe_mask * _stripes(rng, size)[..., None])
        + 0.6 * stripe_mask * _stripes(rng, size)[..., None] * accent
    )
    img = np.clip(img * (0.75 + 0.5 * fractal_noise(rng, size, size, base_cells=16, octaves=3))[..., None], 0, 1)
    out = (255 * img).astype(np.uint8)
    for _ in range(int(rng.integers(15, 40))):  # blobs
        centre = (int(rng.integers(0, size)), int(rng.integers(0, size)))
        axes = (int(rng.integers(3, size // 10)), int(rng.integers(3, size // 10)))
        colour = tuple(int(c) for c in (255 * _random_colour(rng)))
        cv2.ellipse(out, centre, axes, float(rng.uniform(0, 180)), 0, 360, colour, -1, cv2.LINE_AA)
    for _ in range(int(rng.integers(6, 14))):
        _draw_print(out, rng)
    grain = rng.normal(0, 6, size=out.shape)
    return np.clip(out.astype(np.float32) + grain, 0, 255).astype(np.uint8)


def table_texture(rng: np.random.Generator, size: int = 1024) -> np.ndarray:
    """Random table-top texture ``(size, size, 3)`` uint8 RGB: wood grain, speckled laminate or woven cloth."""
    kind = rng.integers(0, 3)
    c0, c1 = _random_colour(rng, sat=(0.1, 0.7), val=(0.3, 0.9)), _random_colour(rng, sat=(0.1, 0.7), val=(0.2, 0.8))
    if kind == 0:  # wood: noise stretched along one axis, then ring bands
        n = cv2.resize(fractal_noise(rng, size // 16, size, base_cells=8), (size, size), interpolation=cv2.INTER_CUBIC)
        t = 0.5 + 0.5 * np.sin(2 * np.pi * (rng.uniform(2, 6) * n + rng.uniform(0, 1)))
    elif kind == 1:  # laminate with speckles
        t = 0.7 * fractal_noise(rng, size, size, base_cells=6) + 0.3 * (rng.random((size, size)) > 0.97)
    else:  # cloth weave
        yy, xx = np.mgrid[0:size, 0:size].astype(np.float32)
        period = rng.uniform(6, 14)
        t = (
            0.5
            + 0.25 * (np.sin(2 * np.pi * xx / period) * np.sin(2 * np.pi * yy / period))
            + 0.25 * fractal_noise(rng, size, size, 4)
        )
    t = np.clip(t, 0, 1)[..., None].astype(np.float32)
    img = c0 * (1 - t) + c1 * t
    return np.clip(255 * img + rng.normal(0, 4, size=img.shape), 0, 255).astype(np.uint8)


def background_image(rng: np.random.Generator, width: int, height: int) -> np.ndarray:
    """Random background ``(height, width, 3)`` uint8 RGB (a cluttered room seen out of focus)."""
    c0, c1 = _random_colour(rng, sat=(0.0, 0.5)), _random_colour(rng, sat=(0.0, 0.6))
    t = fractal_noise(rng, height, width, base_cells=3)[..., None]
    img = (255 * (c0 * (1 - t) + c1 * t)).astype(np.uint8)
    for _ in range(int(rng.integers(5, 15))):
        p0 = (int(rng.integers(0, width)), int(rng.integers(0, height)))
        p1 = (p0[0] + int(rng.integers(20, width // 2)), p0[1] + int(rng.integers(20, height // 2)))
        colour = tuple(int(c) for c in (255 * _random_colour(rng)))
        cv2.rectangle(img, p0, p1, colour, -1)
    return cv2.GaussianBlur(img, (0, 0), 2.0)
