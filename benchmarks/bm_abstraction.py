"""Descriptor-network speed on CPU: inference ms at 640x480 and training-step ms, threads set explicitly.

    python benchmarks/bm_abstraction.py [--threads 1] [--repeats 3] [--device cpu|cuda] [--keyframe]

Rows: full model (ResNet-34, width 64) in fp32, fp32 channels_last and bf16 autocast (channels_last);
the small synthetic-benchmark model (ResNet-18, width 16) in fp32 channels_last; one training step
(forward A+B, loss, backward, Adam) of the small model at 320x240 on a synthetic pair. Median of
``--repeats`` after one warm-up; ratios are against full-model fp32 in the same run.

``--device cuda``: the same rows on the GPU (bf16 through ``torch.autocast("cuda")``, synchronised before every
timestamp), plus the small model in bf16 and each bf16 row's ||bf16 - fp32|| / ||fp32|| of the descriptors.
``--keyframe`` (on by default with cuda): the shipped pipeline's keyframe pass, ``LearnedAbstraction.predict``
with the shipped ``bench/networks/{descriptor,segmentation}_net.pt`` on a synth-mini colour frame, fp32 and bf16.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np
import torch

from refiner.abstraction.loss import LossConfig
from refiner.abstraction.network import DescriptorNet
from refiner.abstraction.training import DescriptorTrainer, TrainConfig, TrainingPair

REPO = Path(__file__).resolve().parents[1]


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _time_ms(fn, repeats: int, device: torch.device = torch.device("cpu")) -> float:
    fn()  # warm-up
    _sync(device)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        _sync(device)
        times.append(1000.0 * (time.perf_counter() - t0))
    return statistics.median(times)


def inference_ms(net: DescriptorNet, x: torch.Tensor, repeats: int, channels_last: bool, bf16: bool) -> float:
    net = net.eval()
    if channels_last:
        net = net.to(memory_format=torch.channels_last)
        x = x.contiguous(memory_format=torch.channels_last)

    @torch.inference_mode()
    def run():
        with torch.autocast(x.device.type, dtype=torch.bfloat16, enabled=bf16):
            net(x)

    return _time_ms(run, repeats, x.device)


@torch.inference_mode()
def descriptors(net: DescriptorNet, x: torch.Tensor, bf16: bool) -> torch.Tensor:
    """The descriptors of one (untimed) channels_last pass, float32."""
    with torch.autocast(x.device.type, dtype=torch.bfloat16, enabled=bf16):
        return net.eval()(x.contiguous(memory_format=torch.channels_last))[0].float()


def _rel(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a.float() - b.float()).norm() / b.float().norm())


def keyframe_rows(device: torch.device, repeats: int) -> list[str]:
    """The shipped pipeline's keyframe pass (descriptor + segmentation networks, no GrabCut) fp32 vs bf16."""
    from bench.atomic import default_cache_dir
    from bench.paths import NETWORKS_DIR
    from bench.synth import DEFAULT_DATASET_NAME
    from refiner.abstraction import LearnedAbstraction

    ckpt = NETWORKS_DIR
    frame = default_cache_dir() / DEFAULT_DATASET_NAME / "data" / "9048" / "000001-color.png"
    if frame.is_file():
        import cv2

        rgb, source = cv2.cvtColor(cv2.imread(str(frame)), cv2.COLOR_BGR2RGB), f"synth-mini {frame.name}"
    else:
        rgb, source = np.random.default_rng(0).integers(0, 256, (480, 640, 3), dtype=np.uint8), "random image"
    net = LearnedAbstraction(
        ckpt / "descriptor_net.pt", device=str(device), segmentation_checkpoint=ckpt / "segmentation_net.pt"
    )
    res = {}

    def run(bf16: bool):
        with torch.autocast(device.type, dtype=torch.bfloat16, enabled=bf16):
            res[bf16] = net.predict(rgb)

    ms = {bf16: _time_ms(lambda: run(bf16), repeats, device) for bf16 in (False, True)}
    (a32, l32), (a16, l16) = res[False], res[True]
    agree = float((l16 == l32).float().mean()) * 100
    return [
        f"keyframe pass, shipped nets ({source}, {rgb.shape[1]}x{rgb.shape[0]}, widths "
        f"{net.network_width_px}/{net.segmentation_width_px} px): fp32 {ms[False]:.1f} ms, bf16 autocast "
        f"{ms[True]:.1f} ms ({ms[False] / ms[True]:.2f}x); A_obs rel. diff {_rel(a16, a32):.2e}, "
        f"labels agree {agree:.2f} %"
    ]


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
    ap.add_argument("--device", default="cpu", help="cpu (default) or cuda[:N]")
    ap.add_argument(
        "--keyframe",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="time the shipped nets' keyframe pass too (default: with cuda only)",
    )
    args = ap.parse_args()
    device = torch.device(args.device)
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    x = torch.randn(1, 3, 480, 640).to(device)
    full = DescriptorNet(depth=34, width=64).to(device)
    small = DescriptorNet(depth=18, width=16).to(device)
    rows = [
        ("full ResNet-34/64 fp32", inference_ms(full, x, args.repeats, False, False)),
        ("full ResNet-34/64 fp32 channels_last", inference_ms(full, x, args.repeats, True, False)),
        ("full ResNet-34/64 bf16 autocast channels_last", inference_ms(full, x, args.repeats, True, True)),
        ("small ResNet-18/16 fp32 channels_last", inference_ms(small, x, args.repeats, True, False)),
    ]
    if device.type != "cpu":
        rows.append(
            ("small ResNet-18/16 bf16 autocast channels_last", inference_ms(small, x, args.repeats, True, True))
        )
    pair = toy_pair(320, 240)
    trainer = DescriptorTrainer(
        DescriptorNet(depth=18, width=16),
        lambda i: pair,
        TrainConfig(loss=LossConfig(non_matches_per_match=150)),
        device=str(device),
    )
    step_ms = _time_ms(trainer.step, args.repeats, device)
    base = rows[0][1]
    on = "" if device.type == "cpu" else f", device {device} ({torch.cuda.get_device_name(device)})"
    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}, repeats {args.repeats} (median){on}")
    print(f"{'inference at 640x480, batch 1':48s} {'ms':>9s} {'vs fp32':>8s}")
    for name, ms in rows:
        print(f"{name:48s} {ms:9.1f} {base / ms:7.2f}x")
    print(f"{'training step, small model, 320x240 pair':48s} {step_ms:9.1f}")
    if device.type != "cpu":
        rel = {
            name: _rel(descriptors(net, x, True), descriptors(net, x, False))
            for name, net in (("full", full), ("small", small))
        }
        print(f"bf16 vs fp32 descriptors, ||bf16 - fp32|| / ||fp32||: full {rel['full']:.2e}, small {rel['small']:.2e}")
    if args.keyframe or (args.keyframe is None and device.type == "cuda"):
        for line in keyframe_rows(device, args.repeats):
            print(line)


if __name__ == "__main__":
    main()
