"""Training of the descriptor network: one pair per item, Adam, seeded, resumable checkpoints.

A *pair source* is a callable ``(index) -> TrainingPair`` that is a pure function of the index (and its own
seed), so resuming at step k replays exactly the pairs an uninterrupted run would have seen.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from refiner.abstraction.loss import (
    DEFAULT_BOUNDARY_PX,
    DEFAULT_BOUNDARY_WEIGHT,
    DEFAULT_COORD_BETA,
    LossConfig,
    coordinate_training_loss,
    descriptor_training_loss,
    segmentation_training_loss,
)
from refiner.abstraction.network import DescriptorNet, uint8_to_input
from refiner.abstraction.quality import match_accuracy
from refiner.abstraction.schedule import LRSchedule
from refiner.training_defaults import (
    DEFAULT_TRAINING_DOMAIN,
    LR_BY_OBJECTIVE,
    OBJECTIVES,
    PAIRS_PER_STEP,
    TRAINING_DOMAINS,
    WEIGHT_DECAY,
)

CHECKPOINT_FORMAT = "arc6d-descriptor-net/1"


@dataclass
class TrainingPair:
    rgb_a: np.ndarray  # (H, W, 3) uint8
    label_a: np.ndarray  # (H, W) int class ids, 0 = background
    rgb_b: np.ndarray  # (H, W, 3) uint8
    label_b: np.ndarray  # (H, W) int
    uv_a: np.ndarray  # (M, 2) int64 (x, y) matched pixels in A
    uv_b: np.ndarray  # (M, 2) int64 in B


PairSource = Callable[[int], TrainingPair]


@dataclass
class CoordSample:
    """One training image of the ``coords`` objective: ``rgb`` (H, W, 3) uint8, ``label`` (H, W) int64 class ids
    (0 = background), ``target`` (H, W, 3) float32 coordinate features, ``valid`` (H, W) bool (pixels with a
    target)."""

    rgb: np.ndarray
    label: np.ndarray
    target: np.ndarray
    valid: np.ndarray


SampleSource = Callable[[int], CoordSample]


@dataclass
class TrainConfig:
    """The trainers' hyperparameters; the defaults live in :mod:`refiner.training_defaults` (also the CLI's)."""

    lr: float = LR_BY_OBJECTIVE["contrastive"]
    betas: tuple[float, float] = (0.9, 0.999)
    weight_decay: float = WEIGHT_DECAY
    pairs_per_step: int = PAIRS_PER_STEP
    seed: int = 0
    channels_last: bool = True
    loss: LossConfig = field(default_factory=LossConfig)
    schedule: LRSchedule | None = None  # None: constant ``lr`` (this run's, also after a resume)
    coord_beta: float = DEFAULT_COORD_BETA  # coords objective: smooth-L1 switch point


def _pair_tensors(pair: TrainingPair, device: torch.device):
    x = uint8_to_input(np.stack([pair.rgb_a, pair.rgb_b])).to(device)
    la = torch.as_tensor(pair.label_a.astype(np.int64), device=device)
    lb = torch.as_tensor(pair.label_b.astype(np.int64), device=device)
    return x, la, lb, torch.as_tensor(pair.uv_a, device=device), torch.as_tensor(pair.uv_b, device=device)


class DescriptorTrainer:
    """Holds the network and the optimiser; ``step()`` trains on the next ``pairs_per_step`` pairs."""

    objective = "contrastive"

    def __init__(
        self, net: DescriptorNet, source: PairSource, config: TrainConfig = TrainConfig(), device: str = "cpu"
    ):
        self.device = torch.device(device)
        self.net = net.to(self.device)
        if config.channels_last:
            self.net = self.net.to(memory_format=torch.channels_last)  # type: ignore[call-overload]  # not in torch's stubs
        self.source = source
        self.config = config
        self.optimizer = torch.optim.Adam(
            self.net.parameters(), lr=config.lr, betas=config.betas, weight_decay=config.weight_decay
        )
        self.step_count = 0
        self.history: list[dict] = []  # one dict of float loss terms per step
        self.cpu_seconds = 0.0  # process CPU time spent in step(), summed over resumes
        self.validation: list[dict] = []  # validation records (step, cpu_seconds, metrics), kept over resumes
        self.data_cpu_seconds = 0.0  # CPU time of data worker processes (source.cpu_seconds), over resumes

    def _set_lr(self) -> float:
        sched = self.config.schedule
        lr = self.config.lr if sched is None else sched.lr_at(self.step_count)
        for group in self.optimizer.param_groups:
            group["lr"] = lr
        return lr

    def _loss_of(self, pair: TrainingPair, generator: torch.Generator) -> dict[str, torch.Tensor]:
        x, la, lb, uv_a, uv_b = _pair_tensors(pair, self.device)
        if self.config.channels_last:
            x = x.contiguous(memory_format=torch.channels_last)
        desc, seg = self.net(x)
        return descriptor_training_loss(
            (desc[:1], seg[:1]), (desc[1:], seg[1:]), la, lb, uv_a, uv_b, generator, self.config.loss
        )

    def step(self) -> dict[str, float]:
        """One optimiser step; returns the mean loss terms of its pairs."""
        t0 = time.process_time()
        self.net.train()
        self.optimizer.zero_grad(set_to_none=True)
        k = self.config.pairs_per_step
        sums: dict[str, float] = {}
        for j in range(k):
            index = self.step_count * k + j
            gen = torch.Generator().manual_seed(self.config.seed * 1_000_003 + index)
            terms = self._loss_of(self.source(index), gen)
            (terms["total"] / k).backward()
            for name, v in terms.items():
                sums[name] = sums.get(name, 0.0) + float(v.detach()) / k
        sums["lr"] = self._set_lr()
        self.optimizer.step()
        self.step_count += 1
        self.history.append(sums)
        self.cpu_seconds += time.process_time() - t0
        return sums

    @torch.no_grad()
    def evaluate(self, pairs: list[TrainingPair], threshold_px: float = 5.0) -> dict[str, float]:
        """Descriptor quality on held-out pairs: pooled fraction of matches found within ``threshold_px``."""
        self.net.eval()
        hits, total = 0.0, 0
        for pair in pairs:
            x, _, _, uv_a, uv_b = _pair_tensors(pair, self.device)
            desc, _ = self.net(x)
            frac, m = match_accuracy(desc[0].cpu(), desc[1].cpu(), uv_a.cpu(), uv_b.cpu(), threshold_px)
            if m:
                hits += frac * m
                total += m
        return {
            "match_within_px": threshold_px,
            "fraction": hits / total if total else float("nan"),
            "matches": total,
            "pairs": len(pairs),
        }

    # ---- checkpoints -------------------------------------------------------------------------------
    def state(self, extra: dict | None = None) -> dict:
        return {
            "format": CHECKPOINT_FORMAT,
            "net_config": dict(self.net.config),
            "model": {k: v.detach().cpu().contiguous() for k, v in self.net.state_dict().items()},
            "optimizer": self.optimizer.state_dict(),
            "step": self.step_count,
            "history": self.history,
            "cpu_seconds": self.cpu_seconds,
            "data_cpu_seconds": self.data_cpu_seconds,
            "pairs_per_step": self.config.pairs_per_step,
            "seed": self.config.seed,
            "objective": self.objective,
            "schedule": None if self.config.schedule is None else self.config.schedule.to_dict(),
            "validation": self.validation,
            "torch_rng": torch.get_rng_state(),
            "extra": {**(extra or {}), "objective": self.objective},
        }

    def save(self, path: str | Path, extra: dict | None = None) -> Path:
        """Atomic save (write a temporary file, then rename), with the payload's checksum
        (:func:`with_checksum`)."""
        return _save_atomic(with_checksum(self.state(extra)), path)

    def load(self, path: str | Path) -> None:
        """Resume from a checkpoint written by :meth:`save` (same network config); ``ValueError`` when its checksum
        does not match (a damaged file)."""
        state = torch.load(Path(path), map_location=self.device, weights_only=True)
        if not isinstance(state, dict) or state.get("format") != CHECKPOINT_FORMAT:
            raise ValueError(f"{path}: not an arc6d descriptor checkpoint")
        verify_checksum(state, path)
        if dict(state["net_config"]) != dict(self.net.config):
            raise ValueError(f"{path}: network config {state['net_config']} differs from {self.net.config}")
        saved_objective = state.get("objective", "contrastive")
        if saved_objective != self.objective:
            raise ValueError(f"{path}: trained with objective {saved_objective!r}, not {self.objective!r}")
        saved_batch = state.get("pairs_per_step")
        if saved_batch is not None and int(saved_batch) != self.config.pairs_per_step:
            raise ValueError(
                f"{path}: trained with {saved_batch} samples per step, not {self.config.pairs_per_step} "
                "(resume with the same --batch: the data stream position is step x batch)"
            )
        mine = None if self.config.schedule is None else self.config.schedule.to_dict()
        if (
            state.get("schedule") is not None
            and mine is not None
            and mine["kind"] != "constant"
            and state["schedule"] != mine
        ):  # a constant lr may replace any schedule (a manual lr drop)
            raise ValueError(
                f"{path}: learning-rate schedule {state['schedule']} differs from this run's {mine} "
                "(resume with the same --lr, --steps, --warmup-steps)"
            )
        self.net.load_state_dict(state["model"])
        self.optimizer.load_state_dict(state["optimizer"])
        for group in self.optimizer.param_groups:  # this run's lr / weight decay, not the checkpoint's
            group["lr"], group["weight_decay"] = self.config.lr, self.config.weight_decay
        self.step_count = int(state["step"])
        self.history = list(state["history"])
        self.cpu_seconds = float(state["cpu_seconds"])
        self.validation = list(state.get("validation", []))
        self.data_cpu_seconds = float(state.get("data_cpu_seconds", 0.0))
        if "torch_rng" in state:
            torch.set_rng_state(state["torch_rng"].cpu())


class CoordinateTrainer(DescriptorTrainer):
    """The ``coords`` objective: ``source(index) -> CoordSample``; ``step()`` trains on samples
    ``step * pairs_per_step ... + pairs_per_step - 1`` as one batch (so resuming at a step replays the stream)."""

    objective = "coords"

    def __init__(
        self, net: DescriptorNet, source: SampleSource, config: TrainConfig = TrainConfig(), device: str = "cpu"
    ):
        super().__init__(net, source, config, device)  # type: ignore[arg-type]  # the loop, with this class's samples
        self._worker_seen = 0.0

    def batch(self, samples: list[CoordSample]):
        """Network input (B, 3, H, W), target (B, 3, H, W), valid (B, H, W), label (B, H, W) on the device."""
        x = uint8_to_input(np.stack([s.rgb for s in samples])).to(self.device)
        if self.config.channels_last:
            x = x.contiguous(memory_format=torch.channels_last)
        target = torch.as_tensor(np.stack([s.target for s in samples]), device=self.device).permute(0, 3, 1, 2)
        valid = torch.as_tensor(np.stack([s.valid for s in samples]), device=self.device)
        label = torch.as_tensor(np.stack([s.label for s in samples]).astype(np.int64), device=self.device)
        return x, target, valid, label

    def loss_terms(self, x, target, valid, label) -> dict[str, torch.Tensor]:
        """The objective's loss terms of one batch (see :meth:`batch`); 'total' is differentiable."""
        desc, seg = self.net(x)
        return coordinate_training_loss(
            desc, seg, target, valid, label, self.config.loss.background_weight, self.config.coord_beta
        )

    def step(self) -> dict[str, float]:
        t0 = time.process_time()
        self.net.train()
        self.optimizer.zero_grad(set_to_none=True)
        k = self.config.pairs_per_step
        samples = [self.source(self.step_count * k + j) for j in range(k)]
        terms = self.loss_terms(*self.batch(samples))  # type: ignore[arg-type]  # self.source gives CoordSamples
        terms["total"].backward()
        sums = {name: float(v.detach()) for name, v in terms.items()}
        sums["lr"] = self._set_lr()
        self.optimizer.step()
        self.step_count += 1
        self.history.append(sums)
        self.cpu_seconds += time.process_time() - t0
        worker = getattr(self.source, "cpu_seconds", None)
        if worker is not None:
            self.data_cpu_seconds += worker - self._worker_seen
            self._worker_seen = worker
        return sums


