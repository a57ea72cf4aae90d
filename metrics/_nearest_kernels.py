"""numba kernels of :mod:`metrics.nearest` (imported on first use: compiling or loading them takes a moment).

Grid layout: ``dims`` (3,) cells of edge ``cell`` from ``origin``; flat index ``(a * ny + b) * nz + c``; cell
``f`` spans ``origin + (a, b, c) * cell`` to ``+ cell``. Candidate lists: ``cand[start[f]:start[f + 1]]`` rows
``(x, y, z, lb2)``, sorted by ``lb2``: the squared lower bound ``(|centre - p| - half diagonal - margin)^2``
(0 when that is negative) of the distance from any position of the cell to the point.

Box tree (the exact search for queries outside the grid's lists): a complete binary tree over a permutation of
the points, node ``i``'s children ``2i + 1`` and ``2i + 2``; node ``i`` holds the points ``seg[i, 0]:seg[i, 1]``
of the permuted array, their bounding box ``lo[i]``, ``hi[i]`` (3,) and, below the root, half of its parent's
points split at the median of the parent box's longest axis; the last level are the leaves.

Squared distances are summed as ``d0 * d0 + d1 * d1 + d2 * d2`` (no fused multiply-add: numba does not
contract without ``fastmath``), like pykdtree, so distances match it bit for bit.
"""

import math

import numba
import numpy as np


@numba.njit(cache=True, nogil=True)
def centre_distances(pts, origin, cell, dims, reach, dist):
    # dist[f] = min over points within `reach` cells of |centre(f) - p| (stays inf elsewhere).
    ny, nz = dims[1], dims[2]
    inv = 1.0 / cell
    for j in range(pts.shape[0]):
        g0 = int(math.floor((pts[j, 0] - origin[0]) * inv))
        g1 = int(math.floor((pts[j, 1] - origin[1]) * inv))
        g2 = int(math.floor((pts[j, 2] - origin[2]) * inv))
        for a in range(max(g0 - reach, 0), min(g0 + reach, dims[0] - 1) + 1):
            d0 = origin[0] + (a + 0.5) * cell - pts[j, 0]
            for b in range(max(g1 - reach, 0), min(g1 + reach, ny - 1) + 1):
                d1 = origin[1] + (b + 0.5) * cell - pts[j, 1]
                for c in range(max(g2 - reach, 0), min(g2 + reach, nz - 1) + 1):
                    d2 = origin[2] + (c + 0.5) * cell - pts[j, 2]
                    d = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
                    f = (a * ny + b) * nz + c
                    if d < dist[f]:
                        dist[f] = d


@numba.njit(cache=True, nogil=True)
def scatter_candidates(pts, grid, bound, reach, start, fill, cand, margin):
    # Point p is a candidate of cell f (bound[f] >= 0) when its distance to f's box is at most bound[f].
    # Pass 1 (fill False) counts into start[f + 1]; pass 2 writes rows, start[f] being a running cursor.
    # grid: (origin (3,), cell size, dims (3,)) of the cell grid, the values centre_distances takes one by one.
    origin, cell, dims = grid
    ny, nz = dims[1], dims[2]
    inv = 1.0 / cell
    half_diag = 0.5 * math.sqrt(3.0) * cell
    for j in range(pts.shape[0]):
        p0, p1, p2 = pts[j, 0], pts[j, 1], pts[j, 2]
        g0 = int(math.floor((p0 - origin[0]) * inv))
        g1 = int(math.floor((p1 - origin[1]) * inv))
        g2 = int(math.floor((p2 - origin[2]) * inv))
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
                            o = start[f]
                            cand[o, 0] = p0
                            cand[o, 1] = p1
                            cand[o, 2] = p2
                            m0 = lo0 + 0.5 * cell - p0
                            m1 = lo1 + 0.5 * cell - p1
                            m2 = lo2 + 0.5 * cell - p2
                            lb = math.sqrt(m0 * m0 + m1 * m1 + m2 * m2) - half_diag - margin
                            cand[o, 3] = lb * lb if lb > 0 else 0.0
                            start[f] = o + 1
                        else:
                            start[f + 1] += 1


@numba.njit(cache=True, nogil=True)
def sort_lists(start, cand):
    # Insertion sort of every list by lb2 (the lists are short).
    for f in range(start.shape[0] - 1):
        for i in range(start[f] + 1, start[f + 1]):
            r0, r1, r2, r3 = cand[i, 0], cand[i, 1], cand[i, 2], cand[i, 3]
            k = i - 1
            while k >= start[f] and cand[k, 3] > r3:
                cand[k + 1, 0], cand[k + 1, 1], cand[k + 1, 2], cand[k + 1, 3] = (
                    cand[k, 0],
                    cand[k, 1],
                    cand[k, 2],
                    cand[k, 3],
                )
                k -= 1
            cand[k + 1, 0], cand[k + 1, 1], cand[k + 1, 2], cand[k + 1, 3] = r0, r1, r2, r3


