"""The bench runner: sharded, resumable refinement runs (``bench run``) and their merge (``bench merge``).

Python API: :func:`run` (``RunConfig`` -> shards -> merged tables), :func:`merge`, :class:`RunConfig`.
Modules: ``config`` (what decides the numbers; hashed), ``shards`` (atomic shard files with headers),
``worker`` (one shard: refine, score, write), ``executors`` (in-process, local processes, Ray),
``merge`` (instances.parquet, tables, summary), ``run`` (the orchestration), ``lock`` (one run per run
directory), ``processes`` (workers die with their parent; SIGTERM stops a run like Ctrl-C).
"""

from __future__ import annotations

import argparse
import logging
import math
import os

from bench.errors import InputError
from bench.runner.config import ABSTRACTIONS, DEFAULT_PIPELINE, REFINE_PRESETS, RENDER_DETAILS, RunConfig
from bench.runner.merge import MergedRun, merge
from bench.runner.run import EXIT_SOME_FRAMES_FAILED, RunFailed, RunResult, run
from bench.runner.shards import parse_slice
from refiner.presets import PRESET_ALIASES

log = logging.getLogger(__name__)

__all__ = [
    "RunConfig",
    "RunResult",
    "RunFailed",
    "MergedRun",
    "run",
    "merge",
    "add_run_arguments",
    "run_main",
    "add_common_arguments",
    "execution_from_args",
    "add_merge_arguments",
    "merge_main",
    "config_from_args",
]

INIT_HELP = (
    "initialization source: posecnn, posecnn-icp, heatmaps:DIR, perturbed[:rot_deg,trans_m[,seed]], "
    "bop:FILE.csv, simple:DIR, gt"
)


