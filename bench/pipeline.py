"""The refinement pipeline of a run, built from a :class:`bench.runner.RunConfig`.

dataset (``bench.datasets.YCBVideo``) + initialization (``bench.inits.load_init``) + meshes + abstraction
+ LightDR settings -> ``refine_frame(frame, estimates) -> list[ObjectResult]`` (one per GT object).

Abstractions (``config.abstraction``; the classes of :mod:`bench.abstractions`):
- ``learned``: the method. Observed image -> network -> A_O once per frame; feature-annotated meshes
  -> LightDR -> A_R every iteration. The mesh features follow the checkpoint's training objective: the fused
  descriptors in ``<checkpoint dir>/fused`` (``contrastive``) or the regression target itself,
  :func:`refiner.abstraction.coords.coordinate_features` (``coords``).
- ``texture``: A_O is the colour image, the meshes carry their texture maps' colours; the object masks are
  segmented around the objects at the current poses, and the refinement runs in rounds that segment again at the
  poses the round before reached (:mod:`refiner.abstraction.texture`). No network; the default on real frames.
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

from bench.abstractions import (  # noqa: F401  (re-exported: the pipeline's settings of its abstraction)
    DEFAULT_MASK_REFINEMENT,
    MASK_REFINEMENTS,
    default_checkpoint,
    default_segmentation_checkpoint,
)
from bench.errors import InputError

DEFAULT_IMAGE_SIZE = (640, 480)  # (width, height) of YCB-Video frames, used when a frame has no image
DEFAULT_ACCEPT_CHECK = True
"""The acceptance check (:mod:`bench.accept`) after every refinement; ``bench run --no-accept-check`` keeps
every refined pose (``extra["accept_check"] = False``)."""
NO_OBSERVED_MASK = {"feature_region": "union", "feature_margin_px": 0, "silhouette_weight": 0.0}
"""RefineConfig overrides when the abstraction observes no label map (``none``, the depth term alone): the loss
terms that compare with observed object pixels are off, so the depth-only baseline runs with any preset."""


@dataclass
class ObjectResult:
    """Refinement outcome of one GT object of a frame.

    ``T_init`` / ``T_refined``: (4, 4) float64 object-to-camera, metres (None for a miss); ``T_refined`` is
    the pose the object keeps: the optimiser's, ``T_optimised``, unless the acceptance check sent it back to
    ``T_init``;
    ``status``: ``ok`` | ``miss`` (no initial estimate) | ``error`` (with ``error`` text);
    the acceptance check (:mod:`bench.accept`; ``accept_basis`` ``""`` when it did not run): ``accepted``,
    ``accept_basis`` (one of :data:`bench.accept.BASES`), ``accept_score_init`` / ``accept_score_refined`` (the
    summed score of each pose, lower is better) and each term's score of both poses (NaN where absent).
    """

    class_id: int
    T_init: np.ndarray | None
    T_refined: np.ndarray | None
    iterations: int
    status: str
    error: str = ""
    T_optimised: np.ndarray | None = None
    accepted: bool = True
    accept_basis: str = ""
    accept_score_init: float = float("nan")
    accept_score_refined: float = float("nan")
    depth_score_init: float = float("nan")
    depth_score_refined: float = float("nan")
    mask_score_init: float = float("nan")
    mask_score_refined: float = float("nan")
    edge_score_init: float = float("nan")
    edge_score_refined: float = float("nan")


class Pipeline:
    """Refines the estimates of one frame at a time (all objects of a frame jointly).

    ``abstraction`` is a :class:`bench.abstractions.Abstraction` (built by
    :func:`bench.abstractions.make_abstraction` from the config); the pipeline delegates to it.
    """

    def __init__(self, config):
        from bench.abstractions import make_abstraction
        from bench.datasets import YCBVideo
        from bench.inits import load_init

        self.config = config
        self.dataset = YCBVideo(config.data_root, config.keyframes)
        self.init = load_init(config.init, self.dataset)
        self.abstraction = make_abstraction(config, self.dataset)
        self.depth_weight = effective_depth_weight(config)
        self.refines = self.abstraction.refines or self.depth_weight > 0
        self.accept_check = bool(config.extra_value("accept_check", DEFAULT_ACCEPT_CHECK))
        self._meshes: dict[int, object] = {}
        self._renderers: dict[tuple[int, int], object] = {}

    # ---- the learned abstraction's settings (None / "none" for the others) -----------------------------
    @property
    def checkpoint(self) -> Path | None:
        return getattr(self.abstraction, "checkpoint", None)

    @property
    def segmentation_checkpoint(self) -> Path | None:
        """The observed label map's network (None: the descriptor net's own head)."""
        return getattr(self.abstraction, "segmentation_checkpoint", None)

    @property
    def mask_refinement(self) -> str:
        return getattr(self.abstraction, "mask_refinement", "none")

    @property
    def objective(self) -> str | None:
        """``contrastive`` or ``coords`` for the learned abstraction (from its checkpoint), else None."""
        return getattr(self.abstraction, "objective", None)

    # ---- provenance -------------------------------------------------------------------------------------
    def describe(self) -> dict:
        """Abstraction, checkpoint hash, LightDR settings (written into run headers)."""
        d = {
            "abstraction": self.abstraction.name,
            "iterations": self.config.iterations,
            "device": self.config.device,
            "refines": self.refines,
            "refine_preset": self.config.refine_preset,
            "render_detail": self.config.render_detail,
        }
        if self.depth_weight > 0:  # only then: RGB-only runs keep their hashes
            d["depth_weight"] = self.depth_weight
        if self.refines:
            d["accept_check"] = self.accept_check
        d.update(self.abstraction.describe())
        return d

    # ---- resources (lazy) -------------------------------------------------------------------------------
    def mesh(self, class_id: int):
        """The mesh of a class as the abstraction annotates it (features where it needs them; geometry only, no
        texture: :func:`bench.mesh_cache.load_refinement_mesh`), cached."""
        if class_id not in self._meshes:
            from bench.mesh_cache import load_refinement_mesh

            self._meshes[class_id] = self.abstraction.annotate(
                class_id, load_refinement_mesh(self.dataset.mesh_path(class_id))
            )
        return self._meshes[class_id]

    def renderer(self, width: int, height: int):
        key = (int(width), int(height))
        if key not in self._renderers:
            from refiner.gbuffer import GBufferRenderer

            self._renderers[key] = GBufferRenderer(*key)
        return self._renderers[key]

    @staticmethod
    def image_size(frame) -> tuple[int, int]:
        if frame.has_color():
            return frame.color_size()
        return DEFAULT_IMAGE_SIZE

    def check_inputs(self) -> None:
        """Fail before any work when the dataset cannot feed the abstraction (e.g. no colour images, or the
        learned checkpoint does not load or has no fused features beside it) or the depth term."""
        self.abstraction.check_inputs(self.dataset)
        if self.depth_weight > 0 and len(self.dataset):
            self.check_depth(self.dataset.frame(0))

    def check_depth(self, frame) -> None:
        """The depth term needs every frame's depth image: a clear error naming the file when it is absent."""
        if not frame.depth_path.is_file():
            raise InputError(
                frame.depth_path,
                f"depth image not found, and the depth term is on (depth weight "
                f"{self.depth_weight:g}); run without --depth-weight / preset rgbd",
                "--depth-weight",
            )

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
        checked: dict[int, dict] = {}
        iterations = 0
        if present and self.refines:
            refined, iterations, checked = self._refine(frame, present, estimates)
        elif present:
            refined = {c: np.array(estimates[c], dtype=np.float64) for c in present}
        out = []
        for c in cids:
            T0 = estimates.get(c)
            if T0 is None:
                out.append(ObjectResult(c, None, None, 0, "miss"))
                continue
            T0 = np.asarray(T0, dtype=np.float64)
            extra = checked.get(c, {})
            kept = refined[c] if extra.get("accepted", True) else T0
            out.append(ObjectResult(c, T0, kept, iterations, "ok", T_optimised=refined[c], **extra))
        return out

    def observe(self, frame, w: int, h: int, classes=None):
        """(A_obs (D, H, W) torch, observed class-id label (H, W) long torch, 0 = background, or None) of the
        frame; ``none``: no channels (D = 0, the depth term alone) and no label. ``classes``: the class ids the
        initialization reports present (the learned label map is restricted to them; None = all)."""
        return self.abstraction.observe(frame, w, h, self.renderer, self.mesh, classes)

    def observation_at(self, frame, class_ids: list[int], T_cam_obj: np.ndarray) -> tuple:
        """(A_obs (D, H, W) torch, class-id label (H, W) int numpy, 0 = background) as the refinement observes the
        objects ``class_ids`` starting from the poses ``T_cam_obj`` (N, 4, 4): the texture abstraction's masks
        segmented at those poses, the learned label map restricted to ``class_ids``, the oracle's GT label; no
        label (all 0) for ``none``."""
        w, h = self.image_size(frame)
        A_obs, label = self.observe(frame, w, h, class_ids)
        if self.abstraction.segments_at_poses:
            meshes = [self.mesh(c) for c in class_ids]
            T = np.asarray(T_cam_obj)
            A_obs, inst = self.abstraction.observe_at(frame, A_obs, self.renderer(w, h), meshes, T, frame.K)
            return A_obs, np.array([0, *class_ids])[inst]
        return A_obs, (np.zeros((h, w), np.int64) if label is None else label.cpu().numpy())

    def predict(self, frame, classes=None):
        """Learned abstraction only: (A_obs (D, H, W) torch, predicted class-id label (H, W) torch long), the
        label restricted to ``classes`` (None = all) and refined per ``mask_refinement``."""
        predict = getattr(self.abstraction, "predict", None)
        if predict is None:
            raise ValueError(f"predict() needs the learned abstraction, not {self.abstraction.name!r}")
        return predict(frame, classes)

    def render_abstract(self, frame, class_ids: list[int], T_cam_obj: np.ndarray) -> np.ndarray | None:
        """(H, W, D) float32 abstract image A_R of the objects at ``T_cam_obj`` (N, 4, 4); None for ``none``."""
        if not self.abstraction.has_features or not class_ids:
            return None
        w, h = self.image_size(frame)
        return self.renderer(w, h).render([self.mesh(c) for c in class_ids], np.asarray(T_cam_obj), frame.K).feat

    def _refine(self, frame, present: list[int], estimates: dict) -> tuple[dict[int, np.ndarray], int, dict]:
        """(optimised poses per class, iterations done, the acceptance check's fields per class or {})."""
        from refiner.refine import refine_scene

        args, kwargs = self.refine_inputs(frame, present, estimates)
        if self.abstraction.segments_at_poses:
            poses, iterations = self._refine_in_rounds(frame, args, kwargs)
        else:
            result = refine_scene(*args, **kwargs)
            poses, iterations = np.asarray(result.poses, dtype=np.float64), result.iterations
        checked = self.acceptance(frame, present, args[2], poses, kwargs) if self.accept_check else {}
        return {c: poses[i] for i, c in enumerate(present)}, iterations, checked  # the updates done

    def _refine_in_rounds(self, frame, args: tuple, kwargs: dict) -> tuple[np.ndarray, int]:
        """(poses (N, 4, 4), iterations done) of a refinement in the abstraction's rounds: the first from the
        observation at the initialization (``args``, ``kwargs`` of :meth:`refine_inputs`), each later one from the
        objects segmented at the poses the round before reached."""
        from dataclasses import replace

        import torch

        from refiner.refine import refine_scene

        renderer, meshes, poses, K, A_obs, cfg = args
        A_full = None
        done = 0
        for r, n in enumerate(self.abstraction.round_iterations(cfg.iterations)):
            if r > 0:
                if A_full is None:
                    A_full = self.observe(frame, renderer.width, renderer.height)[0]
                A_obs, obs_inst = self.abstraction.observe_at(frame, A_full, renderer, meshes, poses, K)
                kwargs = {**kwargs, "obs_mask": torch.as_tensor(obs_inst > 0), "obs_inst": obs_inst}
            result = refine_scene(renderer, meshes, poses, K, A_obs, replace(cfg, iterations=n), **kwargs)
            poses, done = np.asarray(result.poses, dtype=np.float64), done + result.iterations
        return poses, done

    def acceptance(
        self, frame, present: list[int], T_init: np.ndarray, T_refined: np.ndarray, refine_kwargs: dict
    ) -> dict[int, dict]:
        """The acceptance check (:func:`bench.accept.check`) of the jointly refined objects ``present``: per class
        id, the :class:`ObjectResult` fields ``accepted``, ``accept_basis`` and the scores. The evidence: the
        frame's depth image where it has one (also in RGB-only runs), else the observed label map, plus the colour
        image's edges."""
        from bench import accept

        w, h = self.image_size(frame)
        meshes = [self.mesh(c) for c in present]
        renderer = self.renderer(w, h)
        depth = refine_kwargs.get("depth_obs")
        if depth is None and frame.depth_path.is_file():
            depth = frame.depth_m()
        if depth is not None and tuple(np.shape(depth)) != (h, w):
            depth = None
        rgb = frame.color() if frame.has_color() else None

        def render(T, which):
            return renderer.render([meshes[i] for i in which], T, frame.K)

        a, s0, s1 = accept.check(render, T_init, T_refined, depth, refine_kwargs.get("obs_inst"), rgb)
        return {
            c: {
                "accepted": bool(a.accepted[i]),
                "accept_basis": a.basis[i],
                "accept_score_init": float(a.score_init[i]),
                "accept_score_refined": float(a.score_refined[i]),
                "depth_score_init": float(s0.depth[i]),
                "depth_score_refined": float(s1.depth[i]),
                "mask_score_init": float(s0.mask[i]),
                "mask_score_refined": float(s1.mask[i]),
                "edge_score_init": float(s0.edge[i]),
                "edge_score_refined": float(s1.edge[i]),
            }
            for i, c in enumerate(present)
        }

    def refine_inputs(self, frame, present: list[int], estimates: dict) -> tuple[tuple, dict]:
        """``(args, kwargs)`` of :func:`refiner.refine.refine_scene` for the objects ``present`` (class ids with an
        estimate) of ``frame``: renderer, meshes, T_init (N, 4, 4), K, A_obs, the run's RefineConfig, and
        ``obs_mask`` / ``obs_inst`` / ``depth_obs`` (None where the abstraction or the preset has none). The
        observation is made here (the abstraction's per-frame work)."""
        import torch

        from refiner.presets import RENDER_DETAILS
        from refiner.refine import RefineConfig

        w, h = self.image_size(frame)
        A_obs, label = self.observe(frame, w, h, present)
        T_init = np.stack([np.asarray(estimates[c], dtype=np.float64) for c in present])
        obs_mask = obs_inst = None
        if self.abstraction.segments_at_poses:
            meshes = [self.mesh(c) for c in present]
            A_obs, obs_inst = self.abstraction.observe_at(frame, A_obs, self.renderer(w, h), meshes, T_init, frame.K)
            obs_mask = torch.as_tensor(obs_inst > 0)
        elif label is not None:
            label = label.cpu().numpy()
            obs_mask = torch.as_tensor(label > 0)
            obs_inst = np.zeros(label.shape, dtype=np.int32)  # i + 1 = present[i]; other classes count as none
            for i, c in enumerate(present):
                obs_inst[label == c] = i + 1
        overrides = NO_OBSERVED_MASK if obs_mask is None else {}
        cfg = RefineConfig.preset(
            self.config.refine_preset,
            iterations=self.config.iterations,
            depth_weight=self.depth_weight,
            **{**RENDER_DETAILS[self.config.render_detail], **overrides},
        )
        depth = None
        if self.depth_weight > 0:
            self.check_depth(frame)
            depth = frame.depth_m()
        return (
            (self.renderer(w, h), [self.mesh(c) for c in present], T_init, frame.K, A_obs, cfg),
            {"obs_mask": obs_mask, "obs_inst": obs_inst, "depth_obs": depth},
        )


def effective_depth_weight(config) -> float:
    """The run's depth weight: ``--depth-weight`` (``extra["depth_weight"]``) if given, else its preset's."""
    from refiner.presets import preset_settings  # torch-free: the run is planned before any torch import

    given = config.extra_value("depth_weight")
    return float(preset_settings(config.refine_preset).get("depth_weight", 0.0) if given is None else given)


def build_pipeline(config) -> Pipeline:
    """The product's pipeline factory (``RunConfig.pipeline = "bench.pipeline:build_pipeline"``)."""
    return Pipeline(config)
