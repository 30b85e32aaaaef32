"""Compiled kernels of the inner search (:mod:`pbss_engine.sampling.inner`).

Hand frame g_ref of each group (X hand axis, Y closing axis = the wall's normal, Z fingertips →
palm), origin at the group's sample point; lengths [m], float32. Each kernel has a numpy
reference in ``tests/test_sampling_kernels.py``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from pbss_engine.sampling.jit import grow, hand_axis_row, hand_coordinate, kernel


class InnerCrop(NamedTuple):
    """What the closed fingers (slid along X) or the palm of an inner hand can touch [m], float32:
    the finger column |x| ≤ finger_half_x, z ≥ finger_z, finger_y_lo ≤ y ≤ finger_y_hi, and the
    palm's slab |x| ≤ palm_half_x, z ≥ palm_z, palm_y_lo ≤ y ≤ palm_y_hi."""

    finger_half_x: np.float32
    finger_z: np.float32
    finger_y_lo: np.float32
    finger_y_hi: np.float32
    palm_half_x: np.float32
    palm_z: np.float32
    palm_y_lo: np.float32
    palm_y_hi: np.float32


class GapRule(NamedTuple):
    """:func:`inner_has_gap`'s test: the occupied 1 mm bins along +y of the points in the unshifted
    fingers' column (|x| ≤ half_x, tip ≤ z ≤ palm), and the free run a gap needs."""

    half_x: np.float32  # [m]
    tip: np.float32  # [m]
    palm: np.float32  # [m]
    inv_bin: np.float32  # [1/m]
    bins: int  # bins from y = 0 up to the reach (the last one: no far wall)
    min_free: int  # free bins before an occupied one that make a gap


@kernel
def _inner_kept(a, y, z, crop):
    """Is a point with |x| = a, y, z [m] in :class:`InnerCrop`?"""
    return ((a <= crop.finger_half_x and z >= crop.finger_z and y >= crop.finger_y_lo and y <= crop.finger_y_hi)
            or (a <= crop.palm_half_x and z >= crop.palm_z and y >= crop.palm_y_lo and y <= crop.palm_y_hi))


@kernel
def inner_crop_points(hands, crop):
    """The points of every group (:class:`~pbss_engine.sampling.hand.Hands`) inside its
    :class:`InnerCrop`, group after group, in point order: hand x, y, z [m] (float32), the group and
    the cloud index (int64)."""
    w, q = hands.w, hands.q
    hx_f, hx_p = crop.finger_half_x, crop.palm_half_x
    groups, n = w.shape[0], q.shape[1]
    cap = 16 * max(n, 1)
    o_x, o_y, o_z = np.empty(cap, np.float32), np.empty(cap, np.float32), np.empty(cap, np.float32)
    o_g, o_p = np.empty(cap, np.int64), np.empty(cap, np.int64)
    m = 0
    for g in range(groups):
        if m + n > o_x.shape[0]:
            o_x, o_y, o_z, o_g, o_p = grow(o_x), grow(o_y), grow(o_z), grow(o_g), grow(o_p)
        for p in range(n):
            x = hand_coordinate(w, g, 0, q, p)
            a = abs(x)
            if not (a <= hx_f or a <= hx_p):
                continue
            y, z = hand_coordinate(w, g, 1, q, p), hand_coordinate(w, g, 2, q, p)
            if _inner_kept(a, y, z, crop):
                o_x[m], o_y[m], o_z[m], o_g[m], o_p[m] = x, y, z, g, p
                m += 1
    return o_x[:m], o_y[:m], o_z[:m], o_g[:m], o_p[:m]


@kernel
def inner_has_gap(hands, crop, gap):
    """Per group, is there a gap between the walls: of the points :func:`inner_crop_points` keeps,
    those in gap's column mark their 1 mm bin along y ≥ 0 occupied (bin 0, the sample itself,
    always; the last bin, beyond the reach, never), and a run of ≥ gap.min_free free bins before an
    occupied one is a gap. Returns (groups,) bool (what :func:`~pbss_engine.sampling.inner.first_gaps`
    finds a gap for, without storing the points)."""
    w, q = hands.w, hands.q
    hx0, tip, palm, inv_bin, nb, thr = gap.half_x, gap.tip, gap.palm, gap.inv_bin, gap.bins, gap.min_free
    groups, n = w.shape[0], q.shape[1]
    out = np.zeros(groups, np.bool_)
    occ = np.zeros(nb, np.bool_)
    xs, col = np.empty(n, np.float32), np.empty(n + 1, np.int64)
    for g in range(groups):
        occ[:] = False
        hand_axis_row(w, g, 0, q, xs)  # x of every point, a loop that vectorises
        nc = 0
        for p in range(n):  # the gap's column, the narrowest of the crops, compacted without branches
            col[nc] = p
            nc += abs(xs[p]) <= hx0
        for t in range(nc):
            p = col[t]
            a = abs(xs[p])
            y, z = hand_coordinate(w, g, 1, q, p), hand_coordinate(w, g, 2, q, p)
            if _inner_kept(a, y, z, crop) and z >= tip and z <= palm and y >= 0.0:
                occ[min(int(y * inv_bin), nb - 1)] = True
        occ[0] = True  # the sample itself
        occ[nb - 1] = False  # beyond the reach: no far wall
        prev = -1
        for i in range(nb):
            run = -1
            if occ[i]:
                run = i - 1 - prev
                prev = i
            if run >= thr:
                out[g] = True
                break
    return out


@kernel
def inner_gate(bases, r2, e_lo, e_hi):
    """Per sample, is any point of the cloud in its basis ((curvature, tangent, normal) coordinates
    [m], bases.w[sample] · bases.q as sgemm computes it, :func:`~pbss_engine.sampling.jit.hand_coordinate`)
    at normal coordinate e_lo < e ≤ e_hi and within the cylinder a² + b² ≤ r2 [m²] about the
    normal? bases: :class:`~pbss_engine.sampling.hand.Hands` (w: (s, 3, 4), q: (4, n)). Returns (s,) bool."""
    w, q = bases.w, bases.q
    s, n = w.shape[0], q.shape[1]
    out = np.zeros(s, np.bool_)
    es = np.empty(n, np.float32)
    for si in range(s):
        hand_axis_row(w, si, 2, q, es)  # the normal coordinate of every point, a loop that vectorises
        for p in range(n):
            e = es[p]
            if e > e_lo and e <= e_hi:
                a, b = hand_coordinate(w, si, 0, q, p), hand_coordinate(w, si, 1, q, p)
                if a * a + b * b <= r2:
                    out[si] = True
                    break
    return out
