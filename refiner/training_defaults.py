"""The training hyperparameters' defaults: their one home (torch-free, so ``bench train-descriptors`` builds its
arguments without importing torch). :class:`refiner.abstraction.training.TrainConfig`,
:class:`refiner.abstraction.loss.LossConfig`, :class:`refiner.abstraction.pairs.PairConfig`,
:class:`refiner.abstraction.schedule.LRSchedule`, :func:`refiner.abstraction.fusion.fuse_object`,
``bench.train.TrainOptions`` and ``bench.fuse.FuseConfig`` read them from here.
"""

from __future__ import annotations

OBJECTIVES: tuple[str, ...] = ("contrastive", "coords", "segmentation")
"""The training objectives (:mod:`refiner.abstraction.training`, ``bench train-descriptors --objective``):
``contrastive``: the paper's pixel-wise contrastive loss on real-synthetic pairs (mesh features by fusion);
``coords``: dense regression of the normalised object coordinates (:mod:`refiner.abstraction.coords`);
``segmentation``: boundary-weighted cross-entropy of the segmentation head (``SegmentationTrainer``)."""
DOMAIN_SYNTHETIC = "synthetic"
DOMAIN_REAL = "real"
DOMAIN_SYNTHETIC_REAL = "synthetic+real"
TRAINING_DOMAINS: tuple[str, ...] = (DOMAIN_SYNTHETIC, DOMAIN_REAL, DOMAIN_SYNTHETIC_REAL)
"""What images a network was trained on, recorded as ``training_domain`` in its checkpoint (``extra``) and its
training record: ``synthetic`` (rendered frames only), ``real`` (camera frames only) or ``synthetic+real``
(both). A run warns when its data's domain (a dataset with ``arc6d_synth.json`` is synthetic, any other real)
is not among its networks' (:func:`domain_covers`)."""
DEFAULT_TRAINING_DOMAIN = DOMAIN_SYNTHETIC
"""The domain of a checkpoint without the field: every network trained before it was recorded saw only
synthetic frames."""


def domain_covers(training_domain: str, data_domain: str) -> bool:
    """Whether a network trained on ``training_domain`` has seen data of ``data_domain`` (``synthetic`` or
    ``real``): ``synthetic+real`` covers both."""
    if training_domain not in TRAINING_DOMAINS:
        raise ValueError(f"unknown training domain {training_domain!r}; one of {TRAINING_DOMAINS}")
    return data_domain in training_domain.split("+")


def domain_union(*domains: str) -> str:
    """The one :data:`TRAINING_DOMAINS` entry that covers every domain given (``synthetic``, ``real`` or a
    recorded ``synthetic+real``): ``domain_union("synthetic", "real") == "synthetic+real"``."""
    parts = {p for d in domains for p in d.split("+")}
    for domain in TRAINING_DOMAINS:
        if set(domain.split("+")) == parts:
            return domain
    raise ValueError(f"unknown training domain(s) {sorted(parts)}; one of {TRAINING_DOMAINS}")


MIN_WIDTH = 8
"""Narrowest base width (channels) :class:`refiner.abstraction.network.DescriptorNet` accepts: with widths 2, 4 and 6
a training step on the CPU aborted the process ("double free or corruption", torch 2.13.0 CPU build, oneDNN on an
AMD EPYC with AVX2; gone with ``torch.backends.mkldnn.enabled = False``); 8, 12 and 16 trained cleanly."""

LR_BY_OBJECTIVE: dict[str, float] = {"contrastive": 1e-4, "coords": 1e-3, "segmentation": 3e-4}
"""Adam (peak) learning rate per training objective (``TrainConfig.lr`` is the contrastive one; ``segmentation``
fine-tunes a trained network, hence the lower rate)."""
WEIGHT_DECAY = 1e-4
PAIRS_PER_STEP = 1  # pairs (contrastive) or stream frames (coords) per optimiser step, as in the paper
WARMUP_FRACTION = 0.05  # linear warm-up over this fraction of the steps (when not given)
SCHEDULES = ("cosine", "constant")
DEFAULT_SCHEDULE = "cosine"

MARGIN = 0.5  # contrastive margin M
BACKGROUND_WEIGHT = 0.1  # lambda of the background term
NON_MATCHES_PER_MATCH = 150
NON_MATCH_SCOPES = ("scene", "object")
DEFAULT_NON_MATCH_SCOPE = "scene"  # "scene": anywhere on B's objects; "object": on the match's own object

NUM_MATCHES = 1000  # pixels sampled in A's masks per pair (matches are those visible in B)
ANTIALIAS_PROB = 1.0  # a synthetic frame gets 4x MSAA with this probability (off: ~3.5x faster)

BOUNDARY_WEIGHT = 4.0  # segmentation objective: a pixel within BOUNDARY_PX of a label change weighs 1 + this
BOUNDARY_PX = 2  # segmentation objective: half-width (px, square window) of the boundary band

STREAM_SEED_BY_OBJECTIVE: dict[str, int] = {"coords": 1000, "segmentation": 2000}
"""First seed of the synthetic training stream per stream objective (``bench synth`` sets use lower seeds; the
segmentation objective has its own, so a network fine-tuned from a coords checkpoint sees new scenes)."""

FUSION_VIEWS = 50  # bench fuse: rendered views per object (the paper's)
FUSION_VOXELS = 5000  # bench fuse: target occupied voxels of the fused point cloud


def default_lr(objective: str) -> float:
    """The default learning rate of ``objective`` (``contrastive``, ``coords`` or ``segmentation``)."""
    return LR_BY_OBJECTIVE[objective]


def default_stream_seed(objective: str) -> int | None:
    """The default training-stream seed of ``objective`` (None for ``contrastive``, which trains on a dataset)."""
    return STREAM_SEED_BY_OBJECTIVE.get(objective)
