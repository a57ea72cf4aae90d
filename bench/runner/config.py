"""The configuration of a run: what decides its numbers (hashed) versus how it is executed (not hashed).

A run directory belongs to exactly one :class:`RunConfig`; its hash is written into ``config.json`` and
into every shard header, so shards of different configurations are never mixed.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import platform
import subprocess
from dataclasses import dataclass
from pathlib import Path

from bench.errors import InputError
from refiner.presets import (  # torch-free
    DEFAULT_ITERATIONS,
    DEFAULT_PRESET,
    DEFAULT_RENDER_DETAIL,
    PRESET_ALIASES,
    RENDER_DETAILS,
)
from refiner.presets import PRESET_NAMES as REFINE_PRESETS

ABSTRACTIONS = ("learned", "texture", "oracle", "none")
METHOD_ABSTRACTIONS = ("learned", "texture")
"""The abstractions that are the method (the others: a ground-truth diagnostic, or no abstraction)."""
DEFAULT_PIPELINE = "bench.pipeline:build_pipeline"
CONFIG_FILE = "config.json"


@dataclass(frozen=True)
class RunConfig:
    """Everything that decides the numbers of a run (all fields enter :func:`config_hash`).

    ``data_root`` is the resolved dataset root (absolute path string); ``keyframes`` an optional keyframe
    list file; ``limit`` caps the number of frames (first K keyframes). ``pipeline`` names the factory
    ``module:function`` that builds the pipeline from this config (the product's is
    ``bench.pipeline:build_pipeline``). ``shard_size`` None (the default) lets the run plan shards from the frame
    and worker counts (:func:`bench.runner.shards.make_plan`, recorded in ``config.json``'s plan; shards do not
    change the numbers). ``render_detail`` is how finely each iteration renders (``refiner.presets.RENDER_DETAILS``:
    ``lod``, coarse-to-fine with decimated meshes, or ``full``, the paper's). ``overlap`` fills ``overlap_init_pct``
    (two silhouette renders per object, init and GT; NaN otherwise); the translation basin asks for it. ``extra``
    holds pipeline-specific settings as sorted key/value pairs.

    The field defaults are the only ones: the CLIs read them (``RunConfig.iterations`` etc.).
    """

    init: str
    data_root: str
    keyframes: str | None = None
    limit: int | None = None
    abstraction: str = "learned"
    iterations: int = DEFAULT_ITERATIONS
    device: str = "cpu"
    shard_size: int | None = None
    seed: int = 0
    refine_preset: str = DEFAULT_PRESET
    render_detail: str = DEFAULT_RENDER_DETAIL
    overlap: bool = False
    pipeline: str = DEFAULT_PIPELINE
    extra: tuple[tuple[str, object], ...] = ()

    def __post_init__(self):
        # One spelling per data root (absolute, symlinks resolved), so a run started by the CLI resumes from
        # the API and vice versa (the root is part of the run hash).
        object.__setattr__(self, "data_root", str(Path(self.data_root).resolve()))
        if self.abstraction not in ABSTRACTIONS:
            raise InputError(
                None, f"unknown abstraction {self.abstraction!r}; choose one of {ABSTRACTIONS}", "--abstraction"
            )
        if self.iterations < 0:
            raise InputError(None, "must be >= 0", "--iterations")
        if self.shard_size is not None and self.shard_size < 1:
            raise InputError(None, "must be >= 1", "--shard-size")
        if self.limit is not None and self.limit < 1:
            raise InputError(None, "must be >= 1", "--limit")
        if self.refine_preset not in REFINE_PRESETS and self.refine_preset not in PRESET_ALIASES:
            raise InputError(
                None, f"unknown preset {self.refine_preset!r}; choose one of {REFINE_PRESETS}", "--refine-preset"
            )
        if self.render_detail not in RENDER_DETAILS:
            raise InputError(
                None,
                f"unknown render detail {self.render_detail!r}; choose one of {tuple(RENDER_DETAILS)}",
                "--render-detail",
            )
        if self.device not in ("cpu", "cuda") and not self.device.startswith("cuda:"):
            raise InputError(None, f"unknown device {self.device!r}", "--device")

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["extra"] = {k: v for k, v in self.extra}
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "RunConfig":
        d = dict(d)
        d["extra"] = tuple(sorted((d.get("extra") or {}).items()))
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - names
        if unknown:
            raise InputError(None, f"unknown config fields {sorted(unknown)}", "config")
        return cls(**d)

    def extra_value(self, name: str, default=None):
        return dict(self.extra).get(name, default)


def config_hash(config: RunConfig) -> str:
    """Short SHA-256 of the canonical JSON of the config (16 hex digits)."""
    blob = json.dumps(config.to_dict(), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def config_difference(old: dict, new: dict) -> list[str]:
    """Human-readable list of fields that differ between two config dicts."""
    keys = sorted(set(old) | set(new))
    return [f"{k}: {old.get(k)!r} -> {new.get(k)!r}" for k in keys if old.get(k) != new.get(k)]


def text_sha256(lines: list[str]) -> str:
    """Hex SHA-256 of newline-joined text (e.g. the keyframe list actually used)."""
    return hashlib.sha256("\n".join(lines).encode()).hexdigest()


def versions() -> dict:
    """Versions of the code and libraries that produced a run (git commit when available)."""
    out = {"python": platform.python_version(), "platform": platform.platform()}
    for name in ("arc6d", "numpy", "torch", "pandas", "pyarrow", "scipy"):
        try:
            from importlib.metadata import version

            out[name] = version(name)
        except Exception:  # not installed as a distribution
            out[name] = None
    out["git_commit"] = git_commit()
    return out


def git_commit() -> str | None:
    """The checkout's HEAD commit (with ``+dirty`` when tracked files changed), or None outside git."""
    repo = Path(__file__).resolve().parents[2]
    try:
        head = subprocess.run(["git", "-C", str(repo), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=10)
        if head.returncode != 0:
            return None
        dirty = (
            subprocess.run(
                ["git", "-C", str(repo), "diff", "--quiet", "HEAD", "--", "bench", "refiner", "metrics"], timeout=10
            ).returncode
            != 0
        )
        return head.stdout.strip() + ("+dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return None