@numba.njit(cache=True, nogil=True)
def scan(query, origin, cell, dims, start, cand, out):
    # out[i] = nearest distance of query i, NaN where its cell has no list (outside the grid or far).
    # A list is scanned until the next point's lower bound exceeds the best distance found (exact).
    inv = 1.0 / cell
    for i in range(query.shape[0]):
        f = 0
        for a in range(3):
            g = math.floor((query[i, a] - origin[a]) * inv)
            if not (g >= 0 and g < dims[a]):  # also False for NaN
                f = -1
                break
            f = f * dims[a] + int(g)
        if f < 0 or start[f] == start[f + 1]:
            out[i] = np.nan
            continue
        q0, q1, q2 = query[i, 0], query[i, 1], query[i, 2]
        best = np.inf
        for j in range(start[f], start[f + 1]):
            if cand[j, 3] > best:
                break
            d0 = q0 - cand[j, 0]
            d1 = q1 - cand[j, 1]
            d2 = q2 - cand[j, 2]
            d = d0 * d0 + d1 * d1 + d2 * d2
            if d < best:
                best = d
        out[i] = math.sqrt(best)


@numba.njit(cache=True, nogil=True)
def build_tree(pts, perm, lo, hi, seg):
    # Fills perm (P,) (a permutation, leaves contiguous), lo, hi (N, 3) and seg (N, 2) of an N-node tree.
    n_nodes = lo.shape[0]
    seg[0, 0] = 0
    seg[0, 1] = pts.shape[0]
    for i in range(n_nodes):
        s, e = seg[i, 0], seg[i, 1]
        for a in range(3):
            mn, mx = np.inf, -np.inf
            for j in range(s, e):
                v = pts[perm[j], a]
                mn = min(mn, v)
                mx = max(mx, v)
            lo[i, a], hi[i, a] = mn, mx
        c = 2 * i + 1
        if c < n_nodes:
            axis = 0
            for a in range(1, 3):
                if hi[i, a] - lo[i, a] > hi[i, axis] - lo[i, axis]:
                    axis = a
            sub = perm[s:e].copy()
            keys = np.empty(e - s)
            for j in range(e - s):
                keys[j] = pts[sub[j], axis]
            order = np.argsort(keys, kind="mergesort")
            for j in range(e - s):
                perm[s + j] = sub[order[j]]
            m = (s + e) // 2
            seg[c, 0], seg[c, 1] = s, m
            seg[c + 1, 0], seg[c + 1, 1] = m, e


@numba.njit(cache=True, nogil=True)
def tree_nearest(query, rows, tpts, lo, hi, seg, out):
    # out[r] = nearest distance of query[r] for r in rows, in that order; tpts = points in the tree's order.
    # Each search starts from the previous row's nearest point (consecutive queries are usually close), then
    # visits the nodes whose box is nearer than the best distance found, nearer child first; a child's box
    # distance is computed once, when it is pushed (exact: a point's squared distance is never below its box's,
    # both summed in the same order). inf for a non-finite query.
    n_nodes = lo.shape[0]
    stack = np.empty(128, np.int64)
    stack_d2 = np.empty(128)
    prev = 0
    for r in rows:
        q0, q1, q2 = query[r, 0], query[r, 1], query[r, 2]
        if not (math.isfinite(q0) and math.isfinite(q1) and math.isfinite(q2)):
            out[r] = np.inf
            continue
        d0 = q0 - tpts[prev, 0]
        d1 = q1 - tpts[prev, 1]
        d2 = q2 - tpts[prev, 2]
        best = d0 * d0 + d1 * d1 + d2 * d2
        stack[0] = 0
        stack_d2[0] = 0.0
        top = 1
        while top > 0:
            top -= 1
            if stack_d2[top] >= best:
                continue
            nd = stack[top]
            c = 2 * nd + 1
            if c >= n_nodes:
                for j in range(seg[nd, 0], seg[nd, 1]):
                    d0 = q0 - tpts[j, 0]
                    d1 = q1 - tpts[j, 1]
                    d2 = q2 - tpts[j, 2]
                    d = d0 * d0 + d1 * d1 + d2 * d2
                    if d < best:
                        best = d
                        prev = j
                continue
            e0 = max(max(lo[c, 0] - q0, q0 - hi[c, 0]), 0.0)
            e1 = max(max(lo[c, 1] - q1, q1 - hi[c, 1]), 0.0)
            e2 = max(max(lo[c, 2] - q2, q2 - hi[c, 2]), 0.0)
            da = e0 * e0 + e1 * e1 + e2 * e2
            e0 = max(max(lo[c + 1, 0] - q0, q0 - hi[c + 1, 0]), 0.0)
            e1 = max(max(lo[c + 1, 1] - q1, q1 - hi[c + 1, 1]), 0.0)
            e2 = max(max(lo[c + 1, 2] - q2, q2 - hi[c + 1, 2]), 0.0)
            db = e0 * e0 + e1 * e1 + e2 * e2
            # Push the farther child first, so the nearer one is searched first; skip a child beyond best.
            first, d_first, second, d_second = (c + 1, db, c, da) if da <= db else (c, da, c + 1, db)
            if d_first < best:
                stack[top] = first
                stack_d2[top] = d_first
                top += 1
            if d_second < best:
                stack[top] = second
                stack_d2[top] = d_second
                top += 1
        out[r] = math.sqrt(best)
