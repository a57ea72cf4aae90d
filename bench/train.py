"""``bench train-descriptors``: train the dense-descriptor network on real-synthetic pairs (paper Sec. III).

Frame A comes from a pose-annotated YCB-Video-layout dataset with images (e.g. ``bench synth --split train``);
B is rendered on the fly. Writes ``OUT/last.pt`` (resumable training state, atomic), ``OUT/descriptor_net.pt``
(inference weights for :class:`refiner.abstraction.LearnedAbstraction`) and ``OUT/training.json``.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import platform
import shlex
import signal
import sys
import threading
import time
from pathlib import Path

from bench.errors import InputError

HELD_OUT_EVERY = 10          # every 10th frame (index % 10 == 9) is held out for the descriptor-quality figure
LAST = "last.pt"
EXPORTED = "descriptor_net.pt"
RECORD = "training.json"


def parse_resolution(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise InputError(None, f"expected WIDTHxHEIGHT, got {text!r}", "--resolution") from None
    if w < 32 or h < 32:
        raise InputError(None, f"resolution must be at least 32x32, got {text!r}", "--resolution")
    return w, h


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data-root", required=True, type=Path, help="YCB-Video-layout dataset with images")
    parser.add_argument("--out", required=True, type=Path, help="checkpoint folder (created)")
    parser.add_argument("--keyframes", type=Path, default=None, help="frame list (default image_sets/keyframe.txt)")
    parser.add_argument("--steps", type=int, default=1000, help="optimiser steps in total (default 1000)")
    parser.add_argument("--batch", type=int, default=1, help="pairs per step (default 1, as in the paper)")
    parser.add_argument("--lr", type=float, default=1e-4, help="Adam learning rate (default 1e-4)")
    parser.add_argument("--weight-decay", type=float, default=1e-4, help="Adam weight decay (default 1e-4)")
    parser.add_argument("--width", type=int, default=64, help="ResNet base width (64 = standard; 16 = small)")
    parser.add_argument("--depth", type=int, default=34, choices=[18, 34], help="ResNet depth (default 34)")
    parser.add_argument("--descriptor-dim", type=int, default=3, help="descriptor channels D (default 3)")
    parser.add_argument("--resolution", type=parse_resolution, default=(320, 240), help="WIDTHxHEIGHT (default 320x240)")
    parser.add_argument("--num-matches", type=int, default=1000, help="pixels sampled in A's masks per pair")
    parser.add_argument("--antialias-prob", type=float, default=1.0,
                        help="probability that a synthetic B frame gets 4x MSAA (default 1; 0 makes pair generation ~2.3x "
                             "faster on llvmpipe)")
    parser.add_argument("--non-matches", type=int, default=150, help="non-matches per match (default 150)")
    parser.add_argument("--non-match-scope", choices=("scene", "object"), default="scene",  # loss.NON_MATCH_SCOPES
                        # (not imported here: the loss module pulls torch into argument parsing)
                        help="where a match's non-matches are drawn in B: any object pixel (scene, default) or only "
                             "the match's own object (object)")
    parser.add_argument("--margin", type=float, default=0.5, help="contrastive margin M (default 0.5)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the pairs, initial weights and sampling")
    parser.add_argument("--backbone-weights", type=Path, default=None, help="torchvision ResNet state dict")
    parser.add_argument("--device", default="cpu", choices=["cpu", "cuda"], help="torch device (default cpu)")
    parser.add_argument("--threads", type=int, default=2, help="torch CPU threads (default 2)")
    parser.add_argument("--max-minutes", type=float, default=None,
                        help="stop (and save, evaluate, export) after this much wall time in this run")
    parser.add_argument("--save-every", type=int, default=100, help="checkpoint every N steps (default 100)")
    parser.add_argument("--eval-pairs", type=int, default=20, help="held-out pairs for the quality figure")
    parser.add_argument("--resume", action="store_true", help="continue from OUT/last.pt")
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


def train_descriptors(args: argparse.Namespace) -> dict:
    """The command as a function (same arguments as the CLI); returns the training record."""
    if args.steps < 1:
        raise InputError(None, f"must be at least 1, got {args.steps}", "--steps")
    if not 0.0 <= args.antialias_prob <= 1.0:
        raise InputError(None, f"must be a probability in [0, 1], got {args.antialias_prob}", "--antialias-prob")
    import torch
    from tqdm import tqdm

    from bench.datasets import YCBVideo
    from refiner.abstraction.loss import LossConfig
    from refiner.abstraction.network import DescriptorNet
    from refiner.abstraction.pairs import PairConfig, PairSampler, dataset_meshes
    from refiner.abstraction.resnet import load_backbone_weights
    from refiner.abstraction.training import DescriptorTrainer, TrainConfig, export_weights
    from data_manifests import file_sha256

    if args.device == "cuda" and not torch.cuda.is_available():
        raise InputError(None, "CUDA is not available in this torch build", "--device")
    torch.set_num_threads(max(1, args.threads))
    torch.manual_seed(args.seed)
    dataset = YCBVideo(args.data_root, args.keyframes)
    if len(dataset) == 0:
        raise InputError(dataset.root / "image_sets", "no frames listed", "keyframes")
    first = dataset.frame(0)
    if not first.has_images():
        raise InputError(first.color_path, "training needs colour, depth and label images", "color")
    train_idx, held_idx = _split_frames(len(dataset))
    width, height = args.resolution
    pair_cfg = PairConfig(width=width, height=height, num_matches=args.num_matches,
                          antialias_prob=args.antialias_prob)
    mesh_for = dataset_meshes(dataset)
    source = PairSampler(dataset, mesh_for, train_idx, seed=args.seed, config=pair_cfg)
    held = PairSampler(dataset, mesh_for, held_idx, seed=args.seed + 7919, config=pair_cfg)

    net = DescriptorNet(descriptor_dim=args.descriptor_dim, num_classes=len(dataset.class_names) + 1,
                        depth=args.depth, width=args.width)
    if args.backbone_weights is not None:
        try:
            load_backbone_weights(net.encoder, args.backbone_weights)
        except (KeyError, ValueError, RuntimeError, OSError) as err:
            raise InputError(args.backbone_weights, str(err), "--backbone-weights") from None
    cfg = TrainConfig(lr=args.lr, weight_decay=args.weight_decay, pairs_per_step=args.batch, seed=args.seed,
                      channels_last=args.device == "cpu",
                      loss=LossConfig(margin=args.margin, non_matches_per_match=args.non_matches,
                                      non_match_scope=args.non_match_scope))
    trainer = DescriptorTrainer(net, source, cfg, device=args.device)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    last = out / LAST
    if args.resume:
        if not last.is_file():
            raise InputError(last, "nothing to resume", "--resume")
        try:
            trainer.load(last)
        except ValueError as err:
            raise InputError(last, str(err), "--resume") from None
    extra = {"resolution": [width, height], "class_names": list(dataset.class_names),
             "data_root": str(dataset.root), "seed": args.seed}

    stop_signal: list[int] = []           # SIGTERM: finish the current step, save last.pt, exit 128 + signal
    previous_handler = _catch_sigterm(stop_signal)
    bar = tqdm(total=args.steps, initial=trainer.step_count, desc="train-descriptors", unit="step",
               disable=args.no_progress, dynamic_ncols=True)
    wall0 = time.time()
    try:
        while trainer.step_count < args.steps:
            if stop_signal:
                print(f"stopping at step {trainer.step_count}: SIGTERM (saved {last}; continue with --resume)",
                      file=sys.stderr)
                break
            if args.max_minutes is not None and time.time() - wall0 > 60.0 * args.max_minutes:
                print(f"stopping at step {trainer.step_count}: --max-minutes {args.max_minutes} reached", file=sys.stderr)
                break
            terms = trainer.step()
            bar.update(1)
            recent = trainer.history[-50:]
            bar.set_postfix(loss=f"{sum(h['total'] for h in recent) / len(recent):.3f}",
                            pos=f"{terms['match']:.3f}", neg=f"{terms['non_match']:.3f}")
            if trainer.step_count % args.save_every == 0:
                trainer.save(last, extra)
    finally:
        bar.close()
        trainer.save(last, extra)
        if previous_handler is not None:
            signal.signal(signal.SIGTERM, previous_handler)
    if stop_signal:
        raise SystemExit(128 + stop_signal[0])
    quality = trainer.evaluate([held(i) for i in range(args.eval_pairs)])
    exported = export_weights(trainer.state(extra), out / EXPORTED)
    recent = trainer.history[-50:]
    record = {
        "command": "bench train-descriptors " + " ".join(shlex.quote(a) for a in sys.argv[2:])
        if len(sys.argv) > 1 and sys.argv[1] == "train-descriptors" else None,
        "data_root": str(dataset.root),
        "data_generator": _synth_description(dataset.root),
        "frames": {"train": len(train_idx), "held_out": len(held_idx), "held_out_rule": f"index % {HELD_OUT_EVERY} == {HELD_OUT_EVERY - 1}"},
        "network": dict(net.config),
        "resolution": [width, height],
        "seed": args.seed, "steps": trainer.step_count, "steps_requested": args.steps, "batch": args.batch, "lr": args.lr,
        "weight_decay": args.weight_decay, "margin": args.margin, "non_match_scope": args.non_match_scope,
        "non_matches_per_match": args.non_matches,
        "num_matches": args.num_matches, "antialias_prob": args.antialias_prob, "threads": args.threads,
        "environment": {k: os.environ[k] for k in ("LP_NUM_THREADS", "OMP_WAIT_POLICY", "OMP_NUM_THREADS") if k in os.environ}, "device": args.device,
        "cpu_seconds": round(trainer.cpu_seconds, 1), "wall_seconds_this_run": round(time.time() - wall0, 1),
        "final_loss_mean_last_50": {k: sum(h[k] for h in recent) / len(recent) for k in recent[-1]},
        "descriptor_quality": quality,
        "checkpoint": exported.name, "checkpoint_sha256": file_sha256(exported),
        "torch": torch.__version__, "python": platform.python_version(), "machine": platform.machine(),
    }
    if record["command"] is None:
        record["command"] = "train_descriptors(" + ", ".join(f"{k}={v!r}" for k, v in sorted(vars(args).items())
                                                             if not k.startswith("_")) + ")"
    (out / RECORD).write_text(json.dumps(record, indent=2, default=str) + "\n")
    print(f"descriptor quality: {quality['fraction']:.3f} of {quality['matches']} held-out matches within "
          f"{quality['match_within_px']:.0f} px ({quality['pairs']} pairs)")
    print(f"steps {trainer.step_count}, CPU {trainer.cpu_seconds:.0f} s, loss {record['final_loss_mean_last_50']['total']:.4f}; "
          f"wrote {exported} and {out / RECORD}")
    return record


def main(args: argparse.Namespace) -> int:
    record = train_descriptors(args)
    return 0 if math.isfinite(record["final_loss_mean_last_50"]["total"]) else 1
