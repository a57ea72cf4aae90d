"""Data of the ``coords`` objective of ``bench train-descriptors``: an unbounded training stream and a
validation set.

- :class:`CoordinateSamples`: ``samples(index) -> CoordSample``: frame ``index`` of the seeded
  :class:`bench.synth.stream.SceneStream`, its coordinate target rendered by the G-buffer at the GT poses
  (:func:`refiner.abstraction.coords.render_coordinate_target`) and appearance augmentation
  (:func:`refiner.abstraction.augment.augment_appearance`); a pure function of ``(seed, index)``.
- :class:`Prefetcher`: the same samples made in order by one worker process beside the trainer.
- :class:`CoordinateValidation`: dense coordinate error (mm), segmentation IoU and mask boundary error (px) of a
  network on a ``bench synth`` dataset at its full resolution (640x480).
"""

from __future__ import annotations

import multiprocessing as mp
import os
import queue
from pathlib import Path

import numpy as np

STREAM_AUGMENT = 5  # rng stream of the augmentation draws (apart from bench.synth's streams 1-4)


class CoordinateSamples:
    """``samples(index) -> CoordSample`` at ``width`` x ``height``; ``augment=None`` turns augmentation off."""

    def __init__(
        self,
        seed: int,
        width: int = 320,
        height: int = 240,
        frames_per_scene: int = 4,
        augment="default",
        models_root: str | Path | None = None,
        antialias_prob: float = 1.0,
        appearance: str = "procedural",
    ):
        from bench.synth.stream import SceneStream
        from refiner.abstraction.augment import AugmentConfig

        self.seed = int(seed)
        self.stream = SceneStream(seed, width, height, frames_per_scene, models_root, antialias_prob, appearance)
        self.augment = AugmentConfig() if augment == "default" else augment
        self._renderer = None
        self._coord_meshes: dict[int, object] = {}

    def _coord_mesh(self, mesh):
        from refiner.abstraction.coords import coordinate_features

        key = id(mesh)
        if key not in self._coord_meshes:  # render meshes are cached process-wide, so ids are stable
            self._coord_meshes[key] = mesh.with_features(coordinate_features(mesh))
        return self._coord_meshes[key]

    def __call__(self, index: int):
        from refiner.abstraction.augment import augment_appearance
        from refiner.abstraction.coords import render_coordinate_target
        from refiner.abstraction.training import CoordSample
        from refiner.gbuffer import GBufferRenderer

        frame = self.stream(index)
        if self._renderer is None:
            self._renderer = GBufferRenderer(self.stream.width, self.stream.height)
        target, valid = render_coordinate_target(
            self._renderer, [self._coord_mesh(m) for m in frame.meshes], frame.T_cam_obj, frame.K, frame.inst
        )
        label = frame.label
        rgb = frame.rgb
        if self.augment is not None:
            rgb = augment_appearance(
                rgb, label, np.random.default_rng([self.seed, int(index), STREAM_AUGMENT]), self.augment
            )
        return CoordSample(rgb, label, target, valid)


def _worker(factory, start: int, out_queue, stop_event, parent_pid: int | None = None) -> None:
    if parent_pid is not None:  # a killed trainer leaves no worker rendering behind it
        from bench.runner.processes import die_with_parent

        die_with_parent(parent_pid)
    os.environ.setdefault("LP_NUM_THREADS", "1")
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:
        pass
    import time

    source = factory()
    index = start
    while not stop_event.is_set():
        sample = source(index)
        item = (index, sample, time.process_time())
        while not stop_event.is_set():
            try:
                out_queue.put(item, timeout=0.5)
                break
            except queue.Full:
                continue
        index += 1


