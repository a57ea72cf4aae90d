"""UTF-8 text reading with user-facing errors (shared by the dataset and the initialization readers)."""

from __future__ import annotations

from pathlib import Path

from bench.errors import InputError

MAX_TEXT_BYTES = 1 << 30
"""Largest text input read (1 GiB; the BOP results CSV of all 2949 YCB-Video keyframes is about 2 MB): a larger
file is refused before it is read into memory."""


def read_text(path: str | Path, what: str = "text file", max_bytes: int = MAX_TEXT_BYTES) -> str:
    """The contents of ``path`` decoded as UTF-8 (a leading byte-order mark is dropped); :class:`InputError`
    naming the file if it is missing, unreadable, larger than ``max_bytes`` or not UTF-8 (with the byte offset of
    the first bad byte)."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, f"{what} not found")
    try:
        size = path.stat().st_size
        if size > max_bytes:
            raise InputError(path, f"{what} of {size} bytes is larger than the {max_bytes} bytes this reader accepts")
        data = path.read_bytes()
    except OSError as exc:
        raise InputError(path, f"{what} cannot be read ({exc.strerror or exc})") from None
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise InputError(
            path, f"{what} is not UTF-8 text (byte {exc.start}: {data[exc.start : exc.start + 1]!r})"
        ) from None
