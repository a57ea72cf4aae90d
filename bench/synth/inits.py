"""PoseCNN-like initialisations for the synthetic benchmark (toolbox ``results_PoseCNN_RSS2018`` content).

Error model (per ground-truth object, independent draws from a per-keyframe seeded generator):

* **miss** with probability ``p_miss``: the object gets no row (no detection; toolbox semantics: a failure).
* **gross failure** with probability ``p_gross``: a uniformly random rotation and a translation error of
  ``gross_trans_m`` (uniform range) in a uniformly random direction.
* otherwise a **regular error**:

  - rotation by an angle ``theta_deg ~ LogNormal(ln(rot_median_deg * s_c), rot_log_sigma)`` about a uniformly
    random axis through the object origin (camera frame); ``s_c = exp(N(0, class_log_sigma))`` is a fixed
    per-class difficulty factor seeded by the class name;
  - translation error ``N(0, lateral_sigma_m)`` along each of the two axes perpendicular to the viewing ray of
    the object origin and ``N(0, depth_sigma_m)`` along the ray (depth errors are larger than lateral ones).

Two parameter sets: :data:`POSECNN_RGB` (the "poses" field; tuned on the real YCB-Video test poses so the
pooled init AUC is about ADD 50 / ADD-S 75 as PoseCNN RGB-only) and :data:`POSECNN_ICP` (``poses_icp``, a much
tighter RGB-D/ICP-like init). The ICP draw shares the detection (miss) decision of the RGB draw.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from functools import lru_cache

import numpy as np

from refiner.geometry import axis_angle_to_rot, basis_with_z, random_rotation

from .textures import name_seed


@dataclass(frozen=True)
class InitErrorModel:
    """Parameters of the error model described in the module docstring (degrees, metres, probabilities)."""

    rot_median_deg: float
    rot_log_sigma: float
    class_log_sigma: float
    lateral_sigma_m: float
    depth_sigma_m: float
    p_gross: float
    gross_trans_m: tuple[float, float]
    p_miss: float

    def describe(self) -> dict:
        """JSON-ready parameters plus the model's one-line statement."""
        d = asdict(self)
        d["gross_trans_m"] = list(self.gross_trans_m)
        d["statement"] = (
            "miss w.p. p_miss (no row); gross w.p. p_gross (uniform rotation, |dt| ~ U(gross_trans_m) random "
            "direction); else rotation about a random axis by LogNormal(ln(rot_median_deg*s_c), rot_log_sigma) "
            "degrees, s_c = exp(N(0, class_log_sigma)) fixed per class; translation N(0, lateral_sigma_m) "
            "perpendicular to the viewing ray and N(0, depth_sigma_m) along it"
        )
        return d


POSECNN_RGB = InitErrorModel(
    rot_median_deg=29.0,
    rot_log_sigma=0.9,
    class_log_sigma=0.25,
    lateral_sigma_m=0.008,
    depth_sigma_m=0.028,
    p_gross=0.06,
    gross_trans_m=(0.10, 0.40),
    p_miss=0.03,
)
POSECNN_ICP = InitErrorModel(
    rot_median_deg=5.0,
    rot_log_sigma=0.8,
    class_log_sigma=0.25,
    lateral_sigma_m=0.002,
    depth_sigma_m=0.004,
    p_gross=0.02,
    gross_trans_m=(0.05, 0.20),
    p_miss=0.0,
)


def class_difficulty(class_name: str, model: InitErrorModel) -> float:
    """Fixed per-class multiplier ``s_c`` of the rotation median (seeded by the class name)."""
    return float(np.exp(_unit_normal_of(class_name) * model.class_log_sigma))


@lru_cache(maxsize=None)
def _unit_normal_of(class_name: str) -> float:
    return float(np.random.default_rng(name_seed("arc6d-init-class:" + class_name)).normal())


def _ray_frame(t: np.ndarray) -> np.ndarray:
    """Orthonormal basis (3, 3) whose third column is the unit viewing ray towards ``t`` (3,)."""
    return basis_with_z(t, preferred_axis=0)


def perturb(
    T_gt: np.ndarray, class_name: str, model: InitErrorModel, rng: np.random.Generator, detected: bool = True
) -> np.ndarray | None:
    """One init pose (4, 4) for a ground-truth pose ``T_gt`` (4, 4) under ``model``; None for a miss.

    ``detected=False`` forces a miss (used to share detections between the RGB and ICP draws). The draw
    order is fixed, so the result depends only on the generator state.
    """
    u_miss, u_gross = rng.random(2)
    axis = rng.normal(size=3)
    z_rot, z_t = rng.normal(), rng.normal(size=3)
    gross_R = random_rotation(rng)
    gross_len = rng.uniform(*model.gross_trans_m)
    if not detected or u_miss < model.p_miss:
        return None
    R_gt, t_gt = T_gt[:3, :3], T_gt[:3, 3]
    out = np.eye(4)
    if u_gross < model.p_gross:
        out[:3, :3] = gross_R
        out[:3, 3] = t_gt + gross_len * axis / np.linalg.norm(axis)
        return out
    median = model.rot_median_deg * class_difficulty(class_name, model)
    theta = np.deg2rad(median * np.exp(model.rot_log_sigma * z_rot))
    out[:3, :3] = axis_angle_to_rot(axis, theta) @ R_gt
    sigma = np.array([model.lateral_sigma_m, model.lateral_sigma_m, model.depth_sigma_m])
    out[:3, 3] = t_gt + _ray_frame(t_gt) @ (sigma * z_t)
    return out


def posecnn_like_inits(
    T_gt: np.ndarray,
    class_names: list[str],
    rng: np.random.Generator,
    rgb: InitErrorModel = POSECNN_RGB,
    icp: InitErrorModel = POSECNN_ICP,
):
    """RGB and ICP-like inits for the objects of one keyframe.

    ``T_gt`` (N, 4, 4), ``class_names`` (N,). Returns ``(detected (N,) bool, T_rgb (N, 4, 4), T_icp (N, 4, 4))``;
    rows of undetected objects are NaN.
    """
    n = len(T_gt)
    detected = np.zeros(n, bool)
    T_rgb = np.full((n, 4, 4), np.nan)
    T_icp = np.full((n, 4, 4), np.nan)
    for i in range(n):
        est = perturb(T_gt[i], class_names[i], rgb, rng)
        est_icp = perturb(T_gt[i], class_names[i], icp, rng, detected=est is not None)
        if est is not None and est_icp is not None:
            detected[i], T_rgb[i], T_icp[i] = True, est, est_icp
    return detected, T_rgb, T_icp
