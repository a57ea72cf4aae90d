"""``bench train-descriptors``: train the abstraction network.

``--objective contrastive`` (default; paper Sec. III): real-synthetic pairs, frame A from a pose-annotated
YCB-Video-layout dataset with images (``--data-root``, e.g. ``bench synth --split train``), B rendered on the fly;
the mesh features come from ``bench fuse``. ``--objective coords``: dense regression of normalised object
coordinates (:mod:`refiner.abstraction.coords`) on an unbounded seeded stream of synthetic frames
(:mod:`bench.coord_data`), rendered by one worker process beside the trainer; the mesh features are the target
itself. ``--objective segmentation``: fine-tune a trained network (``--init-weights``, weights only) for its
segmentation head's boundary-weighted cross-entropy (:class:`refiner.abstraction.training.SegmentationTrainer`)
on the same kind of stream (own default seed); its export is the observed label map's network
(``LearnedAbstraction(..., segmentation_checkpoint=OUT/segmentation_net.pt)``). Writes ``OUT/last.pt``
(resumable training state, atomic), ``OUT/descriptor_net.pt`` (``OUT/segmentation_net.pt`` for segmentation;
inference weights for :class:`refiner.abstraction.LearnedAbstraction`, with the objective),
``OUT/training.json`` and, with ``--val-root``, ``OUT/validation.png``.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import pickle
import platform
import shlex
import signal
import sys
import threading
import time
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, Callable

import numpy as np

from bench.errors import InputError
from bench.logs import NOTE
from bench.paths import SEGMENTATION_CHECKPOINT_NAME
from refiner import training_defaults as hp

log = logging.getLogger(__name__)

HELD_OUT_EVERY = 10  # every 10th frame (index % 10 == 9) is held out for the descriptor-quality figure
LAST = "last.pt"
EXPORTED = "descriptor_net.pt"
EXPORTED_SEGMENTATION = SEGMENTATION_CHECKPOINT_NAME  # segmentation_net.pt: bench run finds it beside descriptor_net.pt
RECORD = "training.json"
CURVE = "validation.png"
OBJECTIVES = hp.OBJECTIVES  # one home: refiner.training_defaults
STREAM_OBJECTIVES = ("coords", "segmentation")  # trained on the synthetic stream bench.coord_data


def exported_name(objective: str) -> str:
    """File name of the inference checkpoint that ``objective``'s training writes in ``OUT``."""
    return EXPORTED_SEGMENTATION if objective == "segmentation" else EXPORTED


