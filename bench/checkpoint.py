"""Opening a descriptor-network checkpoint given on the command line: any failure is one ``InputError`` line."""

from __future__ import annotations

from pathlib import Path

from bench.errors import InputError


def load_checkpoint_network(path: str | Path, device: str = "cpu", field: str = "--checkpoint"):
    """``refiner.abstraction.training.load_network(path, device)``; :class:`InputError` naming ``path`` and
    ``field`` when the file is missing, empty, not a torch file or not an arc6d descriptor checkpoint.

    torch's own message is cut to its first line: its advice to load with ``weights_only=False`` (which would
    run code from the file) is never repeated."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "checkpoint not found", field)
    if path.stat().st_size == 0:
        raise InputError(path, "checkpoint is an empty file", field)
    from refiner.abstraction.training import load_network

    try:
        return load_network(path, device)
    except Exception as exc:  # torch raises RuntimeError, UnpicklingError, EOFError, KeyError... on bad files
        raise InputError(path, f"not a loadable arc6d descriptor checkpoint ({_reason(exc, path)})", field) from None


def _reason(exc: Exception, path: Path) -> str:
    """A one-line reason from a load error, without torch's advice about ``weights_only``."""
    text = str(exc).strip()
    if "Weights only load failed" in text:
        detail = text.split("WeightsUnpickler error:", 1)[-1].strip().splitlines()
        detail = detail[0].strip() if detail and "WeightsUnpickler" in text else ""
        return "not a torch file of tensors" + (f": {detail}" if detail else "")
    first = text.splitlines()[0] if text else ""
    return f"{type(exc).__name__}: {first.removeprefix(f'{path}: ')}" if first else type(exc).__name__
