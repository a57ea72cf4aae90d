"""Descriptor-network speed on CPU: inference ms at 640x480 and training-step ms, threads set explicitly.

    python benchmarks/bm_abstraction.py [--threads 1] [--repeats 3]

Rows: full model (ResNet-34, width 64) in fp32, fp32 channels_last and bf16 autocast (channels_last);
the small synthetic-benchmark model (ResNet-18, width 16) in fp32 channels_last; one training step
(forward A+B, loss, backward, Adam) of the small model at 320x240 on a synthetic pair. Median of
``--repeats`` after one warm-up; ratios are against full-model fp32 in the same run.
"""
from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch

from refiner.abstraction.loss import LossConfig
from refiner.abstraction.network import DescriptorNet
from refiner.abstraction.training import DescriptorTrainer, TrainConfig, TrainingPair


def _time_ms(fn, repeats: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(1000.0 * (time.perf_counter() - t0))
    return statistics.median(times)


def inference_ms(net: DescriptorNet, x: torch.Tensor, repeats: int, channels_last: bool, bf16: bool) -> float:
    net = net.eval()
    if channels_last:
        net = net.to(memory_format=torch.channels_last)
        x = x.contiguous(memory_format=torch.channels_last)

    @torch.inference_mode()
    def run():
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            net(x)

    return _time_ms(run, repeats)


def toy_pair(width: int, height: int, seed: int = 0) -> TrainingPair:
    rng = np.random.default_rng(seed)
    label = np.zeros((height, width), np.int64)
    label[height // 4 : 3 * height // 4, width // 4 : 3 * width // 4] = 1
    ys, xs = np.nonzero(label)
    pick = rng.choice(len(xs), 1000, replace=False)
    uv = np.stack([xs[pick], ys[pick]], 1).astype(np.int64)
    rgb = rng.integers(0, 256, (height, width, 3), dtype=np.uint8)
    return TrainingPair(rgb, label, rgb.copy(), label.copy(), uv, uv.copy())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    x = torch.randn(1, 3, 480, 640)
    full = DescriptorNet(depth=34, width=64)
    small = DescriptorNet(depth=18, width=16)
    rows = [
        ("full ResNet-34/64 fp32", inference_ms(full, x, args.repeats, False, False)),
        ("full ResNet-34/64 fp32 channels_last", inference_ms(full, x, args.repeats, True, False)),
        ("full ResNet-34/64 bf16 autocast channels_last", inference_ms(full, x, args.repeats, True, True)),
        ("small ResNet-18/16 fp32 channels_last", inference_ms(small, x, args.repeats, True, False)),
    ]
    pair = toy_pair(320, 240)
    trainer = DescriptorTrainer(DescriptorNet(depth=18, width=16), lambda i: pair,
                                TrainConfig(loss=LossConfig(non_matches_per_match=150)))
    step_ms = _time_ms(trainer.step, args.repeats)
    base = rows[0][1]
    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}, repeats {args.repeats} (median)")
    print(f"{'inference at 640x480, batch 1':48s} {'ms':>9s} {'vs fp32':>8s}")
    for name, ms in rows:
        print(f"{name:48s} {ms:9.1f} {base / ms:7.2f}x")
    print(f"{'training step, small model, 320x240 pair':48s} {step_ms:9.1f}")


if __name__ == "__main__":
    main()