def parse_resolution(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise InputError(None, f"expected WIDTHxHEIGHT, got {text!r}", "--resolution") from None
    if w < 32 or h < 32:
        raise InputError(None, f"resolution must be at least 32x32, got {text!r}", "--resolution")
    return w, h


@dataclass
class TrainOptions:
    """What ``bench train-descriptors`` is given: one field per option (``--non-matches`` -> ``non_matches``), its
    default the CLI's. The hyperparameter defaults come from :mod:`refiner.training_defaults`; ``lr`` None is the
    objective's (:func:`refiner.training_defaults.default_lr`), ``stream_seed`` None the objective's
    (:func:`refiner.training_defaults.default_stream_seed`), ``warmup_steps`` None is ``WARMUP_FRACTION`` of
    ``steps``."""

    out: Path
    objective: str = "contrastive"  # OBJECTIVES: contrastive, coords, segmentation
    data_root: Path | None = None
    init_weights: Path | None = None  # the network to fine-tune (segmentation: required; coords: optional)
    boundary_weight: float = hp.BOUNDARY_WEIGHT
    stream_seed: int | None = None
    frames_per_scene: int = 8
    no_augment: bool = False
    appearance: str = "procedural"
    real_root: Path | None = None
    real_videos: str | None = None
    real_fraction: float = 0.3
    data_workers: int = 1
    schedule: str = hp.DEFAULT_SCHEDULE
    warmup_steps: int | None = None
    val_root: Path | None = None
    val_frames: int | None = None
    save_every_minutes: float = 5.0
    keyframes: Path | None = None
    steps: int = 1000
    batch: int = hp.PAIRS_PER_STEP
    lr: float | None = None
    weight_decay: float = hp.WEIGHT_DECAY
    width: int = 64
    depth: int = 34
    descriptor_dim: int = 3
    resolution: tuple[int, int] = (320, 240)
    num_matches: int = hp.NUM_MATCHES
    antialias_prob: float = hp.ANTIALIAS_PROB
    non_matches: int = hp.NON_MATCHES_PER_MATCH
    non_match_scope: str = hp.DEFAULT_NON_MATCH_SCOPE
    margin: float = hp.MARGIN
    seed: int = 0
    backbone_weights: Path | None = None
    device: str = "cpu"
    threads: int = 2
    max_minutes: float | None = None
    save_every: int = 100
    eval_pairs: int = 20
    resume: bool = False
    no_progress: bool = False

    @classmethod
    def from_args(cls, args: TrainOptions) -> "TrainOptions":
        """The options of parsed CLI arguments (other attributes of ``args`` are ignored)."""
        return cls(**{f.name: getattr(args, f.name) for f in fields(cls)})

    def effective_lr(self) -> float:
        return self.lr if self.lr is not None else hp.default_lr(self.objective)

    def effective_stream_seed(self) -> int | None:
        """The training stream's seed (None for the contrastive objective, which has no stream)."""
        return self.stream_seed if self.stream_seed is not None else hp.default_stream_seed(self.objective)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of :class:`TrainOptions`, with its defaults."""
    _add_objective_arguments(parser)
    _add_stream_arguments(parser)
    _add_data_arguments(parser)
    _add_optimiser_arguments(parser)
    _add_run_arguments(parser)


def _add_objective_arguments(parser: argparse.ArgumentParser) -> None:
    """What is trained, on what, from which network, and where it goes."""
    d = TrainOptions
    parser.add_argument(
        "--objective",
        choices=OBJECTIVES,
        default=d.objective,
        help="contrastive: the paper's pixel-wise contrastive pairs + bench fuse (default); coords: "
        "regress normalised object coordinates on an unbounded synthetic stream (D = 3); "
        "segmentation: fine-tune --init-weights for the observed label map (boundary-weighted "
        "cross-entropy on the same kind of stream; writes OUT/segmentation_net.pt)",
    )
    parser.add_argument(
        "--data-root",
        type=Path,
        default=d.data_root,
        help="YCB-Video-layout dataset with images (contrastive objective; required there): an arc6d "
        "synthetic dataset, or a YCB-Video copy (image_sets/train.txt frames under data/ plus "
        "data_syn/; bench.datasets.ycbv_train)",
    )
    parser.add_argument("--out", required=True, type=Path, help="checkpoint folder (created)")
    parser.add_argument(
        "--init-weights",
        type=Path,
        default=d.init_weights,
        metavar="CKPT",
        help="segmentation (required there) or coords: start from this descriptor checkpoint's "
        "network, weights only (an exported *_net.pt or a training last.pt; its architecture "
        "replaces --width/--depth/--descriptor-dim)",
    )
    parser.add_argument(
        "--boundary-weight",
        type=float,
        default=d.boundary_weight,
        help=f"segmentation objective: a pixel within {hp.BOUNDARY_PX} px of a label change weighs "
        f"1 + this in the cross-entropy (default {d.boundary_weight:g})",
    )


def _add_stream_arguments(parser: argparse.ArgumentParser) -> None:
    """The synthetic training stream of the coords and segmentation objectives."""
    d = TrainOptions
    parser.add_argument(
        "--stream-seed",
        type=int,
        default=d.stream_seed,
        help="coords / segmentation objectives: seed of the training stream (default "
        + ", ".join(f"{v} {k}" for k, v in hp.STREAM_SEED_BY_OBJECTIVE.items())
        + "; use >= 1000)",
    )
    parser.add_argument(
        "--frames-per-scene",
        type=int,
        default=d.frames_per_scene,
        help=f"coords / segmentation: stream frames per sampled scene (default {d.frames_per_scene})",
    )
    parser.add_argument("--no-augment", action="store_true", help="coords / segmentation: no appearance augmentation")
    parser.add_argument(
        "--appearance",
        choices=("procedural", "realistic"),
        default=d.appearance,
        help=f"coords / segmentation: the stream's look (bench synth --appearance; default {d.appearance})",
    )
    parser.add_argument(
        "--real-root",
        type=Path,
        default=d.real_root,
        help="coords / segmentation: also train on the annotated real frames of this YCB-Video-layout "
        "root (colour, label.png, meta.mat with vertmap), mixed into the stream",
    )
    parser.add_argument(
        "--real-videos",
        default=d.real_videos,
        metavar="V,V",
        help="with --real-root: the videos to train on, e.g. 0001,0002 (keep the validation video out)",
    )
    parser.add_argument(
        "--real-fraction",
        type=float,
        default=d.real_fraction,
        help=f"with --real-root: fraction of the samples drawn from the real frames (default {d.real_fraction:g})",
    )
    parser.add_argument(
        "--data-workers",
        type=int,
        default=d.data_workers,
        choices=[0, 1],
        help=f"coords / segmentation: processes that render the stream beside the trainer (default {d.data_workers})",
    )


def _add_data_arguments(parser: argparse.ArgumentParser) -> None:
    """Validation set, frame list, resolution and pair sampling."""
    d = TrainOptions
    parser.add_argument(
        "--val-root",
        type=Path,
        default=d.val_root,
        help="validation set (a bench synth dataset with its own seed): dense error, IoU and "
        "boundary error are logged at every timed checkpoint and at the end",
    )
    parser.add_argument("--val-frames", type=int, default=d.val_frames, help="use only the first N validation frames")
    parser.add_argument(
        "--keyframes",
        type=Path,
        default=d.keyframes,
        help="frame list (default: an arc6d dataset's image_sets/keyframe.txt; a YCB-Video copy's "
        "image_sets/train.txt, else keyframe.txt, plus every data_syn/ frame; lines 00VV/FFFFFF "
        "or data_syn/NNNNNN)",
    )
    parser.add_argument(
        "--resolution",
        type=parse_resolution,
        default=d.resolution,
        help="WIDTHxHEIGHT (default {}x{})".format(*d.resolution),
    )
    parser.add_argument("--num-matches", type=int, default=d.num_matches, help="pixels sampled in A's masks per pair")
    parser.add_argument(
        "--antialias-prob",
        type=float,
        default=d.antialias_prob,
        help=f"probability that a synthetic B frame (contrastive) or a stream frame (coords, "
        f"segmentation) gets 4x "
        f"MSAA (default {d.antialias_prob:g}; 0 makes pair generation ~2.3x faster on llvmpipe)",
    )


def _add_optimiser_arguments(parser: argparse.ArgumentParser) -> None:
    d = TrainOptions
    parser.add_argument(
        "--schedule",
        choices=hp.SCHEDULES,
        default=d.schedule,
        help="learning rate: linear warm-up then cosine decay over --steps (default), or constant",
    )
    parser.add_argument(
        "--warmup-steps",
        type=int,
        default=d.warmup_steps,
        help=f"warm-up steps (default {hp.WARMUP_FRACTION:.0%}% of --steps)",
    )
    parser.add_argument("--steps", type=int, default=d.steps, help=f"optimiser steps in total (default {d.steps})")
    parser.add_argument(
        "--batch", type=int, default=d.batch, help=f"pairs per step (default {d.batch}, as in the paper)"
    )
    parser.add_argument(
        "--lr",
        type=float,
        default=d.lr,
        help="Adam (peak) learning rate (default "
        + ", ".join(f"{v:g} {k}" for k, v in hp.LR_BY_OBJECTIVE.items())
        + ")",
    )
    parser.add_argument(
        "--weight-decay", type=float, default=d.weight_decay, help=f"Adam weight decay (default {d.weight_decay:g})"
    )
    parser.add_argument("--width", type=int, default=d.width, help="ResNet base width (64 = standard; 16 = small)")
    parser.add_argument(
        "--depth", type=int, default=d.depth, choices=[18, 34], help=f"ResNet depth (default {d.depth})"
    )
    parser.add_argument(
        "--descriptor-dim",
        type=int,
        default=d.descriptor_dim,
        help=f"descriptor channels D (default {d.descriptor_dim})",
    )
    parser.add_argument(
        "--non-matches", type=int, default=d.non_matches, help=f"non-matches per match (default {d.non_matches})"
    )
    parser.add_argument(
        "--non-match-scope",
        choices=hp.NON_MATCH_SCOPES,
        default=d.non_match_scope,
        help="where a match's non-matches are drawn in B: any object pixel (scene, default) or only "
        "the match's own object (object)",
    )
    parser.add_argument("--margin", type=float, default=d.margin, help=f"contrastive margin M (default {d.margin:g})")
    parser.add_argument("--seed", type=int, default=d.seed, help="seed of the pairs, initial weights and sampling")
    parser.add_argument(
        "--backbone-weights",
        type=Path,
        default=d.backbone_weights,
        help="torchvision ResNet state dict (not with --objective segmentation: see --init-weights)",
    )


def _add_run_arguments(parser: argparse.ArgumentParser) -> None:
    d = TrainOptions
    parser.add_argument(
        "--save-every-minutes",
        type=float,
        default=d.save_every_minutes,
        help=f"also checkpoint (and validate) every this many minutes of wall time (default {d.save_every_minutes:g})",
    )
    parser.add_argument("--device", default=d.device, choices=["cpu", "cuda"], help="torch device (default cpu)")
    parser.add_argument("--threads", type=int, default=d.threads, help=f"torch CPU threads (default {d.threads})")
    parser.add_argument(
        "--max-minutes",
        type=float,
        default=d.max_minutes,
        help="stop (and save, evaluate, export) after this much wall time in this run",
    )
    parser.add_argument(
        "--save-every", type=int, default=d.save_every, help=f"checkpoint every N steps (default {d.save_every})"
    )
    parser.add_argument("--eval-pairs", type=int, default=d.eval_pairs, help="held-out pairs for the quality figure")
    parser.add_argument(
        "--resume",
        action="store_true",
        help="continue from OUT/last.pt exactly (weights, optimiser, RNG, step, schedule, stream "
        "position); the schedule's --lr/--steps/--warmup-steps must match",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def _split_frames(n: int) -> tuple[list[int], list[int]]:
    held = [i for i in range(n) if i % HELD_OUT_EVERY == HELD_OUT_EVERY - 1]
    train = [i for i in range(n) if i % HELD_OUT_EVERY != HELD_OUT_EVERY - 1]
    if not held:
        held = train[-1:]
    return train, held


def _synth_description(root: Path) -> dict | None:
    """Parameters of an arc6d synthetic dataset (its ``arc6d_synth.json`` without the file hashes)."""
    path = Path(root) / "arc6d_synth.json"
    if not path.is_file():
        return None
    try:
        info = json.loads(path.read_text())
    except json.JSONDecodeError:
        return None
    return {k: v for k, v in info.items() if k not in ("sha256", "hashes", "files")}


def _catch_sigterm(stop_signal: list[int]):
    """Record SIGTERM in ``stop_signal`` instead of dying (main thread only); returns the previous handler."""
    if threading.current_thread() is not threading.main_thread():
        return None
    return signal.signal(signal.SIGTERM, lambda signum, _frame: stop_signal.append(signum))


def _check_arguments(args: TrainOptions) -> None:
    """InputError naming the first option the command cannot run with."""
    _check_training_arguments(args)
    _check_start_arguments(args)
    _check_data_arguments(args)


def _check_training_arguments(args: TrainOptions) -> None:
    if args.steps < 1:
        raise InputError(None, f"must be at least 1, got {args.steps}", "--steps")
    if not 0.0 <= args.antialias_prob <= 1.0:
        raise InputError(None, f"must be a probability in [0, 1], got {args.antialias_prob}", "--antialias-prob")
    if args.objective == "contrastive" and args.data_root is None:
        raise InputError(None, "the contrastive objective trains on a dataset with images", "--data-root")
    if args.width < hp.MIN_WIDTH:
        raise InputError(
            None,
            f"must be at least {hp.MIN_WIDTH}, got {args.width} (narrower networks crash torch's "
            "oneDNN backward on some CPUs)",
            "--width",
        )
    if args.objective == "coords" and args.descriptor_dim != 3:
        raise InputError(
            None, f"the coords objective regresses 3 coordinates, got {args.descriptor_dim}", "--descriptor-dim"
        )


def _check_start_arguments(args: TrainOptions) -> None:
    """The network a run starts from: --init-weights (segmentation: required) or --backbone-weights."""
    if args.objective == "segmentation":
        if args.init_weights is None:
            raise InputError(
                None,
                "the segmentation objective fine-tunes a trained network: give a descriptor "
                "checkpoint (e.g. bench/networks/descriptor_net.pt)",
                "--init-weights",
            )
        if not Path(args.init_weights).is_file():
            raise InputError(args.init_weights, "checkpoint not found", "--init-weights")
        if args.backbone_weights is not None:
            raise InputError(
                args.backbone_weights, "the segmentation objective starts from --init-weights", "--backbone-weights"
            )
        if not args.boundary_weight >= 0.0:
            raise InputError(None, f"must be >= 0, got {args.boundary_weight}", "--boundary-weight")
    elif args.init_weights is not None:
        if args.objective != "coords":
            raise InputError(
                args.init_weights,
                "only the segmentation and coords objectives start from a checkpoint",
                "--init-weights",
            )
        if not Path(args.init_weights).is_file():
            raise InputError(args.init_weights, "checkpoint not found", "--init-weights")
        if args.backbone_weights is not None:
            raise InputError(
                args.backbone_weights, "give --init-weights or --backbone-weights, not both", "--backbone-weights"
            )


def _check_data_arguments(args: TrainOptions) -> None:
    if args.frames_per_scene < 1:
        raise InputError(None, f"must be at least 1, got {args.frames_per_scene}", "--frames-per-scene")
    if (args.real_root is None) != (args.real_videos is None):
        raise InputError(None, "give --real-root and --real-videos together", "--real-videos")
    if args.real_root is not None:
        if args.objective not in STREAM_OBJECTIVES:
            raise InputError(
                args.real_root, "real frames are mixed into the coords / segmentation stream only", "--real-root"
            )
        if not 0.0 < args.real_fraction <= 1.0:
            raise InputError(None, f"must be in (0, 1], got {args.real_fraction}", "--real-fraction")
    if args.warmup_steps is not None and not 0 <= args.warmup_steps < args.steps:
        raise InputError(None, f"must be in [0, --steps), got {args.warmup_steps}", "--warmup-steps")
    if args.val_root is not None and not (Path(args.val_root) / "image_sets" / "keyframe.txt").is_file():
        raise InputError(
            Path(args.val_root) / "image_sets" / "keyframe.txt",
            "validation set not found (make one with `bench synth --out DIR --seed S`)",
            "--val-root",
        )


def _schedule(args: TrainOptions, lr: float):
    from refiner.abstraction.schedule import LRSchedule

    warmup = args.warmup_steps if args.warmup_steps is not None else round(hp.WARMUP_FRACTION * args.steps)
    return LRSchedule(kind=args.schedule, lr=lr, steps=args.steps, warmup_steps=warmup)


def _coords_source(args: TrainOptions, width: int, height: int, start: int):
    """(source(index) -> CoordSample, description, close()) of the stream objectives' (coords, segmentation)
    training stream, positioned at sample ``start`` (= step x batch on a resume)."""
    import functools

    from bench.coord_data import CoordinateSamples, MixedSamples, Prefetcher, RealFrameSamples, real_training_keys

    seed = args.effective_stream_seed()
    augment = None if args.no_augment else "default"
    factory = functools.partial(
        CoordinateSamples,
        seed,
        width,
        height,
        args.frames_per_scene,
        augment,
        antialias_prob=args.antialias_prob,
        appearance=args.appearance,
    )
    description = {
        "kind": "bench.synth.stream.SceneStream (unbounded, generated on the fly)",
        "stream_seed": seed,
        "frames_per_scene": args.frames_per_scene,
        "antialias_prob": args.antialias_prob,
        "appearance": args.appearance,
        "augmentation": None if args.no_augment else "refiner.abstraction.augment.AugmentConfig()",
        "data_workers": args.data_workers,
    }
    if args.real_root is not None:
        keys = real_training_keys(args.real_root, args.real_videos.split(","))
        real = functools.partial(RealFrameSamples, str(args.real_root), keys, seed, width, height, augment)
        factory = functools.partial(MixedSamples, factory, real, args.real_fraction, seed)
        description["real_frames"] = {
            "root": str(args.real_root),
            "videos": args.real_videos.split(","),
            "frames": len(keys),
            "fraction": args.real_fraction,
        }
    if args.data_workers == 0:
        return factory(), description, lambda: None
    source = Prefetcher(factory, start=start)
    return source, description, source.close


def write_validation_curve(validation: list[dict], path: Path) -> Path | None:
    """PNG of the validation records (coordinate error mm, foreground IoU, class IoU, boundary px) against the
    step, one panel per figure that any record has; None if ``validation`` is empty."""
    if not validation:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    steps = [v["step"] for v in validation]
    panels = [
        ("coord_error_mm_median", "median coordinate error (mm)"),
        ("iou", "foreground IoU"),
        ("iou_class", "class IoU (mean over objects)"),
        ("boundary_px", "mask boundary error (px, 640x480)"),
    ]
    panels = [p for p in panels if any(v.get(p[0]) is not None for v in validation)]
    fig, axes = plt.subplots(1, len(panels), figsize=(4.2 * len(panels), 3.3))
    for ax, (key, title) in zip(np.atleast_1d(axes), panels):
        ax.plot(steps, [np.nan if v.get(key) is None else v[key] for v in validation], marker="o", ms=3)
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("step")
        ax.grid(alpha=0.3)
    fig.suptitle("validation during bench train-descriptors", fontsize=10)
    fig.tight_layout()
    tmp = path.with_name(path.name + ".tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    os.replace(tmp, path)
    return path


def train_descriptors(args: TrainOptions) -> dict:
    """The command as a function: ``args`` holds the CLI's options (:meth:`TrainOptions.from_args`).

    Returns:
        the training record (also written to ``OUT/training.json``).
    """
    _check_arguments(args)
    import torch

    from refiner.abstraction.training import export_weights

    if args.device == "cuda" and not torch.cuda.is_available():
        raise InputError(None, "CUDA is not available in this torch build", "--device")
    torch.set_num_threads(max(1, args.threads))
    torch.manual_seed(args.seed)
    lr = args.effective_lr()
    width, height = args.resolution
    out = Path(args.out)
    trainer, dataset, held, split = _build_trainer(args, lr, width, height)
    run = _TrainingRun(args, trainer, dataset, split, lr, width, height)
    out.mkdir(parents=True, exist_ok=True)
    if args.resume:
        _resume(trainer, out / LAST)
    validate = _validator(run, out)
    domain = training_domain(dataset, run.stream, args.real_root, args.init_weights)
    extra = _checkpoint_extra(run, domain, validate)
    data_description, close_source = None, lambda: None
    if run.stream:  # started last: _run_steps stops its worker process however it ends
        trainer.source, data_description, close_source = _coords_source(
            args, width, height, start=trainer.step_count * args.batch
        )

    wall0 = _run_steps(args, trainer, validate, extra, out / LAST, close_source)
    final_validation = validate()
    trainer.save(out / LAST, extra)
    quality = trainer.evaluate([held(i) for i in range(args.eval_pairs)]) if held is not None else None
    exported = export_weights(trainer.state(extra), out / exported_name(args.objective))
    record = _training_record(run, _Outcome(data_description, quality, final_validation, exported, wall0))
    record["training_domain"] = domain
    if record["command"] is None:
        record["command"] = (
            "train_descriptors("
            + ", ".join(f"{k}={v!r}" for k, v in sorted(vars(args).items()) if not k.startswith("_"))
            + ")"
        )
    (out / RECORD).write_text(json.dumps(record, indent=2, default=str) + "\n")
    _log_summary(record, trainer, exported, out / RECORD)
    return record


@dataclass(frozen=True)
class _TrainingRun:
    """One training run as :func:`train_descriptors` sets it up: the options, the trainer (its ``net`` and
    ``config``), the training dataset and its ``(train_idx, held_idx)`` frame split (None for the stream
    objectives), the initial learning rate and the image size in pixels."""

    args: TrainOptions
    trainer: Any
    dataset: Any
    split: tuple[list[int], list[int]] | None
    lr: float
    width: int
    height: int

    @property
    def stream(self) -> bool:
        return self.args.objective in STREAM_OBJECTIVES


@dataclass(frozen=True)
class _Outcome:
    """What a finished (or stopped) run produced besides its trainer: the training stream's description (None:
    no stream), the held-out descriptor quality and the last validation (None: not measured), the exported
    checkpoint and the wall-clock start of this run (``time.time()``)."""

    data_description: dict | None
    quality: dict | None
    final_validation: dict | None
    exported: Path
    wall0: float


def _resume(trainer, last: Path) -> None:
    """Load the training state ``last`` into ``trainer`` (``--resume``); InputError naming it otherwise."""
    if not last.is_file():
        raise InputError(last, "nothing to resume", "--resume")
    try:
        trainer.load(last)
    except ValueError as err:
        raise InputError(last, str(err).removeprefix(f"{last}: "), "--resume") from None
    except Exception as exc:  # noqa: BLE001  (torch: RuntimeError, EOFError, UnpicklingError... on bad bytes)
        from bench.checkpoint import _reason

        raise InputError(
            last,
            f"damaged or not a training checkpoint ({_reason(exc, last)}); delete it to start over",
            "--resume",
        ) from None


def _validator(run: _TrainingRun, out: Path) -> Callable[[], dict | None]:
    """``validate()``: measure the network on ``--val-root`` once per step count, log the figures, append them
    to the trainer's validation list and redraw ``OUT/validation.png``; None without a validation set."""
    args, trainer = run.args, run.trainer
    validation = None
    if args.val_root is not None:
        from bench.coord_data import CoordinateValidation

        validation = CoordinateValidation(args.val_root, args.val_frames)

    def validate() -> dict | None:
        if validation is None:
            return None
        if trainer.validation and trainer.validation[-1]["step"] == trainer.step_count:
            return trainer.validation[-1]
        metrics = validation.evaluate(trainer.net, run.width, coords=args.objective == "coords", device=args.device)
        entry = {
            "step": trainer.step_count,
            "cpu_seconds": round(trainer.cpu_seconds + trainer.data_cpu_seconds, 1),
            **metrics,
        }
        trainer.validation.append(entry)
        err = entry["coord_error_mm_median"]
        log.log(
            NOTE,
            f"validation at step {trainer.step_count}: "
            + (f"coord error {err:.1f} mm, " if err is not None else "")
            + f"IoU {entry['iou']:.3f}, class IoU {entry['iou_class']:.3f}, object IoU (frame's classes) "
            f"{entry['iou_object_restricted']:.3f}, false foreground {entry['false_foreground']:.3f}, "
            f"boundary {entry['boundary_px']:.2f} px",
        )
        write_validation_curve(trainer.validation, out / CURVE)
        return entry

    return validate


