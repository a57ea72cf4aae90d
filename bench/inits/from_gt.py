"""Initializations made from the ground truth: ``gt`` (a sanity source that must score 100) and ``perturbed``."""
from __future__ import annotations

import numpy as np

from bench.inits.base import InitSource
from refiner.geometry import perturb_pose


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


class PerturbedGroundTruth(InitSource):
    """GT rotated about a uniformly random axis (through the object origin, camera frame) by an angle uniform
    in ±``rot_deg`` and translated uniformly in ±``trans_m`` per axis (``refiner.geometry.perturb_pose``).

    Each object's draw uses its own generator seeded by ``SeedSequence([seed, scene, frame, class_id])``, so a
    frame's perturbation does not depend on which other frames were read or in which order.
    """

    def __init__(self, rot_deg: float = 45.0, trans_m: float = 0.05, seed: int = 0):
        self.rot_deg, self.trans_m, self.seed = float(rot_deg), float(trans_m), int(seed)
        self.name = f"perturbed:{self.rot_deg:g},{self.trans_m:g},{self.seed}"

    def rng_for(self, key: str, class_id: int) -> np.random.Generator:
        scene, frame = (int(p) for p in key.split("/"))
        return np.random.default_rng(np.random.SeedSequence([self.seed, scene, frame, int(class_id)]))

    def estimates(self, frame) -> dict[int, np.ndarray | None]:
        out: dict[int, np.ndarray | None] = {}
        for obj in frame.objects:
            if obj.class_id not in out:
                rng = self.rng_for(frame.key, obj.class_id)
                out[obj.class_id] = perturb_pose(obj.T_cam_obj, rng, np.deg2rad(self.rot_deg), self.trans_m)
        return out

    def describe(self) -> dict:
        return {
            "name": self.name, "kind": "PerturbedGroundTruth", "rot_deg": self.rot_deg, "trans_m": self.trans_m,
            "seed": self.seed,
            "statement": "rotation about a uniform random axis by U(-rot_deg, rot_deg), translation U(-trans_m, trans_m) "
                         "per axis; generator SeedSequence([seed, scene, frame, class_id])",
        }
