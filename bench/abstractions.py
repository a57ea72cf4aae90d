"""The abstraction of a run (``RunConfig.abstraction``) as an object: what the meshes carry, and what a frame
is observed as. :func:`make_abstraction` builds one; :class:`bench.pipeline.Pipeline` holds it and delegates.

One interface (:class:`Abstraction`):
- ``annotate(class_id, mesh) -> mesh``: the mesh with the features LightDR renders into A_R;
- ``observe(frame, w, h, renderer_for, mesh_of, classes) -> (A_obs (D, H, W) torch float32, label (H, W)
  torch long or None)``: the observed abstract image and class-id label map (0 = background);
- ``describe() -> dict``: its entries of :meth:`bench.pipeline.Pipeline.describe` (part of the run hash);
- ``check_inputs(dataset)``: fail before any work when the dataset or checkpoint cannot feed it;
- ``name`` (the ``RunConfig.abstraction`` string), ``refines`` (does it move poses without a depth term),
  ``has_features`` (do the meshes carry features, i.e. has A_R channels).

Kinds:
- :class:`LearnedFeatures` (``learned``, the method): image -> network -> A_O; mesh features by the
  checkpoint's objective (fused descriptors in ``<checkpoint dir>/fused`` for ``contrastive``,
  :func:`refiner.abstraction.coords.coordinate_features` for ``coords``).
- :class:`OracleFeatures` (``oracle``, a diagnostic): A_O rendered from the annotated meshes at GT poses.
- :class:`TextureFeatures` (``texture``): A_O is the colour image, the meshes carry their texture maps' colours, and
  the object masks come from the poses (:mod:`refiner.abstraction.texture`); no network. The default on real frames.
- :class:`NoAbstraction` (``none``): no channels and no label (the depth term alone, or no refinement).

An abstraction whose masks follow the poses (``segments_at_poses``) also has ``observe_at(frame, A_full, renderer,
meshes, T, K)`` (A_O and the observed instance map at poses ``T``) and ``round_iterations(n)`` (the refinement's
rounds).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from bench.errors import InputError
from bench.paths import DESCRIPTOR_CHECKPOINT, SEGMENTATION_CHECKPOINT_NAME

MASK_REFINEMENTS = ("grabcut", "none")
DEFAULT_MASK_REFINEMENT = "grabcut"
"""Learned abstraction: ``grabcut`` (default) restricts the label map to the init's classes and snaps each mask to
image edges (:mod:`refiner.abstraction.segmentation`); ``none`` keeps the network's plain argmax. Chosen on the
validation sets of ``results/descriptors/README.md``."""


class Abstraction:
    """The interface; see the module docstring."""

    name = ""
    refines = True
    has_features = True
    segments_at_poses = False

    def __init__(self, device: str = "cpu"):
        self.device = device

    def annotate(self, class_id: int, mesh):
        """The mesh of ``class_id`` as LightDR renders it for this abstraction."""
        return mesh

    def observe(self, frame, w: int, h: int, renderer_for, mesh_of, classes=None):
        """(A_obs (D, H, W) torch, class-id label (H, W) long torch or None) of ``frame`` at ``w`` x ``h``.

        Args:
            renderer_for: ``(w, h) -> GBufferRenderer`` (built on demand).
            mesh_of: ``class_id -> annotated mesh`` (cached by the caller).
            classes: the class ids the initialization reports present (None = all).
        """
        raise NotImplementedError

    def describe(self) -> dict:
        """Entries this abstraction adds to the pipeline's description (none by default)."""
        return {}

    def check_inputs(self, dataset) -> None:
        """Raise :class:`InputError` when ``dataset`` cannot feed this abstraction (nothing to check here)."""

    def training_domains(self) -> dict[str, str]:
        """``{network file name: training domain}`` of the networks this abstraction runs (none here)."""
        return {}


class NoAbstraction(Abstraction):
    """``none``: no features, D = 0, no label map; poses move only under a depth term."""

    name = "none"
    refines = False
    has_features = False

    def observe(self, frame, w, h, renderer_for, mesh_of, classes=None):
        import torch

        return torch.zeros((0, h, w), dtype=torch.float32, device=self.device), None


class OracleFeatures(Abstraction):
    """``oracle``: meshes with :func:`refiner.oracle.oracle_features`; A_O and the label rendered at GT."""

    name = "oracle"

    def annotate(self, class_id, mesh):
        from refiner.oracle import oracle_features

        return mesh.with_features(oracle_features(mesh))

    def observe(self, frame, w, h, renderer_for, mesh_of, classes=None):
        import torch

        from refiner.oracle import OracleAbstraction

        meshes = [mesh_of(o.class_id) for o in frame.objects]  # every GT object is in the image
        T_gt = np.stack([o.T_cam_obj for o in frame.objects])
        A_obs, inst = OracleAbstraction(renderer_for(w, h), meshes, self.device).observe(
            T_gt, frame.K, return_inst=True
        )
        class_of = torch.tensor([0] + [int(o.class_id) for o in frame.objects], device=inst.device)
        return A_obs, class_of[inst]