def _checkpoint_extra(run: _TrainingRun, domain: str, validate: Callable[[], dict | None]) -> dict:
    """The fields every checkpoint of this run carries beside the weights; a segmentation fine-tune from step 0
    also validates its warm start (the curve's first point)."""
    args = run.args
    if args.objective == "segmentation":  # the fields of the shipped bench/networks/segmentation_net.pt
        extra = {
            "resolution": [run.width, run.height],
            "objective": args.objective,
            "init_weights": str(args.init_weights),
            "stream_seed": args.effective_stream_seed(),
            "training_domain": domain,
        }
        if run.trainer.step_count == 0:
            validate()
        return extra
    extra = {
        "resolution": [run.width, run.height],
        "class_names": _class_names(run.dataset),
        "objective": args.objective,
        "data_root": None if run.dataset is None else str(run.dataset.root),
        "seed": args.seed,
        "training_domain": domain,
    }
    if args.init_weights is not None:
        extra["init_weights"] = str(args.init_weights)
    return extra


def _log_summary(record: dict, trainer, exported: Path, record_path: Path) -> None:
    quality = record["descriptor_quality"]
    if quality is not None:
        log.info(
            f"descriptor quality: {quality['fraction']:.3f} of {quality['matches']} held-out matches within "
            f"{quality['match_within_px']:.0f} px ({quality['pairs']} pairs)"
        )
    log.info(
        f"steps {trainer.step_count}, CPU {trainer.cpu_seconds:.0f} s, "
        f"loss {record['final_loss_mean_last_50']['total']:.4f}; "
        f"wrote {exported} and {record_path}"
    )