class Prefetcher:
    """``prefetcher(index)``: the sample ``factory()(index)``, made ahead in order by one spawned worker process.

    Requests must come in increasing order from ``start`` (as the trainers make them); any other index restarts
    the worker there. ``close()`` ends the worker. ``factory`` must be picklable (e.g. a functools.partial).
    ``cpu_seconds``: CPU time the worker processes spent up to the last delivered sample.
    """

    def __init__(self, factory, start: int = 0, depth: int = 16):
        self.factory, self.depth = factory, depth
        self._ctx = mp.get_context("spawn")
        self._proc = None
        self.cpu_seconds = 0.0
        self._worker_cpu = 0.0
        self._start(start)

    def _start(self, start: int) -> None:
        self.close()
        self._queue = self._ctx.Queue(maxsize=self.depth)
        self._stop = self._ctx.Event()
        self._proc = self._ctx.Process(
            target=_worker, args=(self.factory, start, self._queue, self._stop, os.getpid()), daemon=True
        )
        self._proc.start()
        self._next = start
        self._worker_cpu = 0.0

    def __call__(self, index: int):
        if index != self._next:
            self._start(index)
        while True:
            try:
                got, sample, worker_cpu = self._queue.get(timeout=5.0)
                break
            except queue.Empty:
                if not self._proc.is_alive():
                    raise RuntimeError(f"training-data worker died (exit code {self._proc.exitcode})") from None
        if got != index:
            raise RuntimeError(f"training-data worker sent sample {got}, expected {index}")
        self._next = index + 1
        self.cpu_seconds += worker_cpu - self._worker_cpu
        self._worker_cpu = worker_cpu
        return sample

    def close(self) -> None:
        if self._proc is not None:
            self._stop.set()
            try:
                while True:
                    self._queue.get_nowait()
            except (queue.Empty, OSError, ValueError):
                pass
            self._proc.join(timeout=10)
            if self._proc.is_alive():
                self._proc.terminate()
                self._proc.join(timeout=5)
            self._proc = None