GroundTruthFeatures = OracleFeatures
"""Deprecated name of :class:`OracleFeatures` (kept so that old imports still work)."""


class TextureFeatures(Abstraction):
    """``texture``: the colour image against the models' texture colours, the masks segmented at the poses.

    Args:
        texture_of: ``class_id -> texture map path`` (:meth:`bench.datasets.ycbv.YCBVideo.texture_path`).
        class_ids: the dataset's class ids (their maps' sha256 enter the run hash).
        settings: :class:`refiner.abstraction.texture.PoseSegmentation` (None: its defaults).
    """

    name = "texture"
    segments_at_poses = True

    def __init__(self, texture_of, class_ids, device: str = "cpu", settings=None):
        from refiner.abstraction.texture import PoseSegmentation

        super().__init__(device)
        self.texture_of = texture_of
        self.class_ids = [int(c) for c in class_ids]
        self.settings = PoseSegmentation() if settings is None else settings

    def annotate(self, class_id, mesh):
        from refiner.abstraction.texture import texture_vertex_features
        from refiner.mesh import MeshFileError

        path = Path(self.texture_of(class_id))
        if mesh.uv is None:
            raise InputError(path.parent, f"mesh {mesh.name!r} has no UV coordinates for its texture map", "models")
        try:
            texture = mesh.with_texture(path).texture
        except (MeshFileError, ValueError) as err:
            raise InputError(path, str(err), "texture") from None
        return mesh.with_features(texture_vertex_features(mesh.uv, texture))

    def observe(self, frame, w, h, renderer_for, mesh_of, classes=None):
        """(A_obs (3, H, W), None): the colour image, unmasked; the masks come from :meth:`observe_at`."""
        from refiner.abstraction.texture import colour_observation

        if not frame.has_color():
            raise InputError(frame.color_path, "the texture abstraction needs the colour image (not present)")
        return colour_observation(frame.color(), self.settings.blur_px).to(self.device), None

    def observe_at(self, frame, A_full, renderer, meshes, T_cam_obj: np.ndarray, K: np.ndarray) -> tuple:
        """(A_obs (3, H, W), observed instance map (H, W) int32, i + 1 = ``meshes[i]``): the objects segmented around
        their poses ``T_cam_obj`` and the colour image ``A_full`` (:meth:`observe`) inside their masks, each object's
        colours matched to its texture's (:func:`refiner.abstraction.texture.match_colour_gain`)."""
        import torch

        from refiner.abstraction.texture import match_colour_gain, segment_at_poses

        T = np.asarray(T_cam_obj, dtype=np.float64)
        rendered = renderer.render(meshes, T, K)
        order = np.argsort(T[:, 2, 3], kind="stable")
        inst = segment_at_poses(frame.color(), np.asarray(rendered.inst), order, self.settings.grabcut)
        if self.settings.colour_gain:
            return match_colour_gain(A_full, inst, rendered.feat, rendered.inst), inst
        return A_full * torch.as_tensor(inst > 0).to(A_full.device), inst

    def round_iterations(self, iterations: int) -> list[int]:
        return self.settings.round_iterations(iterations)

    def describe(self) -> dict:
        """The texture maps' combined sha256 and the segmentation settings (part of the run hash)."""
        import hashlib

        from bench.file_digests import file_digests

        paths = [self.texture_of(c) for c in self.class_ids]
        digests = file_digests(paths)
        if digests is None:
            raise InputError(None, "a texture map cannot be read", "texture")
        return {
            "texture": {
                "maps_sha256": hashlib.sha256(b"".join(digests)).hexdigest(),
                "segmentation": self.settings.describe(),
            }
        }

    def check_inputs(self, dataset) -> None:
        """Every class has a texture map and the frames have colour images."""
        for class_id in range(1, len(dataset.class_names) + 1):
            dataset.texture_path(class_id)
        if len(dataset) and not dataset.frame(0).has_color():
            raise InputError(
                dataset.frame(0).color_path,
                "the texture abstraction needs the colour images, and this dataset has none (evaluation-only "
                "data): use `bench eval` to score the initialization, or --abstraction none",
            )


