"""numba kernels of :mod:`metrics.nearest` (imported on first use: compiling or loading them takes a moment).

Squared distances are summed as ``d0 * d0 + d1 * d1 + d2 * d2`` (no fused multiply-add: numba does not
contract without ``fastmath``), like pykdtree, so distances match it bit for bit.
"""
import math

import numba
import numpy as np



@numba.njit(cache=True, nogil=True)
def scatter_candidates(pts, origin, cell, dims, bound, reach, cand_start, fill, cand_points):
    # For every point p and every cell C within `reach` cells of p's cell with bound[C] >= 0: p is a candidate of
    # C when the distance from p to C's box is at most bound[C]. Pass 1 (fill False) counts into fill-free
    # cand_start[C + 1]; pass 2 writes the points, using cand_start[C] as a running cursor.
    ny, nz = dims[1], dims[2]
    for j in range(pts.shape[0]):
        p0, p1, p2 = pts[j, 0], pts[j, 1], pts[j, 2]
        g0 = int(math.floor((p0 - origin[0]) / cell))
        g1 = int(math.floor((p1 - origin[1]) / cell))
        g2 = int(math.floor((p2 - origin[2]) / cell))
        for a in range(max(g0 - reach, 0), min(g0 + reach, dims[0] - 1) + 1):
            lo0 = origin[0] + a * cell
            e0 = max(max(lo0 - p0, p0 - (lo0 + cell)), 0.0)
            for b in range(max(g1 - reach, 0), min(g1 + reach, ny - 1) + 1):
                lo1 = origin[1] + b * cell
                e1 = max(max(lo1 - p1, p1 - (lo1 + cell)), 0.0)
                for c in range(max(g2 - reach, 0), min(g2 + reach, nz - 1) + 1):
                    f = (a * ny + b) * nz + c
                    u = bound[f]
                    if u < 0:
                        continue
                    lo2 = origin[2] + c * cell
                    e2 = max(max(lo2 - p2, p2 - (lo2 + cell)), 0.0)
                    if e0 * e0 + e1 * e1 + e2 * e2 <= u * u:
                        if fill:
                            o = cand_start[f]
                            cand_points[o, 0] = p0
                            cand_points[o, 1] = p1
                            cand_points[o, 2] = p2
                            cand_start[f] = o + 1
                        else:
                            cand_start[f + 1] += 1


@numba.njit(cache=True, nogil=True)
def scan(query, origin, cell, dims, cand_start, cand_points, out):
    # out[i] = nearest distance of query i, NaN where its cell has no list (outside the grid or far);
    # cell f's list is cand_points[cand_start[f]:cand_start[f + 1]].
    for i in range(query.shape[0]):
        f = 0
        for a in range(3):
            g = math.floor((query[i, a] - origin[a]) / cell)
            if not (g >= 0 and g < dims[a]):  # also False for NaN
                f = -1
                break
            f = f * dims[a] + int(g)
        if f < 0 or cand_start[f] == cand_start[f + 1]:
            out[i] = np.nan
            continue
        q0, q1, q2 = query[i, 0], query[i, 1], query[i, 2]
        best = np.inf
        for j in range(cand_start[f], cand_start[f + 1]):
            d0 = q0 - cand_points[j, 0]
            d1 = q1 - cand_points[j, 1]
            d2 = q2 - cand_points[j, 2]
            d = d0 * d0 + d1 * d1 + d2 * d2
            if d < best:
                best = d
        out[i] = math.sqrt(best)
