"""Named refinement settings: the one home of the presets (torch-free, so the CLI can list them cheaply).

Each preset is a dict of :class:`refiner.refine.RefineConfig` field overrides; every preset keeps the paper's
AdaGrad lr 1e-2, decay 0.99 and :data:`DEFAULT_ITERATIONS` (50) iterations.

- ``paper``: exactly the paper's setting: AdaGrad per parameter on the object-frame δ in metres / radians, plain
  one-level loss over the union of the dilated masks, every iteration rendered at full resolution with the full
  meshes (``--render-detail`` does not change it).
- ``paper-lod``: the paper's optimiser and loss with the default render schedule (:data:`RENDER_DETAILS`
  ``lod``: coarse-to-fine with decimated meshes, about 2.5x faster on the CPU).
- ``ray-pyramid``: AdaGrad's state on ray-frame translation and radius-unit rotation, 5-level loss pyramid (a much
  larger basin with accurate features; a mask a few pixels off breaks it). Formerly ``arc6d``
  (:data:`PRESET_ALIASES`).
- ``robust``: ``ray-pyramid`` with the mask-robust loss (:mod:`refiner.silhouette`): features compared only where the
  rendered and observed masks agree and 2 px inside the observed mask, plus the dead-zone silhouette region term
  (4-px dead zone). Its settings were chosen on a validation set (``bench synth --seed 17``, 6 frames, oracle
  features with 3-px mask errors; ``results/mask_error_curve/``).
- ``rgb`` (the default): ``robust`` with block AdaGrad (``adagrad_state="block"``: one accumulator for an object's
  translation and one for its rotation, so a step keeps the gradient's direction; per parameter, the weakly
  observed depth along the viewing ray took steps as large as the well observed lateral shift, and drifted by
  1.6 cm from exact translations) and a 2-px silhouette dead zone. Chosen on the validation sets (seeds 11, 17, 31;
  72 frames, PoseCNN-like init, and the rotation basin on seeds 11 and 31), with the shipped segmentation network
  and GrabCut masks (``results/descriptors/README.md``); never on synth-mini or the reported seeds.
- ``rgbd``: ``rgb`` plus the depth term of :mod:`refiner.depth` at weight 1 (1 mm of depth error costs like 0.1
  abstract units). Chosen on real YCB-Video video 0000 (the validation video of ``../shared/ycbv_real``, init
  ``perturbed:15,0.02``; weights 0.3, 1 and 3 on ``rgb`` and weight 1 on ``ray-pyramid`` compared): the learned
  abstraction, trained on synthetic frames, misleads a lightly weighted depth term on real images (the former
  ``rgbd`` lost 6.4 ADD there). On synthetic frames, where the abstraction is accurate, ``ray-pyramid-depth`` gains
  more (docs/refinement.md, "RGB-D refinement").
- ``ray-pyramid-depth``: ``ray-pyramid``'s optimiser plus the depth term at weight 0.1 (the ``rgbd`` preset until
  the real-image validation), chosen on a synthetic validation set of its own seed (``bench synth --scenes 3
  --frames-per-scene 8 --seed 13``, PoseCNN-like init, learned abstraction; never on synth-mini).
"""

from __future__ import annotations

import warnings

FULL_RENDER = {"coarse_to_fine": (), "lod_faces": 0}
"""Every iteration at full resolution with the full meshes, as the paper renders (render detail ``full``)."""
REFINE_PRESETS: dict[str, dict] = {
    "paper": {"adagrad_state": "parameter", **FULL_RENDER},
    "paper-lod": {},
    "ray-pyramid": {"translation_frame": "ray", "rotation_unit": "radius", "loss_pyramid": 5},
    "robust": {
        "translation_frame": "ray",
        "rotation_unit": "radius",
        "loss_pyramid": 5,
        "feature_region": "agree",
        "feature_margin_px": 2,
        "silhouette_weight": 1.0,
        "silhouette_band_px": 4.0,
    },
    "ray-pyramid-depth": {
        "translation_frame": "ray",
        "rotation_unit": "radius",
        "loss_pyramid": 5,
        "depth_weight": 0.1,
    },
}
REFINE_PRESETS["rgb"] = {**REFINE_PRESETS["robust"], "adagrad_state": "block", "silhouette_band_px": 2.0}
REFINE_PRESETS["rgbd"] = {**REFINE_PRESETS["rgb"], "depth_weight": 1.0}
PRESET_NAMES: tuple[str, ...] = tuple(REFINE_PRESETS)
PRESET_ALIASES: dict[str, str] = {"arc6d": "ray-pyramid"}
"""Deprecated preset names -> the preset each now is (the same settings): old commands and records keep working."""
RENDER_DETAILS: dict[str, dict] = {
    "lod": {},
    "full": dict(FULL_RENDER),
}
"""How finely every iteration renders, on top of any preset (``bench run --render-detail``): ``lod`` (the default,
:class:`refiner.refine.RefineConfig`'s own: the coarse-to-fine schedule 1/4, 1/2, then full resolution, a third
of the iterations each, with meshes decimated to ``lod_faces`` faces, :mod:`refiner.lod`; about 2.5x faster on
the CPU, the refined AUCs within a few tenths of a point) or ``full`` (every iteration at full resolution with
the full meshes, as the paper describes it)."""
DEFAULT_RENDER_DETAIL = "lod"
DEFAULT_PRESET = "rgb"
DEFAULT_ITERATIONS = 50
"""Refinement iterations per frame (the paper's): the default of ``RefineConfig``, ``RunConfig`` and every CLI."""


def resolve_preset(name: str) -> str:
    """The preset ``name`` stands for: itself, or for a deprecated alias (:data:`PRESET_ALIASES`) the preset it
    was renamed to, with a :class:`DeprecationWarning`. Unknown names are returned as they are (callers check)."""
    if name in PRESET_ALIASES:
        warnings.warn(
            f"refinement preset {name!r} is deprecated; it is {PRESET_ALIASES[name]!r} (the same setting)",
            DeprecationWarning,
            stacklevel=2,
        )
        return PRESET_ALIASES[name]
    return name


def preset_settings(name: str) -> dict:
    """The :class:`refiner.refine.RefineConfig` overrides of preset ``name`` (an alias allowed); KeyError if unknown."""
    return REFINE_PRESETS[resolve_preset(name)]