class CoordinateValidation:
    """Validation of a network on the frames of a ``bench synth`` dataset (own seed), at the images' resolution.

    ``evaluate(net, network_width_px)`` -> ``coord_error_mm_median`` (median over GT object pixels of the distance
    between the decoded predicted and the true object coordinates; coords objective only, else None),
    ``iou`` (mean over frames of the foreground-mask IoU), ``iou_class`` (mean over GT objects of the per-class
    IoU), ``iou_object_restricted`` (mean over GT objects of the IoU when the argmax is taken over the background
    and the frame's own classes only, as the refiner does with an init's classes), ``false_foreground`` (mean over
    frames of the fraction of background pixels that argmax labels as one of the frame's classes: tables and
    shelves taken for objects) and ``boundary_px`` (mean over frames of the mean symmetric contour distance of the
    foreground masks; frames without predicted foreground are counted in ``boundary_undefined_frames`` instead).
    Works on any YCB-Video-layout dataset with label images, real frames included.
    """

    def __init__(self, root: str | Path, limit: int | None = None):
        from bench.datasets import YCBVideo
        from refiner.abstraction.coords import coordinate_features, render_coordinate_target
        from refiner.abstraction.correspondence import labels_to_instances
        from refiner.gbuffer import GBufferRenderer
        from refiner.mesh import load_mesh

        self.dataset = YCBVideo(root)
        n = len(self.dataset) if limit is None else min(limit, len(self.dataset))
        self.meshes: dict[int, object] = {}
        self.frames = []
        renderers: dict[tuple[int, int], object] = {}
        for i in range(n):
            frame = self.dataset.frame(i)
            cids = [o.class_id for o in frame.objects]
            for c in cids:
                if c not in self.meshes:
                    m = load_mesh(self.dataset.mesh_path(c))
                    self.meshes[c] = m.with_features(coordinate_features(m))
            label = frame.label().astype(np.int64)
            h, w = label.shape
            r = renderers.setdefault((w, h), GBufferRenderer(w, h))
            inst = labels_to_instances(label, cids)
            T = np.stack([o.T_cam_obj for o in frame.objects])
            target, valid = render_coordinate_target(r, [self.meshes[c] for c in cids], T, frame.K, inst)
            self.frames.append((frame.color(), label, target, valid))

    def evaluate(self, net, network_width_px: int | None, coords: bool = True, device="cpu") -> dict:
        import torch

        from refiner.abstraction.coords import decode_coordinates
        from refiner.abstraction.pipelines import predict_dense
        from refiner.abstraction.quality import boundary_error_px, mask_iou
        from refiner.abstraction.segmentation import restrict_to_classes

        was_training = net.training
        net.eval()
        errors, ious, class_ious, boundaries, restricted_ious, false_fg = [], [], [], [], [], []
        with torch.no_grad():
            for rgb, label, target, valid in self.frames:
                desc, seg = predict_dense(net, rgb, network_width_px, device)
                pred_label = seg.argmax(dim=0).cpu().numpy()
                ious.append(mask_iou(pred_label > 0, label > 0))
                boundaries.append(boundary_error_px(pred_label > 0, label > 0))
                present = np.unique(label[label > 0])
                for c in present:
                    class_ious.append(mask_iou(pred_label == c, label == c))
                restricted = restrict_to_classes(seg, present).cpu().numpy()
                for c in present:
                    restricted_ious.append(mask_iou(restricted == c, label == c))
                if (label == 0).any():
                    false_fg.append(float((restricted[label == 0] > 0).mean()))
                if coords:
                    pred = desc.permute(1, 2, 0).cpu().numpy()
                    for c in np.unique(label[valid]):
                        sel = valid & (label == c)
                        mesh = self.meshes[int(c)]
                        d = decode_coordinates(pred[sel], mesh) - decode_coordinates(target[sel], mesh)
                        errors.append(np.linalg.norm(d, axis=1))
        net.train(was_training)
        finite = [b for b in boundaries if np.isfinite(b)]
        return {
            "coord_error_mm_median": float(np.median(np.concatenate(errors)) * 1000.0) if errors else None,
            "iou": float(np.mean(ious)),
            "iou_class": float(np.mean(class_ious)) if class_ious else float("nan"),
            "iou_object_restricted": float(np.mean(restricted_ious)) if restricted_ious else float("nan"),
            "false_foreground": float(np.mean(false_fg)) if false_fg else float("nan"),
            "boundary_px": float(np.mean(finite)) if finite else float("nan"),
            "boundary_undefined_frames": len(boundaries) - len(finite),  # no predicted (or no true) foreground
            "frames": len(self.frames),
            "resolution": [int(self.frames[0][1].shape[1]), int(self.frames[0][1].shape[0])] if self.frames else None,
        }


STREAM_REAL = 7  # rng stream of the real/synthetic choice and the real frame's draws
REAL_ZOOM = (1.0, 1.4)
"""Real training frames are cropped around a random point and scaled back to the network size by a zoom
drawn from this range, so 40 frames give many object scales (labels and targets resized nearest)."""


def real_training_keys(root: str | Path, videos: list[str]) -> list[str]:
    """The listed frames of ``root`` whose video (``00VV`` of the key) is one of ``videos``; InputError naming
    ``--real-videos`` if none is."""
    from bench.datasets import YCBVideo
    from bench.errors import InputError

    dataset = YCBVideo(root)
    wanted = {v.zfill(4) for v in videos}
    keys = [frame.key for frame in dataset if frame.key.split("/")[0] in wanted]
    if not keys:
        raise InputError(dataset.root / "image_sets", f"no frames of videos {sorted(wanted)} listed", "--real-videos")
    return keys