def _class_names(dataset) -> list[str]:
    """The classes the network segments: the dataset's, or (stream objectives, no dataset) YCB-Video's 21."""
    if dataset is not None:
        return list(dataset.class_names)
    from bench.synth.dataset import YCBV_CLASSES

    return list(YCBV_CLASSES)


def _init_network(path: Path):
    """The network of the checkpoint ``path`` (``--init-weights``: an inference export or a training state;
    weights only, float32, train mode); InputError naming ``--init-weights`` when it is not a descriptor
    checkpoint of the YCB-Video classes (the stream's labels)."""
    from bench.synth.dataset import YCBV_CLASSES
    from refiner.abstraction.training import load_network

    try:
        net = load_network(path)
    except ValueError as err:  # a torch file, but not a descriptor checkpoint
        raise InputError(
            path, f"not a usable descriptor checkpoint ({str(err).removeprefix(f'{path}: ')})", "--init-weights"
        ) from None
    except (OSError, EOFError, RuntimeError, KeyError, TypeError, pickle.UnpicklingError) as err:
        reason = " ".join(str(err).split())  # one line (torch's unpickling errors span several)
        reason = reason if len(reason) <= 160 else reason[:157] + "..."
        raise InputError(
            path,
            f"not a usable descriptor checkpoint: torch cannot read it ({type(err).__name__}: {reason})",
            "--init-weights",
        ) from None
    classes = int(net.config["num_classes"])
    if classes != len(YCBV_CLASSES) + 1:
        raise InputError(
            path,
            f"segments {classes} classes; the training stream has the {len(YCBV_CLASSES)} "
            "YCB-Video classes + background",
            "--init-weights",
        )
    return net.train()


