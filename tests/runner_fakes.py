"""A fake pipeline for the runner tests (importable by spawned workers and Ray tasks: tests/ is on sys.path).

It reads the real shared YCB-Video ground truth, makes an initial pose by a seeded perturbation and
"refines" by moving the translation a fixed fraction towards GT (not LightDR; it only exercises the runner).
Silhouettes are the model points projected into a small image.
"""

from __future__ import annotations

import os

import numpy as np

from bench.pipeline import ObjectResult
from refiner.geometry import perturb_pose


class FakeInit:
    name = "fake-perturbed"

    def __init__(self, seed: int):
        self.seed = seed

    def estimates(self, frame):
        rng = np.random.default_rng([self.seed, frame.index])
        out = {}
        for obj in frame.objects:
            out[obj.class_id] = None if obj.class_id == 19 else perturb_pose(obj.T_cam_obj, rng, np.radians(5), 0.02)
        return out

    def describe(self):
        return {"name": self.name, "seed": self.seed}


class FakePipeline:
    def __init__(self, config):
        from bench.datasets import YCBVideo

        self.config = config
        self.dataset = YCBVideo(config.data_root, config.keyframes)
        self.init = FakeInit(config.seed)
        self.nan_key = config.extra_value("nan_key")
        # refinement raises, and so does scoring (like a bad checkpoint whose fused features are missing)
        self.broken = bool(config.extra_value("broken"))
        # the refined pose moves by 1e-9 m per torch thread: stands in for float sums whose rounding depends on
        # the thread count, so a run's numbers show which thread count each frame ran with
        self.thread_sensitive = bool(config.extra_value("thread_sensitive"))
        # seconds per frame, to give the kill test time (an environment knob: not part of the results)
        self.sleep_s = float(os.environ.get("ARC6D_FAKE_SLEEP_S", "0"))
        # a folder where each process notes its builds and frames (an environment knob: not part of the results)
        self.trace = os.environ.get("ARC6D_FAKE_TRACE_DIR")
        # a key whose refinement raises while this is set (an environment knob: a cause that is fixed later)
        self.fail_key = os.environ.get("ARC6D_FAKE_FAIL_KEY")
        self._note("build")

    def _note(self, what: str) -> None:
        if self.trace:
            os.makedirs(self.trace, exist_ok=True)
            with open(os.path.join(self.trace, f"{what}-{os.getpid()}"), "a", encoding="utf-8") as fh:
                fh.write("x\n")

    def describe(self):
        return {"abstraction": self.config.abstraction, "fake": True}

    def refine_frame(self, frame, estimates):
        import time

        self._note("frames")
        self._note(f"lp{os.environ.get('LP_NUM_THREADS', 'unset')}")  # how llvmpipe would render this frame
        if self.sleep_s:
            time.sleep(self.sleep_s)
        if self.broken:
            raise RuntimeError("network exploded")
        if frame.key == self.fail_key:
            raise RuntimeError("transient failure")
        out = []
        noise = np.random.uniform(0.4, 0.6)  # seeded by the runner per frame
        for obj in frame.objects:
            T0 = estimates.get(obj.class_id)
            if T0 is None:
                out.append(ObjectResult(obj.class_id, None, None, 0, "miss"))
                continue
            T = np.array(T0, dtype=np.float64)
            T[:3, 3] += noise * (obj.T_cam_obj[:3, 3] - T[:3, 3])
            if frame.key == self.nan_key:
                T[0, 3] = np.nan
            if self.thread_sensitive:
                import torch

                T[2, 3] += 1e-9 * torch.get_num_threads()
            out.append(ObjectResult(obj.class_id, T0, T, self.config.iterations, "ok"))
        return out

    def silhouette(self, frame, class_id, T):
        if self.broken:
            raise FileNotFoundError("fused: no such fused-feature folder")
        pts = self.dataset.model_points(class_id)
        X = pts @ T[:3, :3].T + T[:3, 3]
        uv = X @ frame.K.T
        uv = (uv[:, :2] / uv[:, 2:3] / 8).astype(int)
        mask = np.zeros((60, 80), bool)
        ok = (uv[:, 0] >= 0) & (uv[:, 0] < 80) & (uv[:, 1] >= 0) & (uv[:, 1] < 60)
        mask[uv[ok, 1], uv[ok, 0]] = True
        return mask


def build(config):
    return FakePipeline(config)


def counting_source():
    """A picklable training-stream factory for the stream worker tests: sample ``i`` is ``i``."""
    return _count


def _count(index: int) -> int:
    return index