class LearnedFeatures(Abstraction):
    """``learned``: the descriptor network's A_O (and label map), mesh features by the checkpoint's objective.

    Args:
        checkpoint: the descriptor checkpoint (``descriptor_net.pt``).
        class_names: the dataset's class names (index ``class_id - 1``; keys of the fused features).
        segmentation_checkpoint: the observed label map's network (None: the descriptor net's own head).
        mask_refinement: ``grabcut`` (label map restricted to the init's classes, snapped to edges) or ``none``.
    """

    name = "learned"

    def __init__(
        self,
        checkpoint: Path,
        class_names,
        device: str = "cpu",
        segmentation_checkpoint=None,
        mask_refinement: str = "none",
    ):
        super().__init__(device)
        self.checkpoint = Path(checkpoint)
        self.class_names = list(class_names)
        self.segmentation_checkpoint = segmentation_checkpoint
        self.mask_refinement = mask_refinement
        self._objective = None
        self._mask_settings = None  # refiner.abstraction.segmentation.MaskRefinement for "grabcut" (on first use)
        self._network = None

    @property
    def objective(self) -> str:
        """``contrastive`` or ``coords``, read from the checkpoint on first use."""
        if self._objective is None:
            from refiner.abstraction.training import checkpoint_objective

            try:
                self._objective = checkpoint_objective(self.checkpoint)
            except (ValueError, OSError, RuntimeError) as err:
                raise InputError(self.checkpoint, str(err), "--checkpoint") from None
        return self._objective

    @property
    def fused_dir(self) -> Path:
        from bench.paths import FUSED_DIR_NAME

        return self.checkpoint.parent / FUSED_DIR_NAME

    def annotate(self, class_id, mesh):
        if self.objective == "coords":
            from refiner.abstraction.coords import coordinate_features

            return mesh.with_features(coordinate_features(mesh))
        from refiner.abstraction import load_fused_features

        return mesh.with_features(load_fused_features(self.fused_dir)[self.class_names[class_id - 1]])

    def observe(self, frame, w, h, renderer_for, mesh_of, classes=None):
        return self.predict(frame, classes)

    @property
    def mask_settings(self):
        """The GrabCut settings of ``mask_refinement="grabcut"``, None for ``none`` (the plain argmax)."""
        if self._mask_settings is None and self.mask_refinement == "grabcut":
            from refiner.abstraction.segmentation import MaskRefinement

            self._mask_settings = MaskRefinement()
        return self._mask_settings

    def predict(self, frame, classes=None):
        """(A_obs (D, H, W) torch, predicted class-id label (H, W) long torch), the label restricted to
        ``classes`` (None = all) and refined per ``mask_refinement``; the network is built on first use."""
        if self._network is None:
            from refiner.abstraction import LearnedAbstraction

            self._network = LearnedAbstraction(
                self.checkpoint,
                device=self.device,
                segmentation_checkpoint=self.segmentation_checkpoint,
                mask_refinement=self.mask_settings,
            )
        if not frame.has_color():
            raise InputError(frame.color_path, "the learned abstraction needs the colour image (not present)")
        return self._network.predict(frame.color(), classes if self.mask_settings is not None else None)

    def describe(self) -> dict:
        from data_manifests import file_sha256

        d = {
            "checkpoint": str(self.checkpoint),
            "checkpoint_sha256": file_sha256(self.checkpoint),
            "objective": self.objective,
        }
        if self.segmentation_checkpoint is not None or self.mask_refinement != "none":
            d["segmentation"] = self._segmentation_settings()  # absent: the network's own argmax
        return d

    def _segmentation_settings(self) -> dict:
        """How the observed label map is made (part of the run hash)."""
        from data_manifests import file_sha256

        seg, mask = self.segmentation_checkpoint, self.mask_settings
        return {
            "checkpoint": None if seg is None else str(seg),
            "checkpoint_sha256": None if seg is None else file_sha256(seg),
            "classes": "the initialization's" if mask is not None else "all",
            "mask_refinement": None if mask is None else mask.describe(),
        }

    def training_domains(self) -> dict[str, str]:
        """The recorded training domain of the descriptor network and of the segmentation network (if any)."""
        from refiner.abstraction.training import checkpoint_training_domain

        out = {}
        for path, field in (
            (self.checkpoint, "--checkpoint"),
            (self.segmentation_checkpoint, "--segmentation-checkpoint"),
        ):
            if path is not None:
                try:
                    out[Path(path).name] = checkpoint_training_domain(path)
                except (ValueError, OSError, RuntimeError) as err:
                    raise InputError(path, str(err), field) from None
        return out

    def check_inputs(self, dataset) -> None:
        """The checkpoint (and the segmentation checkpoint, if any) loads, a contrastive one has ``fused/`` beside it,
        and the frames have colour images (labels are not needed: the label map is the segmentation network's)."""
        from bench.checkpoint import load_checkpoint_network

        load_checkpoint_network(self.checkpoint, "cpu")
        if self.segmentation_checkpoint is not None:
            load_checkpoint_network(self.segmentation_checkpoint, "cpu", field="--segmentation-checkpoint")
        if self.objective == "contrastive" and not self.fused_dir.is_dir():
            raise InputError(
                self.fused_dir,
                f"no fused features beside the checkpoint (make them with `bench fuse --checkpoint {self.checkpoint}`)",
                "--checkpoint",
            )
        if len(dataset) and not dataset.frame(0).has_color():
            raise InputError(
                dataset.frame(0).color_path,
                "the learned abstraction needs the colour images, "
                "and this dataset has none (evaluation-only data): use `bench eval` to score the "
                "initialization, or --abstraction oracle|none",
            )