def _build_trainer(args: TrainOptions, lr: float, width: int, height: int):
    """The network and its trainer from the command's arguments.

    Returns:
        ``(trainer, dataset, held, split)``: a :class:`CoordinateTrainer` (coords) or a
        :class:`SegmentationTrainer` on ``--init-weights``' network (segmentation; for both the stream source
        is set later), or a :class:`DescriptorTrainer` on real-synthetic pairs (contrastive); the training
        dataset, the held-out pair sampler and the ``(train_idx, held_idx)`` frame positions (all three None for
        the stream objectives).
    """
    from refiner.abstraction.loss import LossConfig
    from refiner.abstraction.training import CoordinateTrainer, DescriptorTrainer, SegmentationTrainer, TrainConfig

    dataset = _training_set(args) if args.objective == "contrastive" else None
    net = _network(args, dataset)
    cfg = TrainConfig(
        lr=lr,
        weight_decay=args.weight_decay,
        pairs_per_step=args.batch,
        seed=args.seed,
        channels_last=args.device == "cpu",
        schedule=_schedule(args, lr),
        loss=LossConfig(
            margin=args.margin, non_matches_per_match=args.non_matches, non_match_scope=args.non_match_scope
        ),
    )
    held = split = None
    if args.objective == "coords":
        trainer = CoordinateTrainer(net, None, cfg, device=args.device)
    elif args.objective == "segmentation":
        trainer = SegmentationTrainer(net, None, cfg, device=args.device, boundary_weight=args.boundary_weight)
    else:
        from refiner.abstraction.pairs import PairConfig, PairSampler, dataset_meshes

        train_idx, held_idx = _split_frames(len(dataset))
        pair_cfg = PairConfig(
            width=width, height=height, num_matches=args.num_matches, antialias_prob=args.antialias_prob
        )
        mesh_for = dataset_meshes(dataset)
        source = PairSampler(dataset, mesh_for, train_idx, seed=args.seed, config=pair_cfg)
        held = PairSampler(dataset, mesh_for, held_idx, seed=args.seed + 7919, config=pair_cfg)
        trainer = DescriptorTrainer(net, source, cfg, device=args.device)
        split = (train_idx, held_idx)
    return trainer, dataset, held, split