class SegmentationTrainer(CoordinateTrainer):
    """The ``segmentation`` objective: the same sample stream as ``coords``, but only the segmentation head is
    trained, by :func:`refiner.abstraction.loss.segmentation_training_loss` (boundary-weighted cross-entropy).
    Its checkpoint gives the observed label map beside a descriptor checkpoint (``LearnedAbstraction(...,
    segmentation_checkpoint=...)``); its descriptor channels are not used."""

    objective = "segmentation"

    def __init__(
        self,
        net: DescriptorNet,
        source: SampleSource,
        config: TrainConfig = TrainConfig(),
        device: str = "cpu",
        boundary_weight: float = DEFAULT_BOUNDARY_WEIGHT,
        boundary_px: int = DEFAULT_BOUNDARY_PX,
    ):
        super().__init__(net, source, config, device)
        self.boundary_weight, self.boundary_px = boundary_weight, boundary_px

    def loss_terms(self, x, target, valid, label) -> dict[str, torch.Tensor]:
        _, seg = self.net(x)
        return segmentation_training_loss(seg, label, self.boundary_weight, self.boundary_px)


def checkpoint_objective(path: str | Path) -> str:
    """The training objective recorded in a checkpoint (``contrastive`` for checkpoints from before it was)."""
    state = torch.load(Path(path), map_location="cpu", weights_only=True)
    if not isinstance(state, dict) or state.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"{path}: not an arc6d descriptor checkpoint (format {CHECKPOINT_FORMAT})")
    verify_checksum(state, path)
    objective = state.get("objective") or state.get("extra", {}).get("objective") or "contrastive"
    if objective not in OBJECTIVES:
        raise ValueError(f"{path}: unknown objective {objective!r}")
    return objective