def domain_warning(abstraction: Abstraction, dataset) -> str | None:
    """One line when a network of ``abstraction`` was trained on another domain than ``dataset``'s frames
    (synthetic: the dataset has ``arc6d_synth.json``; real otherwise), naming what to use instead; None when
    every network has seen the data's domain (or the abstraction runs no network)."""
    from refiner.training_defaults import domain_covers

    data = "synthetic" if dataset.synthetic else "real"
    unseen = {
        name: domain for name, domain in abstraction.training_domains().items() if not domain_covers(domain, data)
    }
    if not unseen:
        return None
    trained = " and ".join(f"{name} ({domain} frames only)" for name, domain in unseen.items())
    if data == "real":
        instead = (
            "use the depth-only baseline (--abstraction none --depth-weight 1) or --refine-preset rgbd, "
            "or a network trained on real frames"
        )
    else:
        instead = (
            "use a network trained on synthetic frames (the shipped bench/networks/descriptor_net.pt) "
            "or the depth-only baseline (--abstraction none --depth-weight 1)"
        )
    shown = "SYNTHETIC" if data == "synthetic" else "real"
    return (
        f"warning: these are {shown} frames, but the abstraction was trained on {trained}: expect the "
        f"poses to get worse; {instead}"
    )


def default_checkpoint() -> Path | None:
    """The shipped descriptor network, :data:`bench.paths.DESCRIPTOR_CHECKPOINT` (its fused features in ``fused/``
    beside it), None if it is missing."""
    return DESCRIPTOR_CHECKPOINT if DESCRIPTOR_CHECKPOINT.is_file() else None


def default_segmentation_checkpoint(descriptor_checkpoint: Path) -> Path | None:
    """The ``segmentation``-objective checkpoint shipped beside a descriptor checkpoint, None if there is none."""
    path = Path(descriptor_checkpoint).parent / SEGMENTATION_CHECKPOINT_NAME
    return path if path.is_file() else None


def make_abstraction(config, dataset) -> Abstraction:
    """The abstraction ``config.abstraction`` names (a :class:`bench.runner.RunConfig`), its learned settings
    read from ``config.extra`` (``checkpoint``, ``segmentation_checkpoint``, ``mask_refinement``) with the
    defaults above; ``dataset`` gives the class names. Raises :class:`InputError` for a
    missing checkpoint or an unknown mask refinement."""
    if config.abstraction == "none":
        return NoAbstraction(config.device)
    if config.abstraction == "oracle":
        return OracleFeatures(config.device)
    if config.abstraction == "texture":
        return TextureFeatures(dataset.texture_path, range(1, len(dataset.class_names) + 1), config.device)
    return _learned(config, dataset)


def _learned(config, dataset) -> LearnedFeatures:
    from bench.paths import GET_A_NETWORK, shipped_network

    ckpt = config.extra_value("checkpoint")
    if ckpt is None:
        ckpt = shipped_network()  # InputError when it is missing: never a silent switch to another abstraction
    elif not Path(ckpt).is_file():
        raise InputError(ckpt, "learned-abstraction checkpoint not found: " + GET_A_NETWORK, "--checkpoint")
    seg = config.extra_value("segmentation_checkpoint")
    seg = None if seg == "none" else Path(seg) if seg is not None else default_segmentation_checkpoint(ckpt)
    if seg is not None and not seg.is_file():
        raise InputError(seg, "segmentation checkpoint not found", "--segmentation-checkpoint")
    refinement = config.extra_value("mask_refinement", DEFAULT_MASK_REFINEMENT)
    if refinement not in MASK_REFINEMENTS:
        raise InputError(None, f"choose one of {MASK_REFINEMENTS}, got {refinement!r}", "--mask-refinement")
    return LearnedFeatures(Path(ckpt), dataset.class_names, config.device, seg, refinement)
