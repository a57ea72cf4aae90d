"""Initializations made from the ground truth: ``gt`` (a sanity source that must score 100) and ``perturbed``."""
from __future__ import annotations

import numpy as np

from bench.inits.base import InitSource
from refiner.geometry import axis_angle_to_rot, perturb_pose


class GroundTruth(InitSource):
    """The GT pose of the first object of each class (scores ADD = ADD-S = 0)."""

    name = "gt"

    def estimates(self, frame) -> dict[int, np.ndarray | None]:
        out: dict[int, np.ndarray | None] = {}
        for obj in frame.objects:
            out.setdefault(obj.class_id, np.array(obj.T_cam_obj, dtype=np.float64))
        return out

    def describe(self) -> dict:
        return {"name": self.name, "kind": "GroundTruth"}


PERTURB_ROT_DEG = 45.0
PERTURB_TRANS_M = 0.05
"""The default (and the basin sweeps' largest) perturbation: ±45° about a random axis, ±5 cm per axis (metres)."""


class PerturbedGroundTruth(InitSource):
    """GT rotated about a uniformly random axis (through the object origin, camera frame) by an angle uniform
    in ±``rot_deg`` and translated uniformly in ±``trans_m`` per axis (``refiner.geometry.perturb_pose``).

    Each object's draw uses its own generator seeded by ``SeedSequence([seed, scene, frame, class_id])``, so a
    frame's perturbation does not depend on which other frames were read or in which order.

    Stratified (``strata`` = N > 0, ``sample`` = k): the size of the perturbation (rotation angle in
    [0, ``rot_deg``], translation length in [0, ``trans_m``] along a uniform random direction) is drawn
    uniformly inside stratum ``perm[k mod N]`` of N equal strata, ``perm`` a permutation seeded per object; so
    samples 0..N-1 of an object cover every stratum once (``bench basin --samples-per-object``).
    """

    def __init__(self, rot_deg: float = PERTURB_ROT_DEG, trans_m: float = PERTURB_TRANS_M, seed: int = 0, strata: int = 0,
                 sample: int = 0):
        self.rot_deg, self.trans_m, self.seed = float(rot_deg), float(trans_m), int(seed)
        self.strata, self.sample = int(strata), int(sample)
        self.name = f"perturbed:{self.rot_deg:g},{self.trans_m:g},{self.seed}"
        if self.strata:
            self.name += f",strata={self.strata},sample={self.sample}"

    def rng_for(self, key: str, class_id: int) -> np.random.Generator:
        scene, frame = (int(p) for p in key.split("/"))
        return np.random.default_rng(np.random.SeedSequence([self.seed, scene, frame, int(class_id)]))

    def _stratified(self, T: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        stratum = rng.permutation(self.strata)[self.sample % self.strata]
        draw = np.random.default_rng(np.random.SeedSequence([self.seed, int(rng.integers(2**63)), self.sample]))
        size = (stratum + draw.uniform()) / self.strata               # in [0, 1], inside its stratum
        axis = draw.normal(size=3)
        direction = draw.normal(size=3)
        out = np.array(T, dtype=np.float64, copy=True)
        out[:3, :3] = axis_angle_to_rot(axis, np.deg2rad(self.rot_deg) * size) @ out[:3, :3]
        out[:3, 3] += self.trans_m * size * direction / np.linalg.norm(direction)
        return out

    def estimates(self, frame) -> dict[int, np.ndarray | None]:
        out: dict[int, np.ndarray | None] = {}
        for obj in frame.objects:
            if obj.class_id not in out:
                rng = self.rng_for(frame.key, obj.class_id)
                if self.strata:
                    out[obj.class_id] = self._stratified(obj.T_cam_obj, rng)
                else:
                    out[obj.class_id] = perturb_pose(obj.T_cam_obj, rng, np.deg2rad(self.rot_deg), self.trans_m)
        return out

    def describe(self) -> dict:
        out = {
            "name": self.name, "kind": "PerturbedGroundTruth", "rot_deg": self.rot_deg, "trans_m": self.trans_m,
            "seed": self.seed,
            "statement": "rotation about a uniform random axis by U(-rot_deg, rot_deg), translation U(-trans_m, trans_m) "
                         "per axis; generator SeedSequence([seed, scene, frame, class_id])",
        }
        if self.strata:
            out.update(strata=self.strata, sample=self.sample, statement=(
                "size s uniform in stratum perm[sample mod strata] of [0, 1] (perm seeded per object by "
                "SeedSequence([seed, scene, frame, class_id])); rotation by s*rot_deg about a uniform random axis, "
                "translation s*trans_m along a uniform random direction"))
        return out