def checkpoint_training_domain(path: str | Path) -> str:
    """The images a checkpoint's network was trained on (``extra["training_domain"]``, one of
    :data:`refiner.training_defaults.TRAINING_DOMAINS`); :data:`~refiner.training_defaults.DEFAULT_TRAINING_DOMAIN`
    (``synthetic``) for checkpoints without the field."""
    state = torch.load(Path(path), map_location="cpu", weights_only=True)
    if not isinstance(state, dict) or state.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"{path}: not an arc6d descriptor checkpoint (format {CHECKPOINT_FORMAT})")
    domain = (state.get("extra") or {}).get("training_domain") or DEFAULT_TRAINING_DOMAIN
    if domain not in TRAINING_DOMAINS:
        raise ValueError(f"{path}: unknown training domain {domain!r}")
    return domain


def export_weights(trainer_state: dict, path: str | Path, dtype: torch.dtype = torch.float32) -> Path:
    """Write an inference-only checkpoint (network config + weights, no optimiser) atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    model = {k: (v.to(dtype) if v.is_floating_point() else v) for k, v in trainer_state["model"].items()}
    out = {
        "format": CHECKPOINT_FORMAT,
        "net_config": trainer_state["net_config"],
        "model": model,
        "step": trainer_state["step"],
        "objective": trainer_state.get("objective", "contrastive"),
        "extra": trainer_state.get("extra", {}),
    }
    return _save_atomic(with_checksum(out), path)


CHECKSUM_KEY = "payload_sha256"
"""A checkpoint's checksum: the hex SHA-256 of everything else in it (:func:`payload_sha256`), checked on every
load. Checkpoints written before it have none and are accepted as they are."""


def payload_sha256(state) -> str:
    """Hex SHA-256 of a checkpoint's contents (tensors by dtype, shape and bytes; dicts in key order; numbers,
    strings and None by type and value), without :data:`CHECKSUM_KEY`; the same before saving and after loading
    onto any device."""
    h = hashlib.sha256()

    def walk(v) -> None:
        if isinstance(v, torch.Tensor):
            t = v.detach().cpu().contiguous().reshape(-1)
            h.update(f"T{t.dtype}{tuple(v.shape)}".encode())
            h.update(t.view(torch.uint8).numpy().tobytes() if t.numel() else b"")
        elif isinstance(v, dict):
            items = sorted(((k, x) for k, x in v.items() if k != CHECKSUM_KEY), key=lambda kv: repr(kv[0]))
            h.update(f"D{len(items)}".encode())
            for k, x in items:
                h.update(f"K{type(k).__name__}:{k!r}".encode())
                walk(x)
        elif isinstance(v, (list, tuple)):
            h.update(f"L{len(v)}".encode())
            for x in v:
                walk(x)
        else:
            h.update(f"V{type(v).__name__}:{v!r}".encode())

    walk(state)
    return h.hexdigest()


def with_checksum(state: dict) -> dict:
    """``state`` with its :data:`CHECKSUM_KEY`."""
    return {**state, CHECKSUM_KEY: payload_sha256(state)}


def verify_checksum(state: dict, path) -> None:
    """``ValueError`` naming ``path`` when ``state`` has a checksum that does not match its contents."""
    stored = state.get(CHECKSUM_KEY)
    if stored is not None and stored != payload_sha256(state):
        raise ValueError(f"{path}: damaged checkpoint (its contents do not match the checksum it carries)")


def _save_atomic(state: dict, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        torch.save(state, tmp)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # the usual permissions, not mkstemp's 0600
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def load_network(path: str | Path, device: str = "cpu") -> DescriptorNet:
    """Build a :class:`DescriptorNet` from a checkpoint (training or exported) in eval mode, float32."""
    state = torch.load(Path(path), map_location=device, weights_only=True)
    if not isinstance(state, dict) or state.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"{path}: not an arc6d descriptor checkpoint (format {CHECKPOINT_FORMAT})")
    verify_checksum(state, path)
    net = DescriptorNet(**state["net_config"])
    net.load_state_dict({k: v.float() if v.is_floating_point() else v for k, v in state["model"].items()})
    net.checkpoint_extra = dict(state.get("extra", {}))  # e.g. the training resolution [W, H]
    return net.to(device).eval()
