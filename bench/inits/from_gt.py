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
    uniformly inside stratum ``perm[(j + k) mod N]`` of N equal strata, ``j`` the object's place in keyframe
    order (its frame's position in the dataset's keyframe list, then the frame's classes in GT order) and
    ``perm`` a permutation seeded by ``seed``. So the objects of a run are dealt over the strata in turn (each
    stratum gets the floor or the ceiling of objects / N: one ``bench basin`` sweep fills every bin evenly), and
    samples 0..N-1 of an object cover every stratum once (``bench basin --samples-per-object``). ``dataset``
    (the run's ``YCBVideo``) gives the keyframe order; it is needed only when stratified.
    """

    def __init__(
        self,
        rot_deg: float = PERTURB_ROT_DEG,
        trans_m: float = PERTURB_TRANS_M,
        seed: int = 0,
        strata: int = 0,
        sample: int = 0,
        dataset=None,
    ):
        self.rot_deg, self.trans_m, self.seed = float(rot_deg), float(trans_m), int(seed)
        self.strata, self.sample = int(strata), int(sample)
        self.dataset = dataset
        self._first_place: dict[str, int] = {}  # key -> j of the frame's first object (keyframe order)
        self.name = f"perturbed:{self.rot_deg:g},{self.trans_m:g},{self.seed}"
        if self.strata:
            self.name += f",strata={self.strata},sample={self.sample}"

    def rng_for(self, key: str, class_id: int) -> np.random.Generator:
        scene, frame = (int(p) for p in key.split("/"))
        return np.random.default_rng(np.random.SeedSequence([self.seed, scene, frame, int(class_id)]))

    def first_place(self, key: str) -> int:
        """``j`` of the first object of frame ``key``: the objects (one per class) of the frames before it in
        the dataset's keyframe list (their meta files are read once per process)."""
        if key not in self._first_place:
            if self.dataset is None:
                raise ValueError("a stratified perturbation needs the dataset (its keyframe order)")
            keys = list(self.dataset.keys)
            position = keys.index(key)
            known = [i for i in range(position + 1) if keys[i] in self._first_place]
            start = max(known) if known else 0
            place = self._first_place.get(keys[start], 0)
            for i in range(start, position):
                self._first_place[keys[i]] = place
                place += len({o.class_id for o in self.dataset.frame(i).objects})
            self._first_place[key] = place
        return self._first_place[key]

    def _stratified(self, T: np.ndarray, rng: np.random.Generator, place: int) -> np.ndarray:
        perm = np.random.default_rng(np.random.SeedSequence([self.seed, self.strata])).permutation(self.strata)
        stratum = perm[(place + self.sample) % self.strata]
        draw = np.random.default_rng(np.random.SeedSequence([self.seed, int(rng.integers(2**63)), self.sample]))
        size = (stratum + draw.uniform()) / self.strata  # in [0, 1], inside its stratum
        axis = draw.normal(size=3)
        direction = draw.normal(size=3)
        out = np.array(T, dtype=np.float64, copy=True)
        out[:3, :3] = axis_angle_to_rot(axis, np.deg2rad(self.rot_deg) * size) @ out[:3, :3]
        out[:3, 3] += self.trans_m * size * direction / np.linalg.norm(direction)
        return out

    def estimates(self, frame) -> dict[int, np.ndarray | None]:
        out: dict[int, np.ndarray | None] = {}
        place = self.first_place(frame.key) if self.strata else 0
        for obj in frame.objects:
            if obj.class_id not in out:
                rng = self.rng_for(frame.key, obj.class_id)
                if self.strata:
                    out[obj.class_id] = self._stratified(obj.T_cam_obj, rng, place)
                    place += 1
                else:
                    out[obj.class_id] = perturb_pose(obj.T_cam_obj, rng, np.deg2rad(self.rot_deg), self.trans_m)
        return out

    def describe(self) -> dict:
        out = {
            "name": self.name,
            "kind": "PerturbedGroundTruth",
            "rot_deg": self.rot_deg,
            "trans_m": self.trans_m,
            "seed": self.seed,
            "statement": "rotation about a uniform random axis by U(-rot_deg, rot_deg), "
            "translation U(-trans_m, trans_m) per axis; generator SeedSequence([seed, scene, frame, class_id])",
        }
        if self.strata:
            out.update(
                strata=self.strata,
                sample=self.sample,
                statement=(
                    "size s uniform in stratum perm[(j + sample) mod strata] of [0, 1] (j: the object's place in "
                    "keyframe order, one per class; perm seeded by SeedSequence([seed, strata]); the draw inside it "
                    "by SeedSequence([seed, scene, frame, class_id])); rotation by s*rot_deg about a uniform random "
                    "axis, translation s*trans_m along a uniform random direction"
                ),
            )
        return out