class RealFrameSamples:
    """``samples(index) -> CoordSample`` from annotated real frames: the colour image, ``label.png`` as the
    segmentation target and ``vertmap`` (the model-frame point of every object pixel) encoded as the
    coordinate target; a random zoom-crop (:data:`REAL_ZOOM`) and the appearance augmentation; a pure function
    of ``(seed, index)``. The frames are read once, at ``width`` x ``height``."""

    def __init__(
        self, root: str | Path, keys: list[str], seed: int, width: int = 320, height: int = 240, augment="default"
    ):
        import cv2

        from bench.datasets import YCBVideo
        from bench.datasets.matfile import load_mat
        from refiner.abstraction.augment import AugmentConfig
        from refiner.abstraction.coords import encode_coordinates
        from refiner.mesh import load_mesh

        self.seed, self.width, self.height = int(seed), int(width), int(height)
        self.augment = AugmentConfig() if augment == "default" else augment
        dataset = YCBVideo(root)
        meshes: dict[int, object] = {}
        self.frames = []
        for key in keys:
            frame = dataset.frame(key)
            rgb = cv2.resize(frame.color(), (width, height), interpolation=cv2.INTER_AREA)
            label = cv2.resize(frame.label(), (width, height), interpolation=cv2.INTER_NEAREST).astype(np.int64)
            vertmap = np.asarray(load_mat(frame.meta_path)["vertmap"], np.float32)
            vertmap = cv2.resize(vertmap, (width, height), interpolation=cv2.INTER_NEAREST)
            target = np.zeros((height, width, 3), np.float32)
            for c in np.unique(label[label > 0]):
                if int(c) not in meshes:
                    meshes[int(c)] = load_mesh(dataset.mesh_path(int(c)))
                sel = label == c
                target[sel] = encode_coordinates(vertmap[sel], meshes[int(c)])
            valid = (label > 0) & (np.abs(vertmap).sum(axis=2) > 0)
            self.frames.append((rgb, label, target, valid))

    def __len__(self) -> int:
        return len(self.frames)

    def __call__(self, index: int):
        import cv2

        from refiner.abstraction.augment import augment_appearance
        from refiner.abstraction.training import CoordSample

        rng = np.random.default_rng([self.seed, int(index), STREAM_REAL])
        rgb, label, target, valid = self.frames[int(rng.integers(len(self.frames)))]
        zoom = rng.uniform(*REAL_ZOOM)
        cw, ch = int(round(self.width / zoom)), int(round(self.height / zoom))
        x0, y0 = int(rng.integers(0, self.width - cw + 1)), int(rng.integers(0, self.height - ch + 1))
        size = (self.width, self.height)

        def crop(a, interpolation):
            return cv2.resize(a[y0 : y0 + ch, x0 : x0 + cw], size, interpolation=interpolation)

        rgb, label = crop(rgb, cv2.INTER_LINEAR), crop(label.astype(np.int32), cv2.INTER_NEAREST).astype(np.int64)
        target, valid = crop(target, cv2.INTER_NEAREST), crop(valid.astype(np.uint8), cv2.INTER_NEAREST) > 0
        if self.augment is not None:
            rgb = augment_appearance(rgb, label, rng, self.augment)
        return CoordSample(rgb, label, target, valid)


class MixedSamples:
    """``samples(index)``: ``real(index)`` with probability ``real_fraction`` (drawn from ``(seed, index)``),
    else ``synthetic(index)``; both are built lazily by their factories (so the mix pickles for a worker)."""

    def __init__(self, synthetic_factory, real_factory, real_fraction: float, seed: int):
        self.synthetic_factory, self.real_factory = synthetic_factory, real_factory
        self.real_fraction, self.seed = float(real_fraction), int(seed)
        self._synthetic = self._real = None

    def __call__(self, index: int):
        choice = np.random.default_rng([self.seed, int(index), STREAM_REAL, 1]).uniform()
        if choice < self.real_fraction:
            if self._real is None:
                self._real = self.real_factory()
            return self._real(index)
        if self._synthetic is None:
            self._synthetic = self.synthetic_factory()
        return self._synthetic(index)
