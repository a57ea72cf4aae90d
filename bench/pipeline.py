"""The refinement pipeline of a run, built from a :class:`bench.runner.RunConfig`.

dataset (``bench.datasets.YCBVideo``) + initialization (``bench.inits.load_init``) + meshes + abstraction
+ LightDR settings -> ``refine_frame(frame, estimates) -> list[ObjectResult]`` (one per GT object).

Abstractions (``config.abstraction``):
- ``learned``: the method. Observed image -> network -> A_O once per frame; feature-annotated meshes
  -> LightDR -> A_R every iteration. The mesh features follow the checkpoint's training objective: the fused
  descriptors in ``<checkpoint dir>/fused`` (``contrastive``) or the regression target itself,
  :func:`refiner.abstraction.coords.coordinate_features` (``coords``).
- ``oracle``: A_O rendered from the feature-annotated meshes at the GT poses (a diagnostic, never the method).
- ``none``: no refinement at all; the refined pose IS the initial pose (iterations 0).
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
        self.objective = None           # the learned checkpoint's training objective
        if self.abstraction == "learned":
            ckpt = config.extra_value("checkpoint") or default_checkpoint()
            if ckpt is None or not Path(ckpt).is_file():
                raise InputError(ckpt or REFERENCE_CHECKPOINT_DIR, "learned-abstraction checkpoint not found "
                                 "(train one with `bench train-descriptors`, or pass --abstraction oracle)",
                                 "--checkpoint")
            self.checkpoint = Path(ckpt)
            from refiner.abstraction.training import checkpoint_objective

            try:
                self.objective = checkpoint_objective(self.checkpoint)
            except (ValueError, OSError, RuntimeError) as err:
                raise InputError(self.checkpoint, str(err), "--checkpoint") from None
        self._meshes: dict[int, object] = {}
        self._renderers: dict[tuple[int, int], object] = {}
        self._network = None

    # ---- provenance -------------------------------------------------------------------------------------
    def describe(self) -> dict:
        """Abstraction, checkpoint hash, LightDR settings (written into run headers)."""
        from data_manifests import file_sha256

        d = {"abstraction": self.abstraction, "iterations": self.config.iterations, "device": self.config.device,
             "refines": self.abstraction != "none",
             "refine_preset": self.config.refine_preset}
        if self.checkpoint is not None:
            d["checkpoint"] = str(self.checkpoint)
            d["checkpoint_sha256"] = file_sha256(self.checkpoint)
            d["objective"] = self.objective
        return d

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
        """Fail before any work when the dataset cannot feed this abstraction (e.g. no colour images)."""
        if self.abstraction == "learned" and len(self.dataset) and not self.dataset.frame(0).has_images():
            raise InputError(self.dataset.frame(0).color_path, "the learned abstraction needs the colour images, "
                             "and this dataset has none (evaluation-only data): use `bench eval` to score the "
                             "initialization, or --abstraction oracle|none")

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
        if present and self.abstraction != "none":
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

    def observe(self, frame, w: int, h: int):
        """(A_obs (D, H, W) torch, observed object mask (H, W) bool torch) of the frame."""
        if self.abstraction == "oracle":
            from refiner.oracle import OracleAbstraction

            meshes = [self.mesh(o.class_id) for o in frame.objects]   # every GT object is in the image
            T_gt = np.stack([o.T_cam_obj for o in frame.objects])
            return OracleAbstraction(self.renderer(w, h), meshes, self.config.device).observe(
                T_gt, frame.K, return_mask=True)
        A_obs, label = self.predict(frame)
        return A_obs, label > 0

    def predict(self, frame):
        """Learned abstraction only: (A_obs (D, H, W) torch, predicted class-id label (H, W) torch long)."""
        if self.abstraction != "learned":
            raise ValueError(f"predict() needs the learned abstraction, not {self.abstraction!r}")
        if self._network is None:
            from refiner.abstraction import LearnedAbstraction

            self._network = LearnedAbstraction(self.checkpoint, device=self.config.device)
        if not frame.has_images():
            raise InputError(frame.color_path, "the learned abstraction needs the colour image (not present)")
        return self._network.predict(frame.color())

    def render_abstract(self, frame, class_ids: list[int], T_cam_obj: np.ndarray) -> np.ndarray | None:
        """(H, W, D) float32 abstract image A_R of the objects at ``T_cam_obj`` (N, 4, 4); None for ``none``."""
        if self.abstraction == "none" or not class_ids:
            return None
        w, h = self.image_size(frame)
        return self.renderer(w, h).render([self.mesh(c) for c in class_ids], np.asarray(T_cam_obj), frame.K).feat

    def _refine(self, frame, present: list[int], estimates: dict) -> tuple[dict[int, np.ndarray], int]:
        from refiner.refine import RefineConfig, refine_scene

        w, h = self.image_size(frame)
        A_obs, obs_mask = self.observe(frame, w, h)
        T_init = np.stack([np.asarray(estimates[c], dtype=np.float64) for c in present])
        cfg = RefineConfig.preset(self.config.refine_preset,
                                  iterations=self.config.iterations)
        result = refine_scene(self.renderer(w, h), [self.mesh(c) for c in present], T_init, frame.K, A_obs, cfg,
                              obs_mask=obs_mask)
        poses = np.asarray(result.poses, dtype=np.float64)
        return {c: poses[i] for i, c in enumerate(present)}, self.config.iterations


def build_pipeline(config) -> Pipeline:
    """The product's pipeline factory (``RunConfig.pipeline = "bench.pipeline:build_pipeline"``)."""
    return Pipeline(config)


