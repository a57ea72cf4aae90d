"""Deterministic, atomic file writing for the synthetic dataset (PNG, MAT v5, text, JSON).

Every writer encodes to bytes first, writes them to a hidden temporary file beside the target and renames it
into place, and returns the SHA-256 of the bytes, so a dataset is either complete or recognisably unfinished
(the manifest JSON is written last). MAT files get a fixed header (scipy stamps the creation time), so the same
content gives byte-identical files.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import struct
import zlib
from pathlib import Path

import cv2
import numpy as np
import scipy.io

MAT_HEADER_TEXT = b"MATLAB 5.0 MAT-file, written by arc6d bench synth"
PNG_COMPRESSION = 3


def write_bytes(path: Path, data: bytes) -> str:
    """Write ``data`` to ``path`` atomically (temp file + rename); returns its SHA-256 hex digest."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    with open(tmp, "wb") as fh:
        fh.write(data)
    os.replace(tmp, path)
    return hashlib.sha256(data).hexdigest()


def encode_png(image: np.ndarray, text: dict[str, str] | None = None) -> bytes:
    """PNG bytes of an (H, W, 3) uint8 RGB, (H, W) uint8 or (H, W) uint16 image (fixed compression level);
    ``text`` adds Latin-1 ``tEXt`` chunks (keyword -> value, e.g. ``{"Description": ...}``) after the header."""
    img = np.ascontiguousarray(image)
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
    ok, buf = cv2.imencode(".png", img, [cv2.IMWRITE_PNG_COMPRESSION, PNG_COMPRESSION])
    if not ok:
        raise RuntimeError(f"PNG encoding failed for an image of shape {image.shape} {image.dtype}")
    data = buf.tobytes()
    if not text:
        return data
    ihdr_end = 8 + 4 + 4 + 13 + 4  # signature, then the IHDR chunk (length, type, 13 bytes, CRC)
    chunks = b""
    for key, value in text.items():
        body = b"tEXt" + key.encode("latin-1") + b"\0" + value.encode("latin-1")
        chunks += struct.pack(">I", len(body) - 4) + body + struct.pack(">I", zlib.crc32(body) & 0xFFFFFFFF)
    return data[:ihdr_end] + chunks + data[ihdr_end:]


def write_png(path: Path, image: np.ndarray, text: dict[str, str] | None = None) -> str:
    """Atomically write ``image`` (see :func:`encode_png`) to ``path``; returns its SHA-256."""
    return write_bytes(path, encode_png(image, text))


def encode_mat(fields: dict[str, np.ndarray]) -> bytes:
    """MATLAB v5 bytes of ``fields`` (scipy.io.savemat) with the time-stamped header text replaced by a fixed one."""
    buf = io.BytesIO()
    scipy.io.savemat(buf, fields, format="5", do_compression=False, oned_as="column")
    data = bytearray(buf.getvalue())
    data[:116] = MAT_HEADER_TEXT.ljust(116, b" ")
    return bytes(data)


def write_mat(path: Path, fields: dict[str, np.ndarray]) -> str:
    """Atomically write a deterministic MAT v5 file; returns its SHA-256."""
    return write_bytes(path, encode_mat(fields))


def write_text(path: Path, lines: list[str]) -> str:
    """Atomically write ``lines`` (newline-terminated, UTF-8); returns its SHA-256."""
    return write_bytes(path, "".join(f"{line}\n" for line in lines).encode("utf-8"))


def write_json(path: Path, obj: dict) -> str:
    """Atomically write ``obj`` as indented, key-sorted JSON; returns its SHA-256."""
    return write_bytes(path, (json.dumps(obj, indent=2, sort_keys=True) + "\n").encode("utf-8"))