def _training_set(args: TrainOptions):
    """The contrastive objective's dataset with images; InputError when it lists no frames or has no images."""
    from bench.datasets.ycbv_train import open_training_set

    dataset = open_training_set(args.data_root, args.keyframes)  # a full YCB-Video copy: train.txt + data_syn
    if len(dataset) == 0:
        raise InputError(dataset.root / "image_sets", "no frames listed", "keyframes")
    first = dataset.frame(0)
    if not first.has_images():
        raise InputError(first.color_path, "training needs colour, depth and label images", "color")
    return dataset


def _network(args: TrainOptions, dataset):
    """The network to train: ``--init-weights``' (fine-tune), else a new one, its encoder from
    ``--backbone-weights`` when given."""
    from refiner.abstraction.network import DescriptorNet
    from refiner.abstraction.resnet import load_backbone_weights

    if args.init_weights is not None:  # segmentation (always) or coords: fine-tune a trained network
        net = _init_network(args.init_weights)
        if args.objective == "coords" and int(net.config["descriptor_dim"]) != 3:
            raise InputError(
                args.init_weights,
                f"outputs {net.config['descriptor_dim']} channels; the coords objective regresses 3 coordinates",
                "--init-weights",
            )
    else:
        net = DescriptorNet(
            descriptor_dim=args.descriptor_dim,
            num_classes=len(_class_names(dataset)) + 1,
            depth=args.depth,
            width=args.width,
        )
    if args.backbone_weights is not None:
        try:
            load_backbone_weights(net.encoder, args.backbone_weights)
        except (KeyError, ValueError, RuntimeError, OSError) as err:
            raise InputError(args.backbone_weights, str(err), "--backbone-weights") from None
    return net


