"""Train the ``segmentation`` objective: the observed label map of the learned abstraction (issue 10, item 2).

A :class:`refiner.abstraction.training.SegmentationTrainer` on the unbounded synthetic stream of the coords
objective (``bench.coord_data.CoordinateSamples``, appearance augmentation on), warm-started from a descriptor
checkpoint's weights (``--init-weights``), boundary-weighted cross-entropy, warm-up + cosine learning rate,
exact resume (``--resume``: weights, optimiser, RNG, step; the stream is a function of the step), ``--max-minutes``.
Writes ``OUT/last.pt`` (training state), ``OUT/segmentation_net.pt`` (inference checkpoint) and
``OUT/training.json`` (command, CPU seconds, validation log) and ``OUT/validation.png`` at every save. Example::

    LP_NUM_THREADS=1 python3 scripts/train_segmentation.py --out train_seg \
        --init-weights results/descriptors/descriptor_net.pt --steps 4000 --val-root /tmp/val31 --max-minutes 100
"""
from __future__ import annotations

import argparse
import functools
import json
import os
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--init-weights", type=Path, required=True, help="descriptor checkpoint to start from")
    ap.add_argument("--steps", type=int, default=4000)
    ap.add_argument("--batch", type=int, default=4)
    ap.add_argument("--lr", type=float, default=3e-4)
    ap.add_argument("--warmup-steps", type=int, default=100)
    ap.add_argument("--boundary-weight", type=float, default=4.0)
    ap.add_argument("--stream-seed", type=int, default=2000)
    ap.add_argument("--frames-per-scene", type=int, default=8)
    ap.add_argument("--resolution", default="320x240")
    ap.add_argument("--val-root", type=Path, default=None)
    ap.add_argument("--val-frames", type=int, default=None)
    ap.add_argument("--save-every-minutes", type=float, default=5.0)
    ap.add_argument("--max-minutes", type=float, default=None)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--resume", action="store_true")
    args = ap.parse_args()

    import torch

    from bench.coord_data import CoordinateSamples, CoordinateValidation, Prefetcher
    from bench.train import write_validation_curve
    from refiner.abstraction.schedule import LRSchedule
    from refiner.abstraction.training import SegmentationTrainer, TrainConfig, export_weights, load_network

    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    width, height = (int(v) for v in args.resolution.lower().split("x"))
    net = load_network(args.init_weights).train()
    cfg = TrainConfig(lr=args.lr, pairs_per_step=args.batch, seed=0,
                      schedule=LRSchedule(kind="cosine", lr=args.lr, steps=args.steps, warmup_steps=args.warmup_steps))
    trainer = SegmentationTrainer(net, None, cfg, boundary_weight=args.boundary_weight)
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    last = out / "last.pt"
    if args.resume:
        trainer.load(last)
    factory = functools.partial(CoordinateSamples, args.stream_seed, width, height, args.frames_per_scene, "default",
                                antialias_prob=0.25)
    source = Prefetcher(factory, start=trainer.step_count * args.batch)
    trainer.source = source
    validation = CoordinateValidation(args.val_root, args.val_frames) if args.val_root else None
    extra = {"resolution": [width, height], "objective": "segmentation", "init_weights": str(args.init_weights),
             "stream_seed": args.stream_seed}
    previous = json.loads((out / "training.json").read_text()).get("phases", []) if args.resume and \
        (out / "training.json").is_file() else []

    def save() -> None:
        if validation is not None and not (trainer.validation and trainer.validation[-1]["step"] == trainer.step_count):
            m = validation.evaluate(trainer.net, width, coords=False)
            trainer.validation.append({"step": trainer.step_count,
                                       "cpu_seconds": round(trainer.cpu_seconds + trainer.data_cpu_seconds, 1), **m})
            print(f"validation at step {trainer.step_count}: IoU {m['iou']:.3f}, class IoU {m['iou_class']:.3f}, "
                  f"boundary {m['boundary_px']:.2f} px", file=sys.stderr, flush=True)
        trainer.save(last, extra)
        write_validation_curve(trainer.validation, out / "validation.png")
        export_weights(trainer.state(extra), out / "segmentation_net.pt")
        recent = trainer.history[-100:]
        record = {"command": " ".join([Path(sys.executable).name, *sys.argv]), "step": trainer.step_count,
                  "steps": args.steps, "batch": args.batch, "samples_seen": trainer.step_count * args.batch,
                  "cpu_seconds_trainer": round(trainer.cpu_seconds, 1),
                  "cpu_seconds_data": round(trainer.data_cpu_seconds, 1),
                  "cpu_seconds_total": round(trainer.cpu_seconds + trainer.data_cpu_seconds, 1),
                  "loss_last_100": {k: sum(h[k] for h in recent) / len(recent) for k in recent[0]} if recent else None,
                  "schedule": cfg.schedule.to_dict(), "boundary_weight": args.boundary_weight,
                  "stream": {"seed": args.stream_seed, "frames_per_scene": args.frames_per_scene,
                             "resolution": [width, height], "augmentation": "AugmentConfig()", "antialias_prob": 0.25},
                  "validation_root": None if args.val_root is None else str(args.val_root),
                  "validation": trainer.validation, "phases": previous + [{"end_step": trainer.step_count,
                                                                           "command": " ".join(sys.argv[1:])}]}
        tmp = out / "training.json.tmp"
        tmp.write_text(json.dumps(record, indent=1) + "\n")
        os.replace(tmp, out / "training.json")

    t0 = last_save = time.time()
    try:
        if trainer.step_count == 0:
            save()          # the warm start's validation, the curve's first point
        while trainer.step_count < args.steps:
            if args.max_minutes is not None and time.time() - t0 > 60 * args.max_minutes:
                print(f"stopping at step {trainer.step_count}: --max-minutes reached", file=sys.stderr)
                break
            terms = trainer.step()
            if trainer.step_count % 25 == 0:
                print(f"step {trainer.step_count} loss {terms['total']:.4f} seg {terms['segmentation']:.4f} "
                      f"boundary {terms['boundary']:.4f} lr {terms['lr']:.2e}", file=sys.stderr, flush=True)
            if time.time() - last_save > 60 * args.save_every_minutes:
                save()
                last_save = time.time()
        save()
    finally:
        source.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
