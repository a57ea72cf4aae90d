"""The two abstraction pipelines of the paper (Sec. V).

- Abstraction-render (default): :class:`LearnedAbstraction` maps the observed RGB image to A_O once per frame;
  feature-annotated meshes (see :mod:`refiner.abstraction.fusion`) give A_R through LightDR.
- Render-abstraction (the paper's first variant): :class:`RenderAbstraction` is an ``abstract_render`` callable
  for :func:`refiner.refine.refine_scene`: the G-buffer of *colour-annotated* meshes (per-vertex RGB in
  ``Mesh.features``, see :func:`color_meshes`) is the rendered RGB image I_R, the network maps it to A_R, and
  ``backward`` propagates dL/dA_R through the network to dL/dI_R by autograd.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from refiner.abstraction.network import normalize_rgb, uint8_to_input
from refiner.abstraction.training import load_network

FUSED_SUFFIX = ".npz"


class LearnedAbstraction:
    """Observed image -> A_O with a trained :class:`DescriptorNet` checkpoint.

    ``predict(rgb (H, W, 3) uint8, classes) -> (A_obs (D, H, W) float32 torch, label (H, W) long)`` on ``device``.
    The label map comes from the segmentation head of ``segmentation_checkpoint`` (a ``segmentation``-objective
    network, :class:`refiner.abstraction.training.SegmentationTrainer`) when given, else from the descriptor
    network's own head; its argmax runs over the background and ``classes`` only (the classes the initialization
    reports present; None = all) and each class's mask is snapped to image edges by ``mask_refinement``
    (:mod:`refiner.abstraction.segmentation`; None = the argmax as it is). Pixels labelled background are set to 0
    in A_obs when ``mask_background`` (the network is trained towards 0 there).
    ``network_width_px`` / ``segmentation_width_px``: the image is resized to this width (aspect kept) before the
    descriptor / segmentation network and the outputs are resized back (default: the checkpoint's training width,
    so objects appear at the trained scale).
    """

    def __init__(
        self,
        checkpoint_path: str | Path,
        device: str = "cpu",
        mask_background: bool = True,
        channels_last: bool = True,
        network_width_px: int | None = None,
        segmentation_checkpoint: str | Path | None = None,
        segmentation_width_px: int | None = None,
        mask_refinement=None,
    ):
        self.device = torch.device(device)
        self.channels_last = channels_last
        self.net, self.network_width_px = self._load(checkpoint_path, network_width_px)
        self.seg_net, self.segmentation_width_px = (None, None)
        if segmentation_checkpoint is not None:
            self.seg_net, self.segmentation_width_px = self._load(segmentation_checkpoint, segmentation_width_px)
        elif segmentation_width_px is not None:
            raise ValueError("segmentation_width_px needs a segmentation_checkpoint")
        self.mask_background = mask_background
        self.mask_refinement = mask_refinement
        self.checkpoint_path = Path(checkpoint_path)

    def _load(self, path, width_px):
        net = load_network(path, self.device)
        trained = getattr(net, "checkpoint_extra", {}).get("resolution")
        if self.channels_last:
            net = net.to(memory_format=torch.channels_last)
        return net, width_px or (int(trained[0]) if trained else None)

    @property
    def descriptor_dim(self) -> int:
        return self.net.descriptor_dim

    @torch.no_grad()
    def predict(self, rgb: np.ndarray, classes=None) -> tuple[torch.Tensor, torch.Tensor]:
        """rgb (H, W, 3) uint8 -> (A_obs (D, H, W) float32, label (H, W) long class ids, 0 = background);
        ``classes``: the class ids that may appear (None = all)."""
        from refiner.abstraction.segmentation import refine_label, restrict_to_classes

        desc, seg = predict_dense(self.net, rgb, self.network_width_px, self.device, self.channels_last)
        if self.seg_net is not None:
            seg = predict_dense(self.seg_net, rgb, self.segmentation_width_px, self.device, self.channels_last)[1]
        label = restrict_to_classes(seg, classes)
        if self.mask_refinement is not None and self.mask_refinement.iterations:
            present = [int(c) for c in (classes if classes is not None else torch.unique(label).tolist()) if int(c) > 0]
            label = torch.as_tensor(
                refine_label(rgb, label.cpu().numpy(), present, self.mask_refinement), device=desc.device
            )
        if self.mask_background:
            desc = desc * (label > 0)
        return desc, label

    def __call__(self, rgb: np.ndarray) -> torch.Tensor:
        return self.predict(rgb)[0]


@torch.no_grad()
def predict_dense(
    net, rgb: np.ndarray, network_width_px: int | None = None, device="cpu", channels_last: bool = False
) -> tuple[torch.Tensor, torch.Tensor]:
    """Network outputs at the image's resolution: rgb (H, W, 3) uint8 -> (desc (D, H, W) float32,
    seg (C, H, W) logits). The image is resized to ``network_width_px`` (aspect kept) before the network and
    the outputs are resized back bilinearly (None: no resizing)."""
    h, w = rgb.shape[:2]
    x = uint8_to_input(rgb).to(device)
    resize = network_width_px is not None and network_width_px != w
    if resize:
        assert network_width_px is not None
        size = (max(32, round(h * network_width_px / w)), network_width_px)
        x = F.interpolate(x, size=size, mode="bilinear", align_corners=False, antialias=True)
    if channels_last:
        x = x.contiguous(memory_format=torch.channels_last)
    desc, seg = net(x)
    if resize:
        desc = F.interpolate(desc, size=(h, w), mode="bilinear", align_corners=False)
        seg = F.interpolate(seg, size=(h, w), mode="bilinear", align_corners=False)
    return desc[0].float().contiguous(), seg[0].float()


class RenderAbstraction:
    """``abstract_render`` for :func:`refiner.refine.refine_scene` (render-abstraction pipeline).

    ``__call__(gbuf)`` with ``gbuf.feat`` (H, W, 3) float RGB in [0, 1] (colour-annotated meshes) ->
    ``(image (3, H, W), A_R (D, H, W), backward)``; background pixels get ``background_rgb``;
    ``backward(dL_dA_R (D, H, W)) -> dL_dimage (3, H, W)`` by autograd through the network (eval mode).
    """

    def __init__(self, abstraction: LearnedAbstraction, background_rgb: tuple[float, float, float] = (0.0, 0.0, 0.0)):
        self.net = abstraction.net
        self.device = abstraction.device
        self.background = torch.tensor(background_rgb, dtype=torch.float32, device=self.device).view(3, 1, 1)

    def __call__(self, gbuf):
        if gbuf.feat is None or gbuf.feat.shape[-1] != 3:
            raise ValueError("RenderAbstraction needs colour-annotated meshes (per-vertex RGB features, D = 3)")
        feat = torch.as_tensor(gbuf.feat, dtype=torch.float32, device=self.device).permute(2, 0, 1)
        fg = torch.as_tensor(gbuf.inst > 0, device=self.device)[None]
        image = torch.where(fg, feat.clamp(0.0, 1.0), self.background).contiguous()
        leaf = image.detach().clone().requires_grad_(True)
        with torch.enable_grad():
            desc, _ = self.net(normalize_rgb(leaf[None]))
        A_R = desc[0]

        def backward(dL_dA_R: torch.Tensor) -> torch.Tensor:
            (grad,) = torch.autograd.grad(A_R, leaf, grad_outputs=dL_dA_R.to(A_R.dtype), retain_graph=True)
            return grad

        return image, A_R.detach(), backward


def color_meshes(meshes) -> list:
    """Meshes with per-vertex RGB in [0, 1] as ``features`` (V, 3): texture sampled at the vertex UV
    (nearest texel, OBJ v-up convention), or mid grey for untextured meshes."""
    out = []
    for mesh in meshes:
        if mesh.texture is not None and mesh.uv is not None:
            th, tw = mesh.texture.shape[:2]
            u = np.clip(np.rint(mesh.uv[:, 0] * (tw - 1)), 0, tw - 1).astype(np.int64)
            v = np.clip(np.rint((1.0 - mesh.uv[:, 1]) * (th - 1)), 0, th - 1).astype(np.int64)
            rgb = mesh.texture[v, u].astype(np.float32) / 255.0
        else:
            rgb = np.full((len(mesh.vertices), 3), 0.5, np.float32)
        out.append(mesh.with_features(rgb))
    return out


def load_fused_features(directory: str | Path) -> dict[str, np.ndarray]:
    """{class_name: per-vertex descriptors (V, D) float32} from the ``<class_name>.npz`` files of
    :func:`save_fused` in ``directory``."""
    directory = Path(directory)
    if not directory.is_dir():
        raise FileNotFoundError(f"{directory}: no such fused-feature folder")
    out = {}
    for path in sorted(directory.glob("*" + FUSED_SUFFIX)):
        with np.load(path, allow_pickle=False) as data:
            if "features" not in data or "vertex_count" not in data:
                raise ValueError(f"{path}: missing 'features' or 'vertex_count'")
            feats = data["features"].astype(np.float32)
            if feats.ndim != 2 or feats.shape[0] != int(data["vertex_count"]):
                raise ValueError(
                    f"{path}: field 'features' has shape {feats.shape}, vertex_count {int(data['vertex_count'])}"
                )
            out[path.stem] = feats
    return out


def save_fused(
    directory: str | Path, class_name: str, features: np.ndarray, checkpoint_sha256: str, info: dict | None = None
) -> Path:
    """Write ``<directory>/<class_name>.npz`` with per-vertex ``features`` (V, D) float32,
    ``vertex_count``, ``checkpoint_sha256`` and fusion info (voxel size, counts)."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / f"{class_name}{FUSED_SUFFIX}"
    info = info or {}
    np.savez_compressed(
        path,
        features=np.asarray(features, np.float32),
        vertex_count=np.int64(len(features)),
        checkpoint_sha256=np.str_(checkpoint_sha256),
        **{k: np.asarray(v) for k, v in info.items()},  # type: ignore[arg-type]  # numpy's stubs: named arrays
    )
    return path