SHOWN_TERMS = {
    "contrastive": ("match", "non_match"),
    "coords": ("coords", "segmentation"),
    "segmentation": ("segmentation", "boundary"),
}
"""Loss terms shown in the progress bar beside the mean total, per objective."""


def _run_steps(args: TrainOptions, trainer, validate, extra: dict, last: Path, close_source) -> float:
    """Train until ``--steps`` (or ``--max-minutes``, or SIGTERM: then save and exit 128 + signal), saving
    ``last`` every ``--save-every`` steps and every ``--save-every-minutes``; ``close_source()`` stops the
    training stream's worker at the end. Returns the wall-clock start (``time.time()``)."""
    from tqdm import tqdm

    stop_signal: list[int] = []  # SIGTERM: finish the current step, save last.pt, exit 128 + signal
    previous_handler = _catch_sigterm(stop_signal)
    bar = tqdm(
        total=args.steps,
        initial=trainer.step_count,
        desc="train-descriptors",
        unit="step",
        disable=args.no_progress,
        dynamic_ncols=True,
    )
    wall0 = last_save = time.time()
    try:
        while trainer.step_count < args.steps:
            if stop_signal:
                log.warning(f"stopping at step {trainer.step_count}: SIGTERM (saved {last}; continue with --resume)")
                break
            if args.max_minutes is not None and time.time() - wall0 > 60.0 * args.max_minutes:
                log.warning(f"stopping at step {trainer.step_count}: --max-minutes {args.max_minutes} reached")
                break
            terms = trainer.step()
            bar.update(1)
            recent = trainer.history[-50:]
            shown = SHOWN_TERMS[trainer.objective]
            bar.set_postfix(
                loss=f"{sum(h['total'] for h in recent) / len(recent):.3f}",
                **{k: f"{terms[k]:.3f}" for k in shown},
                lr=f"{terms['lr']:.1e}",
            )
            timed = args.save_every_minutes is not None and time.time() - last_save > 60.0 * args.save_every_minutes
            if timed:
                validate()
            if trainer.step_count % args.save_every == 0 or timed:
                trainer.save(last, extra)
                last_save = time.time()
    finally:
        bar.close()
        close_source()
        trainer.save(last, extra)
        if previous_handler is not None:
            signal.signal(signal.SIGTERM, previous_handler)
    if stop_signal:
        raise SystemExit(128 + stop_signal[0])
    return wall0


