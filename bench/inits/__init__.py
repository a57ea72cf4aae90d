"""Initialization sources by name: ``load_init(spec, dataset) -> InitSource``.

Specs (``,missing=miss`` after a path counts keyframes without a result file/row as misses instead of an error):

- ``posecnn`` / ``posecnn-icp`` [``:DIR``]: toolbox ``results_PoseCNN_RSS2018/NNNNNN.mat``, field ``poses`` (RGB)
  or ``poses_icp``; DIR defaults to ``<data_root>/results_PoseCNN_RSS2018``.
- ``simple:DIR``: ``NNNN.mat`` with ``class_ids`` + ``poses`` (akeaveny/densefusion results folders).
- ``bop:FILE.csv``: BOP results CSV (mm, BOP model frame; converted, see :mod:`bench.inits.bop`).
- ``heatmaps:DIR``: ``NNNNNN.csv`` in this project's plain format (:mod:`bench.inits.per_keyframe`).
- ``perturbed[:ROT_DEG,TRANS_M[,SEED][,strata=N,sample=K]]``: GT perturbed (defaults 45°, 0.05 m, seed 0);
  with ``strata`` the perturbation size is stratified (:class:`PerturbedGroundTruth`).
- ``gt``: the ground truth.
"""

from __future__ import annotations

import math
from pathlib import Path

from bench.errors import InputError
from bench.inits.base import InitSource, parse_options
from bench.inits.bop import BOPResults, BOPRow, read_bop_csv, write_bop_csv
from bench.inits.from_gt import PERTURB_ROT_DEG, PERTURB_TRANS_M, GroundTruth, PerturbedGroundTruth
from bench.inits.per_keyframe import HeatmapsResults, PoseCNNResults, SimpleMatResults, write_heatmaps_csv

__all__ = [
    "InitSource",
    "load_init",
    "SPEC_KINDS",
    "PoseCNNResults",
    "SimpleMatResults",
    "HeatmapsResults",
    "BOPResults",
    "GroundTruth",
    "PerturbedGroundTruth",
    "BOPRow",
    "read_bop_csv",
    "write_bop_csv",
    "write_heatmaps_csv",
]

POSECNN_DIR = "results_PoseCNN_RSS2018"
SPEC_KINDS = ("posecnn", "posecnn-icp", "simple", "bop", "heatmaps", "perturbed", "gt")


def _spec_error(spec: str, message: str) -> InputError:
    return InputError(None, f"--init {spec!r}: {message} (kinds: {', '.join(SPEC_KINDS)})", field=None)


def load_init(spec: str, dataset) -> InitSource:
    """The initialization source named by ``spec`` (see the module docstring) for ``dataset`` (a ``YCBVideo``).

    A pose file with estimates for none of the dataset's keyframes is refused (:class:`InputError`), also with
    ``missing=miss``."""
    source = _make_source(spec, dataset)
    source.check_dataset(dataset)
    return source


def _make_source(spec: str, dataset) -> InitSource:
    kind, _, arg = spec.partition(":")
    kind = kind.strip().lower()
    num_classes = len(dataset.class_names)
    if kind in ("posecnn", "posecnn-icp"):
        path, opts = parse_options(arg) if arg else ("", {})
        directory = Path(path) if path else Path(dataset.root) / POSECNN_DIR
        field = "poses_icp" if kind == "posecnn-icp" else "poses"
        return PoseCNNResults(spec, directory, num_classes, field, opts.get("missing", "error"))
    if kind in ("simple", "heatmaps", "bop"):
        if not arg:
            raise _spec_error(spec, f"'{kind}' needs a path, e.g. {kind}:{'FILE.csv' if kind == 'bop' else 'DIR'}")
        path, opts = parse_options(arg)
        missing = opts.get("missing", "error")
        if kind == "simple":
            return SimpleMatResults(spec, path, num_classes, missing)
        if kind == "heatmaps":
            return HeatmapsResults(spec, path, num_classes, missing)
        return BOPResults(spec, path, dataset, missing)
    if kind == "perturbed":
        values = [v for v in arg.split(",") if v.strip()] if arg else []
        options = dict(v.split("=", 1) for v in values if "=" in v)
        values = [v for v in values if "=" not in v]
        if len(values) > 3 or set(options) - {"strata", "sample"}:
            raise _spec_error(spec, "use perturbed[:ROT_DEG,TRANS_M[,SEED][,strata=N,sample=K]]")
        try:
            rot = float(values[0]) if len(values) > 0 else PERTURB_ROT_DEG
            trans = float(values[1]) if len(values) > 1 else PERTURB_TRANS_M
            seed = int(values[2]) if len(values) > 2 else 0
            strata, sample = int(options.get("strata", 0)), int(options.get("sample", 0))
        except ValueError:
            raise _spec_error(spec, "ROT_DEG and TRANS_M must be numbers, SEED, strata and sample integers") from None
        if not (0 <= rot <= 180 and 0 <= trans < math.inf):  # also rejects NaN and inf
            raise _spec_error(spec, "need 0 <= ROT_DEG <= 180 and a finite TRANS_M >= 0")
        if strata < 0 or sample < 0:
            raise _spec_error(spec, "strata and sample must be >= 0")
        return PerturbedGroundTruth(rot, trans, seed, strata, sample, dataset)
    if kind == "gt":
        if arg:
            raise _spec_error(spec, "'gt' takes no argument")
        return GroundTruth()
    raise _spec_error(spec, f"unknown initialization kind {kind!r}")
