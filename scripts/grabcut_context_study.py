"""GrabCut's context: the whole image vs a crop around each mask, timed and scored against the GT labels.

For every frame of each dataset (synthetic sets with ``-label.png``; use validation seeds, never reported ones):
the segmentation network's label map restricted to the classes the ``posecnn`` init reports (as ``bench run``
makes it), then each present object's mask refined by :func:`refiner.abstraction.segmentation.refine_object_mask`
with each ``context_px`` (``none`` = the whole image). Prints per dataset and setting the GrabCut seconds and the
mask error against the GT label: mean / median 1 - IoU and mean / median wrong pixels (the network's plain mask
as a reference row). Settings run interleaved per object, so their times share the machine's load.

    python scripts/grabcut_context_study.py VAL_ROOT [VAL_ROOT ...] [--contexts none,16,32,64]
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("roots", nargs="+", help="dataset roots (bench synth output)")
    p.add_argument("--contexts", default="none,16,32,64", help="context_px values; none = the whole image")
    args = p.parse_args(argv)

    import torch
    from PIL import Image

    from bench.datasets import YCBVideo
    from bench.inits import load_init
    from bench.pipeline import default_checkpoint, default_segmentation_checkpoint
    from refiner.abstraction import LearnedAbstraction
    from refiner.abstraction.pipelines import predict_dense
    from refiner.abstraction.segmentation import MaskRefinement, refine_object_mask, restrict_to_classes

    torch.set_num_threads(1)
    settings = {c: MaskRefinement(context_px=None if c == "none" else int(c)) for c in args.contexts.split(",")}
    checkpoint = default_checkpoint()
    learned = LearnedAbstraction(checkpoint, segmentation_checkpoint=default_segmentation_checkpoint(checkpoint))
    net, width = (
        (learned.seg_net, learned.segmentation_width_px)
        if learned.seg_net is not None
        else (learned.net, learned.network_width_px)
    )
    print("setting   objects  GrabCut s   1-IoU mean / median   wrong px mean / median")
    for root in args.roots:
        dataset = YCBVideo(root)
        init = load_init("posecnn", dataset)
        seconds = {c: 0.0 for c in settings}
        errors: dict[str, list[tuple[float, int]]] = {c: [] for c in ["network", *settings]}
        for i in range(len(dataset)):
            frame = dataset.frame(i)
            estimates = init.estimates(frame)
            present = [o.class_id for o in frame.objects if estimates.get(o.class_id) is not None]
            rgb = frame.color()
            gt_label = np.asarray(Image.open(str(frame.color_path).replace("-color.png", "-label.png")))
            with torch.no_grad():
                label = restrict_to_classes(
                    predict_dense(net, rgb, width, "cpu", learned.channels_last)[1], present
                ).numpy()
            for c in present:
                mask, gt = label == c, gt_label == c
                if not mask.any():
                    continue
                errors["network"].append(_error(mask, gt))
                for name, s in settings.items():
                    t = time.perf_counter()
                    refined = refine_object_mask(rgb, mask, s)
                    seconds[name] += time.perf_counter() - t
                    errors[name].append(_error(refined, gt))
        print(f"{root}:")
        for name, rows in errors.items():
            iou, wrong = np.array([r[0] for r in rows]), np.array([r[1] for r in rows])
            t = f"{seconds[name]:9.1f}" if name in seconds else "        -"
            print(
                f"  {name:8s} {len(rows):7d} {t}   {iou.mean():.4f} / {np.median(iou):.4f}"
                f"       {wrong.mean():6.0f} / {np.median(wrong):6.0f}"
            )
    return 0


def _error(mask: np.ndarray, gt: np.ndarray) -> tuple[float, int]:
    """(1 - IoU, wrong pixels) of a mask against the GT mask."""
    union = int((mask | gt).sum())
    return 1.0 - int((mask & gt).sum()) / max(union, 1), int((mask ^ gt).sum())


if __name__ == "__main__":
    raise SystemExit(main())