def training_domain(dataset, stream: bool, real_root=None, init_weights=None) -> str:
    """The ``training_domain`` a network trained here records (:data:`refiner.training_defaults.TRAINING_DOMAINS`):
    the images it has seen, in this run and before it. The stream is ``synthetic``, plus ``real`` when
    ``--real-root`` mixes real frames into it; a synthetic dataset (``arc6d_synth.json``) is ``synthetic``, a
    real dataset's frames paired with synthetic renders (the contrastive objective) ``synthetic+real``; a
    network fine-tuned from ``--init-weights`` adds that checkpoint's domain."""
    from refiner.abstraction.training import checkpoint_training_domain
    from refiner.training_defaults import DOMAIN_REAL, DOMAIN_SYNTHETIC, domain_union

    seen = {DOMAIN_SYNTHETIC}
    if (stream and real_root is not None) or not (stream or dataset is None or getattr(dataset, "synthetic", True)):
        seen.add(DOMAIN_REAL)
    if init_weights is not None:
        try:
            seen.update(checkpoint_training_domain(init_weights).split("+"))
        except (ValueError, OSError, RuntimeError, EOFError, pickle.UnpicklingError) as err:
            raise InputError(init_weights, str(err), "--init-weights") from None
    return domain_union(*seen)


def _training_record(run: _TrainingRun, outcome: _Outcome) -> dict:
    """The ``training.json`` record of a finished (or stopped) training run."""
    import torch

    from data_manifests import file_sha256

    exported = outcome.exported
    return {
        **_data_fields(run, outcome),
        "network": dict(run.trainer.net.config),
        "resolution": [run.width, run.height],
        **_optimiser_fields(run),
        **_cost_fields(run, outcome.wall0),
        **_quality_fields(run, outcome),
        "checkpoint": exported.name,
        "checkpoint_sha256": file_sha256(exported),
        "torch": torch.__version__,
        "python": platform.python_version(),
        "machine": platform.machine(),
    }


def _data_fields(run: _TrainingRun, outcome: _Outcome) -> dict:
    """The record's command, status and what the network was trained on."""
    from data_manifests import file_sha256

    args, trainer, dataset = run.args, run.trainer, run.dataset
    train_idx, held_idx = run.split if run.split is not None else (None, None)
    finished = trainer.step_count >= args.steps
    return {
        "command": "bench train-descriptors " + " ".join(shlex.quote(a) for a in sys.argv[2:])
        if len(sys.argv) > 1 and sys.argv[1] == "train-descriptors"
        else None,
        "objective": args.objective,
        "status": "finished"
        if finished
        else f"stopped at step {trainer.step_count} of {args.steps} (--max-minutes); continue with --resume",
        "data_root": None if dataset is None else str(dataset.root),
        "data_generator": None if dataset is None else _synth_description(dataset.root),
        "training_stream": outcome.data_description,
        "samples_seen": trainer.step_count * args.batch if args.objective in STREAM_OBJECTIVES else None,
        "init_weights": None
        if args.init_weights is None
        else {"path": str(args.init_weights), "sha256": file_sha256(Path(args.init_weights))},
        "boundary_weight": args.boundary_weight if args.objective == "segmentation" else None,
        "frames": None
        if dataset is None
        else {
            "train": len(train_idx),
            "held_out": len(held_idx),
            "held_out_rule": f"index % {HELD_OUT_EVERY} == {HELD_OUT_EVERY - 1}",
        },
    }


def _optimiser_fields(run: _TrainingRun) -> dict:
    """The record's seed, steps and optimiser and loss settings."""
    args = run.args
    return {
        "seed": args.seed,
        "steps": run.trainer.step_count,
        "steps_requested": args.steps,
        "batch": args.batch,
        "lr": run.lr,
        "schedule": run.trainer.config.schedule.to_dict(),
        "weight_decay": args.weight_decay,
        "margin": args.margin,
        "non_match_scope": args.non_match_scope,
        "non_matches_per_match": args.non_matches,
        "num_matches": args.num_matches,
        "antialias_prob": args.antialias_prob,
    }


def _cost_fields(run: _TrainingRun, wall0: float) -> dict:
    """The record's threads, environment, device and the time the run took."""
    args, trainer = run.args, run.trainer
    return {
        "threads": args.threads,
        "environment": {
            k: os.environ[k] for k in ("LP_NUM_THREADS", "OMP_WAIT_POLICY", "OMP_NUM_THREADS") if k in os.environ
        },
        "device": args.device,
        "cpu_seconds": round(trainer.cpu_seconds, 1),
        "data_worker_cpu_seconds": round(trainer.data_cpu_seconds, 1),
        "cpu_seconds_total": round(trainer.cpu_seconds + trainer.data_cpu_seconds, 1),
        "cpu_seconds_note": "cpu_seconds: the trainer process's time in step() (with --data-workers 0 the stream "
        "is rendered there); data_worker_cpu_seconds: the stream's worker process",
        "wall_seconds_this_run": round(time.time() - wall0, 1),
    }


def _quality_fields(run: _TrainingRun, outcome: _Outcome) -> dict:
    """The record's final loss, descriptor quality and validation figures."""
    args, trainer = run.args, run.trainer
    recent = trainer.history[-50:]
    return {
        "final_loss_mean_last_50": {k: sum(h[k] for h in recent) / len(recent) for k in recent[-1]},
        "descriptor_quality": outcome.quality,
        "validation_root": None if args.val_root is None else str(Path(args.val_root).resolve()),
        "validation_final": outcome.final_validation,
        "validation": trainer.validation,
        "validation_curve": CURVE if trainer.validation else None,
    }


def main(args: argparse.Namespace) -> int:
    from bench.runner.lock import run_lock

    options = TrainOptions.from_args(args)
    _check_arguments(options)
    with run_lock(Path(options.out), command="train-descriptors"):  # one training per --out
        record = train_descriptors(options)
    return 0 if math.isfinite(record["final_loss_mean_last_50"]["total"]) else 1