def add_common_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments shared by ``bench run`` and ``bench basin`` (dataset, method, execution)."""
    _add_data_and_abstraction_arguments(p)
    _add_refinement_arguments(p)
    _add_execution_arguments(p)


def _add_data_and_abstraction_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--data-root",
        default=None,
        help="YCB-Video-layout root (default: the embedded synthetic benchmark, generated on first use)",
    )
    p.add_argument("--keyframes", default=None, help="keyframe list file (default: image_sets/keyframe.txt)")
    p.add_argument("--limit", type=int, default=None, metavar="K", help="use only the first K keyframes")
    p.add_argument(
        "--abstraction",
        choices=ABSTRACTIONS,
        default=None,
        help="learned (the descriptor network; the default on synthetic data), texture (image colours against the "
        "models' texture maps, masks segmented at the poses; the default on real frames), oracle (GT-rendered "
        "features, a diagnostic), none (no refinement: refined = init; with --depth-weight W: the depth term alone)",
    )
    p.add_argument(
        "--checkpoint",
        default=None,
        help="learned-abstraction checkpoint (default: the shipped network, bench/networks/descriptor_net.pt)",
    )
    p.add_argument(
        "--segmentation-checkpoint",
        default=None,
        metavar="PATH|none",
        help="learned abstraction: network of the observed label map (default: segmentation_net.pt "
        "beside the checkpoint, if shipped; none: the descriptor network's own head)",
    )
    from bench.abstractions import MASK_REFINEMENTS  # numpy-only module: the CLI stays torch-free

    p.add_argument(
        "--mask-refinement",
        choices=MASK_REFINEMENTS,
        default=None,
        help="learned abstraction: snap each object's mask to image edges with GrabCut (default) or "
        "use the network's argmax as it is (none)",
    )


def _add_refinement_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--iterations",
        type=int,
        default=RunConfig.iterations,
        help=f"refinement iterations per frame (default {RunConfig.iterations})",
    )
    p.add_argument(
        "--refine-preset",
        choices=REFINE_PRESETS + tuple(PRESET_ALIASES),
        default=RunConfig.refine_preset,
        help=f"refinement setting (default {RunConfig.refine_preset}; refiner.presets): paper (exactly the "
        "paper's: AdaGrad lr 1e-2 per parameter on the object-frame pose, plain loss, full render), "
        "paper-lod (paper with the lod render schedule), ray-pyramid (AdaGrad on ray-frame "
        "translation and radius-unit rotation, 5-level pyramid loss), robust (ray-pyramid with the "
        "mask-robust loss: features where the masks agree + a dead-zone silhouette term), rgb "
        "(robust with block AdaGrad: each step keeps the gradient's direction within translation "
        "and within rotation, so the weakly observed depth drifts less), rgbd (ray-pyramid's "
        "optimiser plus the depth term, see --depth-weight); arc6d: deprecated name of ray-pyramid",
    )
    p.add_argument(
        "--render-detail",
        choices=RENDER_DETAILS,
        default=RunConfig.render_detail,
        help=f"how finely each iteration renders (default {RunConfig.render_detail}): lod (coarse-to-fine, "
        "1/4, 1/2 then full resolution, with meshes decimated to 2048 faces; about 2.5x faster) or "
        "full (every iteration at full resolution with the full meshes, as in the paper; preset "
        "paper always renders so)",
    )
    p.add_argument(
        "--depth-weight",
        type=float,
        default=None,
        metavar="W",
        help="weight of the depth term (refiner.depth: rendered - observed depth over the rendered "
        "masks, truncated Huber, 1 cm of depth = 1 abstract unit; occluders rejected); default: "
        "the preset's (rgbd: see docs/refinement.md, others 0). With --abstraction none it refines with the "
        "depth alone (the depth-only baseline)",
    )
    p.add_argument(
        "--accept-check",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="after refinement, keep each object's refined pose only where the observation supports it "
        "better than the init (depth agreement where the frame has a depth image, else agreement "
        "with the observed mask, plus the outline on the colour image's edges; bench.accept; "
        "default on); --no-accept-check keeps every refined "
        "pose. Decisions and scores: instances.parquet's accepted / accept_* columns",
    )


def _add_execution_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--device", default=RunConfig.device, help="cpu or cuda")
    p.add_argument(
        "--seed", type=int, default=RunConfig.seed, help="seed of every RNG (per frame: seed and frame index)"
    )
    p.add_argument(
        "--workers",
        type=int,
        default=None,
        help="local worker processes, >= 1 (default: all cores; 1 = in this process)",
    )
    p.add_argument("--executor", choices=("local", "ray"), default="local")
    p.add_argument("--address", default=None, help="Ray cluster address for --executor ray (e.g. auto)")
    p.add_argument(
        "--shard-size",
        type=int,
        default=None,
        metavar="S",
        help="frames per shard file (default: guided, shrinking toward the end: 24 frames on 2 workers "
        "are shards of 6 5 4 3 2 1 1 1 1; at most 8; equal shards for --shard i/N)",
    )
    p.add_argument(
        "--resume",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="skip shards already finished for the same config (default); --no-resume recomputes",
    )
    p.add_argument(
        "--keep-failed",
        action="store_true",
        help="on resume, keep the finished shards whose frames failed (default: compute them again)",
    )
    p.add_argument(
        "--on-error",
        choices=("skip", "fail"),
        default="skip",
        help="a failing frame is recorded and the run goes on (skip) or stops with status 1 (fail)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--pipeline", default=DEFAULT_PIPELINE, help=argparse.SUPPRESS)  # module:factory (tests, plugins)


def add_run_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--init", required=True, help=INIT_HELP)
    p.add_argument("--out", default=None, help="run directory (default runs/<init>-<timestamp>)")
    p.add_argument(
        "--shard",
        default=None,
        metavar="i/N",
        help="run only shards j with j %% N == i (0-based; Slurm arrays), then `bench merge RUN_DIR`",
    )
    p.add_argument(
        "--overlap",
        action="store_true",
        help="also record overlap_init_pct, the init-vs-GT silhouette IoU (two renders per object)",
    )
    add_common_arguments(p)


def config_from_args(args, init: str | None = None) -> RunConfig:
    """The :class:`RunConfig` of parsed ``bench run`` / ``bench basin`` arguments (data root resolved)."""
    from bench.datasets import resolve_data_root

    root = resolve_data_root(args.data_root)
    abstraction = args.abstraction or default_abstraction(root, args.checkpoint)
    extra = {}
    if args.checkpoint is not None:
        extra["checkpoint"] = os.path.abspath(args.checkpoint)
    seg = getattr(args, "segmentation_checkpoint", None)
    if seg is not None:
        extra["segmentation_checkpoint"] = seg if seg == "none" else os.path.abspath(seg)
    if getattr(args, "mask_refinement", None) is not None:
        extra["mask_refinement"] = args.mask_refinement
    if args.refine_preset in PRESET_ALIASES:
        log.warning(
            f"bench: preset {args.refine_preset!r} is deprecated; it is {PRESET_ALIASES[args.refine_preset]!r} "
            "(the same setting): use that name"
        )
    if getattr(args, "depth_weight", None) is not None:
        if not (args.depth_weight >= 0 and math.isfinite(args.depth_weight)):
            raise InputError(None, f"must be a finite number >= 0, got {args.depth_weight}", "--depth-weight")
        extra["depth_weight"] = float(args.depth_weight)
    if getattr(args, "accept_check", None) is False:  # only when off: default runs keep their config
        extra["accept_check"] = False
    return RunConfig(
        init=init or args.init,
        data_root=str(root.resolve()),
        keyframes=None if args.keyframes is None else os.path.abspath(args.keyframes),
        limit=args.limit,
        abstraction=abstraction,
        iterations=args.iterations,
        device=args.device,
        shard_size=args.shard_size,
        seed=args.seed,
        refine_preset=args.refine_preset,
        render_detail=args.render_detail,
        overlap=bool(getattr(args, "overlap", False)),
        pipeline=args.pipeline,
        extra=tuple(sorted(extra.items())),
    )


DEFAULT_ABSTRACTION = "learned"
"""The default abstraction on synthetic data (the shipped networks' training domain) and with ``--checkpoint``."""
DEFAULT_REAL_ABSTRACTION = "texture"
"""The default abstraction on real frames: the shipped networks were trained on synthetic frames only and do not
transfer (``results/real_frames/``), the texture abstraction needs no network."""


def default_abstraction(data_root=None, checkpoint=None) -> str:
    """The method's abstraction for the data at ``data_root`` (None: the embedded synthetic benchmark):
    ``learned`` on synthetic data (an arc6d synthetic dataset) or when a ``checkpoint`` is given, ``texture`` on real
    frames. Never the oracle (a ground-truth diagnostic); without its network a learned run is an error that says
    how to get one (:func:`bench.paths.shipped_network`)."""
    from bench.datasets.ycbv import is_synthetic_root

    if data_root is None or checkpoint is not None or is_synthetic_root(data_root):
        return DEFAULT_ABSTRACTION
    return DEFAULT_REAL_ABSTRACTION


def execution_from_args(args) -> dict:
    return {
        "workers": args.workers,
        "executor": args.executor,
        "address": args.address,
        "resume": args.resume,
        "on_error": args.on_error,
        "progress": not args.no_progress,
        "keep_failed": bool(getattr(args, "keep_failed", False)),
    }


def run_main(args) -> int:
    """Exit status: 0 every frame succeeded; 4 finished with failed frames (counted in the summary); 1 no frame
    succeeded or ``--on-error fail`` stopped the run (:class:`RunFailed`, via the CLI); 143 SIGTERM."""
    from bench.runner.processes import SIGTERM_EXIT_STATUS, Terminated, sigterm_as_interrupt

    config = config_from_args(args)
    part = parse_slice(args.shard) if args.shard else None
    with sigterm_as_interrupt():
        try:
            result = run(config, args.out, part=part, **execution_from_args(args))
        except Terminated:
            log.warning("bench run: terminated (SIGTERM); finished shards are kept, rerun the same command to resume")
            return SIGTERM_EXIT_STATUS
    return _frames_status(result.frames, result.frames_failed)


def _frames_status(frames: int, failed: int) -> int:
    if failed:
        log.warning(
            f"bench run: {failed} of {frames} frame(s) failed (status 'error' in instances.parquet; scored as "
            f"misses); exit status {EXIT_SOME_FRAMES_FAILED}"
        )
        return EXIT_SOME_FRAMES_FAILED
    return 0


def add_merge_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("run_dir", help="run directory written by `bench run` (all slices finished)")


def merge_main(args) -> int:
    """Exit status as ``bench run``: 0, 4 (some frames failed) or 1 (none succeeded)."""
    from bench.runner.lock import run_lock
    from bench.runner.merge import read_run_info
    from bench.runner.processes import terminated_status

    def body() -> int:
        read_run_info(args.run_dir)  # a run directory, before the lock creates anything
        with run_lock(args.run_dir, command="merge", field="RUN_DIR"):
            outcome = merge(args.run_dir).info["outcome"]
        return _frames_status(outcome["frames"], outcome["frames_failed"])

    return terminated_status("merge", body, "the shards are kept; rerun to merge")
