"""The refinement pipeline of a run, built from a :class:`bench.runner.RunConfig`.

dataset (``bench.datasets.YCBVideo``) + initialization (``bench.inits.load_init``) + meshes + abstraction
+ LightDR settings -> ``refine_frame(frame, estimates) -> list[ObjectResult]`` (one per GT object).

Abstractions (``config.abstraction``):
- ``learned``: the method. Observed image -> network -> A_O once per frame; feature-annotated meshes
  -> LightDR -> A_R every iteration. The mesh features follow the checkpoint's training objective: the fused
  descriptors in ``<checkpoint dir>/fused`` (``contrastive``) or the regression target itself,
  :func:`refiner.abstraction.coords.coordinate_features` (``coords``).
- ``oracle``: A_O rendered from the feature-annotated meshes at the GT poses (a diagnostic, never the method).
- ``none``: no refinement at all; the refined pose IS the initial pose (iterations 0) — unless a depth weight
  is set (``--depth-weight W``): then the depth term alone refines the poses (the depth-only baseline).
Depth (``--depth-weight W`` or preset ``rgbd``, :mod:`refiner.depth`): the frame's depth PNG / ``factor_depth``.
Heavy parts (meshes, GL context, network) are built on first use, so building a pipeline is cheap.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bench.errors import InputError

REPO = Path(__file__).resolve().parents[1]
REFERENCE_CHECKPOINT_DIR = REPO / "results" / "descriptors"
CHECKPOINT_NAME = "descriptor_net.pt"
SEGMENTATION_CHECKPOINT_NAME = "segmentation_net.pt"   # beside the descriptor checkpoint: the observed label map
MASK_REFINEMENTS = ("grabcut", "none")
DEFAULT_MASK_REFINEMENT = "none"
"""Learned abstraction: ``grabcut`` restricts the label map to the init's classes and snaps each mask to image
edges (:mod:`refiner.abstraction.segmentation`); ``none`` keeps the network's plain argmax."""
DEFAULT_IMAGE_SIZE = (640, 480)  # (width, height) of YCB-Video frames, used when a frame has no image


@dataclass
class ObjectResult:
    """Refinement outcome of one GT object of a frame.

    ``T_init`` / ``T_refined``: (4, 4) float64 object-to-camera, metres (None for a miss);
    ``status``: ``ok`` | ``miss`` (no initial estimate) | ``error`` (with ``error`` text).
    """

    class_id: int
    T_init: np.ndarray | None
    T_refined: np.ndarray | None
    iterations: int
    status: str
    error: str = ""


def default_checkpoint() -> Path | None:
    """The reference learned-abstraction checkpoint: ``results/descriptors/**/descriptor_net.pt`` (the
    ``bench train-descriptors`` export; its fused features in ``fused/`` beside it), None if not shipped."""
    if not REFERENCE_CHECKPOINT_DIR.is_dir():
        return None
    found = sorted(REFERENCE_CHECKPOINT_DIR.rglob(CHECKPOINT_NAME))
    return found[0] if found else None


def default_segmentation_checkpoint(descriptor_checkpoint: Path) -> Path | None:
    """The ``segmentation``-objective checkpoint shipped beside a descriptor checkpoint, None if there is none."""
    path = Path(descriptor_checkpoint).parent / SEGMENTATION_CHECKPOINT_NAME
    return path if path.is_file() else None


