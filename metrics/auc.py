"""The accuracy-threshold curve of the YCB_Video_toolbox (VOCap) and the ADD-S < 2 cm fraction.

Distances are metres; a miss is ``inf`` (``NaN`` is treated as a miss too). Misses stay in the denominator.
"""

from __future__ import annotations

import numpy as np

VOCAP_MAX_THRESHOLD = 0.1
"""Upper end of the threshold range, metres (10 cm, absolute, as in PoseCNN and the toolbox)."""


def vocap_auc(distances, max_threshold: float = VOCAP_MAX_THRESHOLD) -> float:
    """Area under the accuracy-vs-threshold curve on ``[0, max_threshold]``, normalised to [0, 1].

    ``distances`` is any array of per-instance errors (metres). As in the toolbox: errors above
    ``max_threshold`` become misses (errors equal to it are kept), ``n`` counts every instance, accuracy after
    the k-th smallest error is k/n, and the area is the right-endpoint step sum over the sorted errors with
    the curve extended flat to ``max_threshold``; it exceeds the exact area under the empirical CDF by at
    most 1/n. Returns 0.0 when there is no instance or no finite error (the MATLAB code crashes there).
    """
    d = _as_errors(distances)
    if max_threshold <= 0:
        raise ValueError(f"max_threshold must be positive, got {max_threshold}")
    n = len(d)
    d = np.where(d > max_threshold, np.inf, d)
    d.sort()
    finite = np.isfinite(d)
    if not finite.any():
        return 0.0
    rec = d[finite]
    prec = np.arange(1, n + 1, dtype=np.float64)[finite] / n
    mrec = np.concatenate(([0.0], rec, [max_threshold]))
    mpre = np.maximum.accumulate(np.concatenate(([0.0], prec, prec[-1:])))
    step = np.flatnonzero(mrec[1:] != mrec[:-1]) + 1
    return float(np.sum((mrec[step] - mrec[step - 1]) * mpre[step]) / max_threshold)


def fraction_below(distances, threshold: float = 0.02) -> float:
    """Fraction of instances with error strictly below ``threshold`` (metres); misses count in ``n``; empty -> 0.0."""
    d = _as_errors(distances)
    if len(d) == 0:
        return 0.0
    return float(np.count_nonzero(d < threshold) / len(d))


def _as_errors(distances) -> np.ndarray:
    d = np.array(distances, dtype=np.float64).ravel()
    d[np.isnan(d)] = np.inf
    if (d < 0).any():
        raise ValueError("distances must be non-negative (inf or NaN for a miss)")
    return d