class Pipeline:
    """Refines the estimates of one frame at a time (all objects of a frame jointly)."""

    def __init__(self, config):
        from bench.datasets import YCBVideo
        from bench.inits import load_init

        self.config = config
        self.abstraction = config.abstraction
        self.dataset = YCBVideo(config.data_root, config.keyframes)
        self.init = load_init(config.init, self.dataset)
        self.checkpoint = None
        self.segmentation_checkpoint = None  # learned: the observed label map's network (None: the descriptor net's)
        self.mask_refinement = "none"
        self._objective = None          # the learned checkpoint's training objective (read on first use)
        if self.abstraction == "learned":
            ckpt = config.extra_value("checkpoint") or default_checkpoint()
            if ckpt is None or not Path(ckpt).is_file():
                raise InputError(ckpt or REFERENCE_CHECKPOINT_DIR, "learned-abstraction checkpoint not found "
                                 "(train one with `bench train-descriptors`, or pass --abstraction oracle)",
                                 "--checkpoint")
            self.checkpoint = Path(ckpt)
            seg = config.extra_value("segmentation_checkpoint")
            self.segmentation_checkpoint = (None if seg == "none" else Path(seg) if seg is not None
                                            else default_segmentation_checkpoint(self.checkpoint))
            if self.segmentation_checkpoint is not None and not self.segmentation_checkpoint.is_file():
                raise InputError(self.segmentation_checkpoint, "segmentation checkpoint not found",
                                 "--segmentation-checkpoint")
            self.mask_refinement = config.extra_value("mask_refinement", DEFAULT_MASK_REFINEMENT)
            if self.mask_refinement not in MASK_REFINEMENTS:
                raise InputError(None, f"choose one of {MASK_REFINEMENTS}, got {self.mask_refinement!r}",
                                 "--mask-refinement")
        self.depth_weight = effective_depth_weight(config)
        self.refines = self.abstraction != "none" or self.depth_weight > 0
        self._meshes: dict[int, object] = {}
        self._renderers: dict[tuple[int, int], object] = {}
        self._network = None

    @property
    def objective(self) -> str | None:
        """``contrastive`` or ``coords`` for the learned abstraction (from its checkpoint), else None."""
        if self._objective is None and self.checkpoint is not None:
            from refiner.abstraction.training import checkpoint_objective

            try:
                self._objective = checkpoint_objective(self.checkpoint)
            except (ValueError, OSError, RuntimeError) as err:
                raise InputError(self.checkpoint, str(err), "--checkpoint") from None
        return self._objective

    # ---- provenance -------------------------------------------------------------------------------------
    def describe(self) -> dict:
        """Abstraction, checkpoint hash, LightDR settings (written into run headers)."""
        from data_manifests import file_sha256

        d = {"abstraction": self.abstraction, "iterations": self.config.iterations, "device": self.config.device,
             "refines": self.refines,
             "refine_preset": self.config.refine_preset}
        if self.depth_weight > 0:  # only then: RGB-only runs keep their hashes
            d["depth_weight"] = self.depth_weight
        if self.checkpoint is not None:
            d["checkpoint"] = str(self.checkpoint)
            d["checkpoint_sha256"] = file_sha256(self.checkpoint)
            d["objective"] = self.objective
            if self.segmentation_checkpoint is not None or self.mask_refinement != "none":
                d["segmentation"] = self._segmentation_settings()   # absent: the network's own argmax
        return d

    def _segmentation_settings(self) -> dict:
        """How the learned abstraction makes its observed label map (part of the run hash)."""
        from data_manifests import file_sha256
        from refiner.abstraction.segmentation import MaskRefinement

        seg = self.segmentation_checkpoint
        return {"checkpoint": None if seg is None else str(seg),
                "checkpoint_sha256": None if seg is None else file_sha256(seg),
                "classes": "the initialization's" if self.mask_refinement == "grabcut" else "all",
                "mask_refinement": MaskRefinement().describe() if self.mask_refinement == "grabcut" else None}

    # ---- resources (lazy) -------------------------------------------------------------------------------
    def mesh(self, class_id: int):
        """The (feature-annotated where the abstraction needs features) mesh of a class, cached."""
        if class_id not in self._meshes:
            from refiner.mesh import load_mesh

            mesh = load_mesh(self.dataset.mesh_path(class_id))
            if self.abstraction != "none":
                mesh = self._with_features(class_id, mesh)
            self._meshes[class_id] = mesh
        return self._meshes[class_id]

    def _with_features(self, class_id: int, mesh):
        if self.abstraction == "learned" and self.objective == "coords":
            from refiner.abstraction.coords import coordinate_features

            return mesh.with_features(coordinate_features(mesh))
        if self.abstraction == "learned":
            from refiner.abstraction import load_fused_features

            return mesh.with_features(load_fused_features(self._fused_dir())[self.dataset.class_names[class_id - 1]])
        from refiner.oracle import oracle_features

        return mesh.with_features(oracle_features(mesh))

    def _fused_dir(self) -> Path:
        return self.checkpoint.parent / "fused"

    def renderer(self, width: int, height: int):
        key = (int(width), int(height))
        if key not in self._renderers:
            from refiner.gbuffer import GBufferRenderer

            self._renderers[key] = GBufferRenderer(*key)
        return self._renderers[key]

    @staticmethod
    def image_size(frame) -> tuple[int, int]:
        if frame.has_images():
            return frame.color_size()
        return DEFAULT_IMAGE_SIZE

    def check_inputs(self) -> None:
        """Fail before any work when the dataset cannot feed this abstraction (e.g. no colour images), or the
        learned abstraction's checkpoint does not load or has no fused features beside it."""
        if self.abstraction == "learned":
            from bench.checkpoint import load_checkpoint_network

            load_checkpoint_network(self.checkpoint, "cpu")
            if self.objective == "contrastive" and not self._fused_dir().is_dir():
                raise InputError(self._fused_dir(), "no fused features beside the checkpoint (make them with "
                                 f"`bench fuse --checkpoint {self.checkpoint}`)", "--checkpoint")
        if self.abstraction == "learned" and len(self.dataset) and not self.dataset.frame(0).has_images():
            raise InputError(self.dataset.frame(0).color_path, "the learned abstraction needs the colour images, "
                             "and this dataset has none (evaluation-only data): use `bench eval` to score the "
                             "initialization, or --abstraction oracle|none")
        if self.depth_weight > 0 and len(self.dataset):
            self.check_depth(self.dataset.frame(0))

    def check_depth(self, frame) -> None:
        """The depth term needs every frame's depth image: a clear error naming the file when it is absent."""
        if not frame.depth_path.is_file():
            raise InputError(frame.depth_path, f"depth image not found, and the depth term is on (depth weight "
                             f"{self.depth_weight:g}); run without --depth-weight / preset rgbd", "--depth-weight")

    # ---- the work ---------------------------------------------------------------------------------------
    def silhouette(self, frame, class_id: int, T_cam_obj: np.ndarray) -> np.ndarray:
        """(H, W) bool mask of the object rendered alone at ``T_cam_obj`` with the frame's camera."""
        w, h = self.image_size(frame)
        gbuf = self.renderer(w, h).render([self.mesh(class_id)], np.asarray(T_cam_obj)[None], frame.K)
        return gbuf.inst > 0

    def refine_frame(self, frame, estimates: dict) -> list[ObjectResult]:
        """Refine the estimated objects of ``frame`` jointly; misses stay misses."""
        cids = [o.class_id for o in frame.objects]
        present = [c for c in cids if estimates.get(c) is not None]
        refined: dict[int, np.ndarray] = {}
        iterations = 0
        if present and self.refines:
            refined, iterations = self._refine(frame, present, estimates)
        elif present:
            refined = {c: np.array(estimates[c], dtype=np.float64) for c in present}
        out = []
        for c in cids:
            T0 = estimates.get(c)
            if T0 is None:
                out.append(ObjectResult(c, None, None, 0, "miss"))
            else:
                out.append(ObjectResult(c, np.asarray(T0, dtype=np.float64), refined[c], iterations, "ok"))
        return out

    def observe(self, frame, w: int, h: int, classes=None):
        """(A_obs (D, H, W) torch, observed class-id label (H, W) long torch, 0 = background, or None) of the
        frame; ``none``: no channels (D = 0, the depth term alone) and no label. ``classes``: the class ids the
        initialization reports present (the learned label map is restricted to them; None = all)."""
        if self.abstraction == "none":
            import torch

            return torch.zeros((0, h, w), dtype=torch.float32, device=self.config.device), None
        if self.abstraction == "oracle":
            import torch

            from refiner.oracle import OracleAbstraction

            meshes = [self.mesh(o.class_id) for o in frame.objects]   # every GT object is in the image
            T_gt = np.stack([o.T_cam_obj for o in frame.objects])
            A_obs, inst = OracleAbstraction(self.renderer(w, h), meshes, self.config.device).observe(
                T_gt, frame.K, return_inst=True)
            class_of = torch.tensor([0] + [int(o.class_id) for o in frame.objects], device=inst.device)
            return A_obs, class_of[inst]
        return self.predict(frame, classes)

    def predict(self, frame, classes=None):
        """Learned abstraction only: (A_obs (D, H, W) torch, predicted class-id label (H, W) torch long), the
        label restricted to ``classes`` (None = all) and refined per ``mask_refinement``."""
        if self.abstraction != "learned":
            raise ValueError(f"predict() needs the learned abstraction, not {self.abstraction!r}")
        if self._network is None:
            from refiner.abstraction import LearnedAbstraction
            from refiner.abstraction.segmentation import MaskRefinement

            self._network = LearnedAbstraction(
                self.checkpoint, device=self.config.device, segmentation_checkpoint=self.segmentation_checkpoint,
                mask_refinement=MaskRefinement() if self.mask_refinement == "grabcut" else None)
        if not frame.has_images():
            raise InputError(frame.color_path, "the learned abstraction needs the colour image (not present)")
        return self._network.predict(frame.color(), classes if self.mask_refinement == "grabcut" else None)

    def render_abstract(self, frame, class_ids: list[int], T_cam_obj: np.ndarray) -> np.ndarray | None:
        """(H, W, D) float32 abstract image A_R of the objects at ``T_cam_obj`` (N, 4, 4); None for ``none``."""
        if self.abstraction == "none" or not class_ids:
            return None
        w, h = self.image_size(frame)
        return self.renderer(w, h).render([self.mesh(c) for c in class_ids], np.asarray(T_cam_obj), frame.K).feat

    def _refine(self, frame, present: list[int], estimates: dict) -> tuple[dict[int, np.ndarray], int]:
        import torch

        from refiner.refine import RefineConfig, refine_scene

        w, h = self.image_size(frame)
        A_obs, label = self.observe(frame, w, h, present)
        obs_mask = obs_inst = None
        if label is not None:
            label = label.cpu().numpy()
            obs_mask = torch.as_tensor(label > 0)
            obs_inst = np.zeros(label.shape, dtype=np.int32)   # i + 1 = present[i]; other classes count as none
            for i, c in enumerate(present):
                obs_inst[label == c] = i + 1
        T_init = np.stack([np.asarray(estimates[c], dtype=np.float64) for c in present])
        cfg = RefineConfig.preset(self.config.refine_preset, iterations=self.config.iterations,
                                  depth_weight=self.depth_weight)
        depth = None
        if self.depth_weight > 0:
            self.check_depth(frame)
            depth = frame.depth_m()
        result = refine_scene(self.renderer(w, h), [self.mesh(c) for c in present], T_init, frame.K, A_obs, cfg,
                              obs_mask=obs_mask, obs_inst=obs_inst, depth_obs=depth)
        poses = np.asarray(result.poses, dtype=np.float64)
        return {c: poses[i] for i, c in enumerate(present)}, self.config.iterations


def effective_depth_weight(config) -> float:
    """The run's depth weight: ``--depth-weight`` (``extra["depth_weight"]``) if given, else its preset's."""
    from refiner.presets import REFINE_PRESETS   # torch-free: the run is planned before any torch import

    given = config.extra_value("depth_weight")
    return float(REFINE_PRESETS[config.refine_preset].get("depth_weight", 0.0) if given is None else given)


def build_pipeline(config) -> Pipeline:
    """The product's pipeline factory (``RunConfig.pipeline = "bench.pipeline:build_pipeline"``)."""
    return Pipeline(config)


