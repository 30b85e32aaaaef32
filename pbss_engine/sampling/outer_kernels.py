"""Compiled kernels of the outer search (:mod:`pbss_engine.sampling.outer`), in the order it calls them.

Hand frame g_ref of each group (X hand axis, Y closing axis, Z fingertips → palm), origin at the
group's sample point; lengths [m], float32 where the numpy code they replace was float32. Two
kinds of groups come in: pass 1's :class:`Slabs` (the cloud in each sample's basis, turned about the
curvature axis on the fly) and pass 2's :class:`~pbss_engine.sampling.hand.Hands` (a hand
transform per group). Each kernel has a numpy reference in ``tests/test_sampling_kernels.py``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from pbss_engine.sampling.config import F32, I64, Bools
from pbss_engine.sampling.jit import grow, hand_axis_row, hand_coordinate, kernel, lateral_bin


class Slabs(NamedTuple):
    """Pass 1's groups, unexpanded: group g = orientation · s + sample (orientation-major). The
    cloud in a sample's (curvature, tangent, normal) basis is w[sample] · q, as sgemm computes it
    (:func:`~pbss_engine.sampling.jit.hand_axis_row`): the kernels transform it themselves, one
    sample at a time, instead of reading an (s, 3, n) array of it."""

    w: F32  # (s, 3, 4) rows c, t, n of [B | −B·sample]: object frame → each sample's basis [m]
    q: F32  # (4, n) the cloud in homogeneous coordinates, object frame [m]
    rot_yz: F32  # (k, 2, 2) per orientation, the hand's (y, z) rows over (tangent, normal)


class PadRule(NamedTuple):
    """Which points of the viable groups the contact tests need (:func:`slab_pad_points`)."""

    row_of_group: I64  # (groups,) each group's viable row, −1 if none
    pick: Bools  # (groups, bins) the bins whose points matter (:func:`pick_bins`)
    centre: F32  # (rows,) the chosen hand centre along Y [m]
    depth: F32  # (rows,) the chosen origin depth along −Z [m]
    half: np.float32  # inner face of a finger from the hand centre [m]
    tip: np.float32  # fingertip z [m] (origin at the hand's origin)
    z_top: np.float32  # highest sample-origin z between the pads at the shallowest depth [m]


class Windows(NamedTuple):
    """Bin windows [b0, b1) per (placement, band), as segments between all the windows' edges."""

    edges: I64  # (e,) sorted bin edges
    span: I64  # (placements, bands, 2) each window's first and past-the-last segment


class ChosenHands(NamedTuple):
    """The viable groups' chosen hands (:func:`pick_bins`)."""

    rows: I64  # (n,) the group of each
    e_lo: I64  # (n,) bin of the region's lower edge (centre − half)
    e_hi: I64  # (n,) bin of its upper edge (centre + half)
    depth32: F32  # (n,) chosen origin depth [m], float32


class PickRule(NamedTuple):
    """Thresholds of :func:`pick_bins`."""

    d_lo: float  # shallowest origin depth [m]
    tip32: np.float32  # fingertip z [m], float32
    tip: float  # ... float64
    min_points: int  # points required between the pads
    tail_bins: int  # bins the first contacts span beyond the extreme's


class ContactPoints(NamedTuple):
    """Points between the pads, sorted by row, as :func:`slab_pad_points` picks them, and the
    depth at which :func:`pad_contacts` places each row's hand."""

    row: I64  # (m,) viable row of each point
    y: F32  # (m,) hand y relative to the row's centre [m]
    z: F32  # (m,) hand z with the origin at the sample [m]
    point: I64  # (m,) index into the cloud
    depth: np.ndarray  # (rows,) float64 origin depth of each row [m]: z at the hand = z + depth


class ContactRule(NamedTuple):
    """Thresholds of :func:`pad_contacts` (float64; lengths [m])."""

    tip: float  # fingertip z
    palm: float  # palm face z
    min_points: int
    tol: float  # first contacts: within this of the extreme along Y
    cos_antipodal: float  # mean contact normal within this cosine of ±Y
    cos_cone: float  # most contact normals within this cosine of ±Y


LANES = 4  # interleaved tables of :func:`bin_max_into`


@kernel
def bin_max_into(acc, bins, zs, m, row):
    """row[b] = max(row[b], zs[i] for i < m with bins[i] = b): a scatter-maximum. Consecutive points
    often share a bin, so LANES tables in acc ((LANES, bins) float32, scratch) take every LANES-th
    point and are reduced afterwards: no chain of read-after-write through one entry. A maximum
    does not depend on the order, so the result is that of one table."""
    nb = row.shape[0]
    for lane in range(LANES):
        for b in range(nb):
            acc[lane, b] = -np.inf
    m4 = m - m % LANES
    for i in range(0, m4, LANES):
        for lane in range(LANES):
            b = bins[i + lane]
            acc[lane, b] = max(acc[lane, b], zs[i + lane])
    for i in range(m4, m):
        acc[0, bins[i]] = max(acc[0, bins[i]], zs[i])
    for b in range(nb):
        v = row[b]
        for lane in range(LANES):
            v = max(v, acc[lane, b])
        row[b] = v


@kernel
def slab_bin_maxima(slabs, crop, grid):
    """Per (group, bin) the highest hand z [m] of the finger-slab points (zf) and of the points that
    the palm or the fingers meet (zp = max(zf, palm-only points with z ≥ crop.z_palm)), of pass 1's
    groups. crop: :class:`~pbss_engine.sampling.hand.Crop` (z_fin unused: finger points are not
    cropped in z); grid: :class:`~pbss_engine.sampling.hand.BinGrid`. Returns two (groups, bins)
    float32 tables, −inf where a bin holds no point."""
    w, q, rot = slabs.w, slabs.q, slabs.rot_yz
    half_x, palm_hx, z_palm = crop.half_x, crop.palm_half_x, crop.z_palm
    y0, inv_bin, nb = grid.y0, grid.inv_bin, grid.n_bins
    s, n, k = w.shape[0], q.shape[1], rot.shape[0]
    top = np.float32(nb - 1)
    zf = np.full((k * s, nb), -np.inf, np.float32)
    zq = np.full((k * s, nb), -np.inf, np.float32)
    acc = np.empty((LANES, nb), np.float32)
    fb, fe = np.empty(n + 1, np.float32), np.empty(n + 1, np.float32)  # one sample's finger-slab points
    qb, qe = np.empty(n + 1, np.float32), np.empty(n + 1, np.float32)  # ... and its palm-only points
    zs, bins = np.empty(n, np.float32), np.empty(n, np.int64)  # one orientation's z and bins of them
    ninf = np.float32(-np.inf)
    xs, bs, es = np.empty(n, np.float32), np.empty(n, np.float32), np.empty(n, np.float32)  # one sample's cloud
    for si in range(s):
        for axis, row in ((0, xs), (1, bs), (2, es)):  # the cloud in the sample's basis: loops that vectorise
            hand_axis_row(w, si, axis, q, row)
        nf = nq = 0
        for p in range(n):  # without branches: every point written to both, kept by the counts
            a, b, e = abs(xs[p]), bs[p], es[p]
            fb[nf], fe[nf], qb[nq], qe[nq] = b, e, b, e
            fin = a <= half_x
            nf += fin
            nq += (not fin) and a <= palm_hx
        for o in range(k):  # one group's row at a time: rotate (loops that vectorise), then reduce
            cy, cz, dy, dz = rot[o, 0, 0], rot[o, 0, 1], rot[o, 1, 0], rot[o, 1, 1]
            for i in range(nf):
                zs[i] = dy * fb[i] + dz * fe[i]
                bins[i] = lateral_bin(cy * fb[i] + cz * fe[i], y0, inv_bin, top)
            bin_max_into(acc, bins, zs, nf, zf[o * s + si])
            for i in range(nq):  # a palm-only point below z_palm counts as −inf: no branch
                z = dy * qb[i] + dz * qe[i]
                zs[i] = z if z >= z_palm else ninf
                bins[i] = lateral_bin(cy * qb[i] + cz * qe[i], y0, inv_bin, top)
            bin_max_into(acc, bins, zs, nq, zq[o * s + si])
    return zf, np.maximum(zf, zq)


@kernel
def hand_bin_maxima(hands, crop, grid):
    """:func:`slab_bin_maxima` of pass 2's groups (:class:`~pbss_engine.sampling.hand.Hands`), with
    the finger-slab points cropped to z ≥ crop.z_fin."""
    w, q = hands.w, hands.q
    half_x, palm_hx, z_fin, z_palm = crop.half_x, crop.palm_half_x, crop.z_fin, crop.z_palm
    y0, inv_bin, nb = grid.y0, grid.inv_bin, grid.n_bins
    groups, n = w.shape[0], q.shape[1]
    top = np.float32(nb - 1)
    zf, zq = np.empty((groups, nb), np.float32), np.empty((groups, nb), np.float32)
    acc = np.empty((LANES, 2 * nb), np.float32)
    both = np.empty(2 * nb, np.float32)  # one group's finger bins, then its palm-only bins
    xs, ys, zs = np.empty(n, np.float32), np.empty(n, np.float32), np.empty(n, np.float32)
    bins, vz = np.empty(n, np.int64), np.empty(n, np.float32)
    ninf = np.float32(-np.inf)
    for g in range(groups):
        for axis, row in ((0, xs), (1, ys), (2, zs)):  # every point transformed: loops that vectorise
            hand_axis_row(w, g, axis, q, row)
        for p in range(n):  # the crops as selects, no branch: this loop vectorises too
            a, z = abs(xs[p]), zs[p]
            fin = a <= half_x
            palm = (not fin) and a <= palm_hx and z >= z_palm
            bins[p] = lateral_bin(ys[p], y0, inv_bin, top) + (nb if palm else 0)
            vz[p] = z if ((fin and z >= z_fin) or palm) else ninf  # −inf: cropped
        both[:] = ninf
        bin_max_into(acc, bins, vz, n, both)  # both tables in one scatter
        for b in range(nb):
            zf[g, b], zq[g, b] = both[b], both[nb + b]
    return zf, np.maximum(zf, zq)


@kernel
def free_depths(zf, zp, finger, palm, faces):
    """Per group and placement, the deepest origin depth [m] (float64) at which the hand stays free:
    the fingertips (faces[0], tip z) below the highest point of zf over the finger windows
    (:class:`Windows`), the palm face (faces[1], palm z) below the highest of zp over the palm
    window. zf, zp: (groups, bins) of :func:`slab_bin_maxima`. The placements' windows overlap:
    each segment's maximum is taken once, then a few per window. Returns (groups, placements)."""
    f_edges, f_win, p_edges, p_win = finger.edges, finger.span, palm.edges, palm.span
    tip, palm_z = faces
    groups, npl = zf.shape[0], f_win.shape[0]
    deep = np.empty((groups, npl))
    seg_f = np.empty(f_edges.shape[0] - 1, np.float32)
    seg_p = np.empty(p_edges.shape[0] - 1, np.float32)
    for g in range(groups):
        for t in range(seg_f.shape[0]):
            m = np.float32(-np.inf)
            for b in range(f_edges[t], f_edges[t + 1]):
                m = max(m, zf[g, b])
            seg_f[t] = m
        for t in range(seg_p.shape[0]):
            m = np.float32(-np.inf)
            for b in range(p_edges[t], p_edges[t + 1]):
                m = max(m, zp[g, b])
            seg_p[t] = m
        for k in range(npl):
            top = np.float32(-np.inf)
            for band in range(f_win.shape[1]):
                for t in range(f_win[k, band, 0], f_win[k, band, 1]):
                    top = max(top, seg_f[t])
            top_p = np.float32(-np.inf)
            for t in range(p_win[k, 0, 0], p_win[k, 0, 1]):
                top_p = max(top_p, seg_p[t])
            deep[g, k] = min(tip - np.float64(top), palm_z - np.float64(top_p))
    return deep


@kernel
def pick_bins(zf, hands, rule):
    """The bins whose points the contact tests of each viable group need, as a (groups, bins) bool
    table, and per chosen hand whether it is counted to hold rule.min_points at any depth.

    zf: (groups, bins) of :func:`slab_bin_maxima`; hands: :class:`ChosenHands`; rule: :class:`PickRule`.
    Per row, over the bins e_lo + t, t < the widest region's bins: high, the bin's highest point
    reaches the fingertips at depth32 (float32, as numpy adds them); a, high and within
    [e_lo, e_hi]; q, high, two or more bins inside the edges and reaching them at d_lo. The bins
    from a's first − 1 to its last + 1 (float32 y may be one bin off at an edge) hold every point
    between the pads; of those, only the ones within tail_bins of q's first and last bin matter
    when q counts min_points (the extremes lie within them), else all."""
    rows, e_lo, e_hi, d32 = hands.rows, hands.e_lo, hands.e_hi, hands.depth32
    d_lo, tip32, tip, min_points, tb = rule.d_lo, rule.tip32, rule.tip, rule.min_points, rule.tail_bins
    groups = zf.shape[0]
    n, nb = rows.shape[0], zf.shape[1]
    width_b = 1
    for i in range(n):
        width_b = max(width_b, e_hi[i] - e_lo[i] + 1)
    pick = np.zeros((groups, nb), np.bool_)
    counted = np.empty(n, np.bool_)
    for i in range(n):
        r, lo_i, hi_i = rows[i], e_lo[i], e_hi[i]
        nq, q1, q2, a1, a2 = 0, -1, -1, -1, -1
        for t in range(width_b):
            b = lo_i + t
            v = zf[r, min(max(b, 0), nb - 1)]
            if not v + d32[i] >= tip32:
                continue
            if lo_i <= b <= hi_i:
                a1 = t if a1 < 0 else a1
                a2 = t
            if lo_i + 2 <= b <= hi_i - 2 and np.float64(v) + d_lo >= tip:
                nq += 1
                q1 = t if q1 < 0 else q1
                q2 = t
        b1 = lo_i + (q1 if q1 >= 0 else 0)
        b2 = lo_i + (q2 if q2 >= 0 else width_b - 1)
        r_lo = lo_i + (a1 if a1 >= 0 else 0) - 1
        r_hi = lo_i + (a2 + 1 if a2 >= 0 else width_b)
        counted[i] = nq >= min_points
        lim_lo, lim_hi = (b1 + tb, b2 - tb) if counted[i] else (r_hi, r_lo)
        for b in range(max(r_lo, 0), min(lim_lo, nb - 1) + 1):
            pick[r, b] = True
        for b in range(max(lim_hi, 0), min(r_hi, nb - 1) + 1):
            pick[r, b] = True
    return pick, counted


@kernel
def slab_pad_points(slabs, crop, pads, grid):
    """The finger-slab points (|x| ≤ crop.half_x) of the viable pass-1 groups that lie in picked
    bins, between the pads (|y − centre| < half) and between fingertips and palm at some depth
    (z + depth ≥ tip, z ≤ z_top). pads: :class:`PadRule`. Returns (row, y − centre [m] float32,
    z [m] float32, cloud index), in group order (orientation-major) and point order."""
    w, q, rot = slabs.w, slabs.q, slabs.rot_yz
    half_x = crop.half_x
    sel, pick, c32, d32 = pads.row_of_group, pads.pick, pads.centre, pads.depth
    half, tip, z_top = pads.half, pads.tip, pads.z_top
    y0, inv_bin, nb = grid.y0, grid.inv_bin, grid.n_bins
    s, n, k = w.shape[0], q.shape[1], rot.shape[0]
    top = np.float32(nb - 1)
    slab = np.empty((s, n + 1), np.int64)  # per sample, its finger-slab points and their (b, e)
    sb, se = np.empty((s, n + 1), np.float32), np.empty((s, n + 1), np.float32)
    cnt = np.zeros(s, np.int64)
    xs, bs, es = np.empty(n, np.float32), np.empty(n, np.float32), np.empty(n, np.float32)
    for si in range(s):
        for axis, row in ((0, xs), (1, bs), (2, es)):  # the cloud in the sample's basis
            hand_axis_row(w, si, axis, q, row)
        c = 0
        for p in range(n):  # without branches: every point written, kept by the count
            slab[si, c] = p
            sb[si, c], se[si, c] = bs[p], es[p]
            c += abs(xs[p]) <= half_x
        cnt[si] = c
    cap = 0
    for g in range(k * s):
        if sel[g] >= 0:
            cap += cnt[g % s]
    bj, by = np.empty(cap, np.int64), np.empty(cap, np.float32)
    bz, bp = np.empty(cap, np.float32), np.empty(cap, np.int64)
    inside = np.empty(n, np.bool_)
    cand = np.empty(n + 1, np.int64)
    m = 0
    for o in range(k):
        cy, cz, dy, dz = rot[o, 0, 0], rot[o, 0, 1], rot[o, 1, 0], rot[o, 1, 1]
        for si in range(s):
            g = o * s + si
            r = sel[g]
            if r < 0:
                continue
            c, d = c32[r], d32[r]
            pick_g = pick[g]
            b_, e_, nc = sb[si], se[si], 0
            for i in range(cnt[si]):  # the z tests of every point, a loop that vectorises
                z = dy * b_[i] + dz * e_[i]
                inside[i] = (z + d >= tip) & (z <= z_top)
            for i in range(cnt[si]):  # those inside, compacted without branches
                cand[nc] = i
                nc += inside[i]
            for t in range(nc):  # the bins and the pads' faces only for them
                i = cand[t]
                b, e = b_[i], e_[i]
                y = cy * b + cz * e
                yr = y - c
                if pick_g[lateral_bin(y, y0, inv_bin, top)] and abs(yr) < half:
                    bj[m], by[m], bz[m], bp[m] = r, yr, dy * b + dz * e, slab[si, i]
                    m += 1
    return bj[:m], by[:m], bz[:m], bp[:m]


@kernel
def hand_pad_points(hands, crop, pads, grid):
    """:func:`slab_pad_points` of pass 2's groups (:class:`~pbss_engine.sampling.hand.Hands`), with
    the finger-slab points cropped to z ≥ crop.z_fin."""
    w, q = hands.w, hands.q
    half_x, z_fin = crop.half_x, crop.z_fin
    sel, pick, c32, d32 = pads.row_of_group, pads.pick, pads.centre, pads.depth
    half, tip, z_top = pads.half, pads.tip, pads.z_top
    y0, inv_bin, nb = grid.y0, grid.inv_bin, grid.n_bins
    groups, n = w.shape[0], q.shape[1]
    top = np.float32(nb - 1)
    cap = 16 * max(n, 1)
    bj, by = np.empty(cap, np.int64), np.empty(cap, np.float32)
    bz, bp = np.empty(cap, np.float32), np.empty(cap, np.int64)
    xs, zs = np.empty(n, np.float32), np.empty(n, np.float32)
    inside = np.empty(n, np.bool_)
    cand = np.empty(n + 1, np.int64)
    m = 0
    for g in range(groups):
        r = sel[g]
        if r < 0:
            continue
        if m + n > bj.shape[0]:
            bj, by, bz, bp = grow(bj), grow(by), grow(bz), grow(bp)
        hand_axis_row(w, g, 0, q, xs)  # x and z of every point: loops that vectorise
        hand_axis_row(w, g, 2, q, zs)
        c, d, pick_g = c32[r], d32[r], pick[g]
        for p in range(n):  # the x and z tests, vectorised too
            z = zs[p]
            inside[p] = (abs(xs[p]) <= half_x) & (z >= z_fin) & (z + d >= tip) & (z <= z_top)
        nc = 0
        for p in range(n):  # those inside, compacted without branches
            cand[nc] = p
            nc += inside[p]
        for t in range(nc):  # y, its bin and the pads' faces only for them
            p = cand[t]
            y = hand_coordinate(w, g, 1, q, p)
            yr = y - c
            if pick_g[lateral_bin(y, y0, inv_bin, top)] and abs(yr) < half:
                bj[m], by[m], bz[m], bp[m] = r, yr, zs[p], p
                m += 1
    return bj[:m], by[:m], bz[:m], bp[:m]


@kernel
def pad_contacts(points, normals, closing, counted, rule):  # noqa: PLR0912, PLR0915 (three passes, one kernel)
    """What the pads meet, per viable row: of the points between the palm and the fingertips
    (rule.tip ≤ z ≤ rule.palm), the extremes lo, hi along Y [m]; on each side the first contacts
    (within rule.tol of the extreme) must mostly (≥ half) have normals within rule.cos_cone of ±Y
    and their mean normal within rule.cos_antipodal; the row needs rule.min_points points unless
    `counted`. Sums run in the points' order, in float64 (y, and z plus the row's depth).

    points: :class:`ContactPoints`; normals: (n, 3) float32 the cloud's, object frame; closing:
    (rows, 3) float64 each row's hand Y in the object frame; counted: (rows,) bool.
    Returns lo, hi (rows,) [m], good (rows,), axis (rows, 3) the antipodal axis (mean contact
    normal on +Y minus that on −Y, object frame, not normalised) and the contacts' mean z [m]."""
    j, pt, y32, z32, dep = points.row, points.point, points.y, points.z, points.depth
    tip, palm, min_points, tol = rule.tip, rule.palm, rule.min_points, rule.tol
    cos_a, cos_c = rule.cos_antipodal, rule.cos_cone
    n, m = counted.shape[0], j.shape[0]
    # the points come in runs of one row (sorted by row, as the pad-point kernels give them): each
    # run's sums and extremes are held in registers, loaded before it and stored after it, so every
    # row's values see the same operations in the same order as point by point, in any input order
    ends = np.empty(m + 1, np.int64)  # ends[i]: past the last point of the run starting at i
    lo, hi = np.full(n, np.inf), np.full(n, -np.inf)
    num = np.zeros(n, np.int64)
    i = 0
    while i < m:
        r, t = j[i], i
        lo_r, hi_r, num_r, d = lo[r], hi[r], num[r], dep[r]
        while t < m and j[t] == r:
            z = np.float64(z32[t]) + d
            if z >= tip and z <= palm:
                y = np.float64(y32[t])
                lo_r = min(lo_r, y)
                hi_r = max(hi_r, y)
                num_r += 1
            t += 1
        lo[r], hi[r], num[r] = lo_r, hi_r, num_r
        ends[i], i = t, t
    good = np.empty(n, np.bool_)
    for r in range(n):
        good[r] = (counted[r] or num[r] >= min_points) and np.isfinite(lo[r])
    # both sides in one pass (side 0: +Y, the first contacts at hi; side 1: −Y at lo): per side and
    # row the first contacts, those facing the pad, the sum of their normals and of the contacts' z
    cnt, nfac = np.zeros((2, n), np.int64), np.zeros((2, n), np.int64)
    mean, zs = np.zeros((2, n, 3)), np.zeros((2, n))
    first = np.empty(m + 1, np.int64)
    i = 0
    while i < m:
        r, e = j[i], ends[i]
        d, lo_r, hi_r = dep[r], lo[r], hi[r]
        x0, x1, x2 = closing[r, 0], closing[r, 1], closing[r, 2]
        c_hi, c_lo, f_hi, f_lo, z_hi, z_lo = cnt[0, r], cnt[1, r], nfac[0, r], nfac[1, r], zs[0, r], zs[1, r]
        h0, h1, h2, l0, l1, l2 = mean[0, r, 0], mean[0, r, 1], mean[0, r, 2], mean[1, r, 0], mean[1, r, 1], mean[1, r, 2]
        nc = 0
        for t in range(i, e):  # the first contacts of either side, compacted without branches
            z = np.float64(z32[t]) + d
            y = np.float64(y32[t])
            first[nc] = t
            nc += (z >= tip) & (z <= palm) & ((abs(y - hi_r) <= tol) | (abs(y - lo_r) <= tol))
        for u in range(nc):  # adding 0.0 leaves a sum as it is (none of them is −0.0): no branches
            t = first[u]
            z = np.float64(z32[t]) + d
            y = np.float64(y32[t])
            at_hi, at_lo = abs(y - hi_r) <= tol, abs(y - lo_r) <= tol
            k = pt[t]
            n0, n1, n2 = np.float64(normals[k, 0]), np.float64(normals[k, 1]), np.float64(normals[k, 2])
            dot = n0 * x0 + n1 * x1 + n2 * x2
            fh, fl = at_hi & (dot >= cos_c), at_lo & (-dot >= cos_c)
            c_hi += at_hi
            c_lo += at_lo
            z_hi += z if at_hi else 0.0
            z_lo += z if at_lo else 0.0
            f_hi += fh
            f_lo += fl
            h0, h1, h2 = h0 + (n0 if fh else 0.0), h1 + (n1 if fh else 0.0), h2 + (n2 if fh else 0.0)
            l0, l1, l2 = l0 + (n0 if fl else 0.0), l1 + (n1 if fl else 0.0), l2 + (n2 if fl else 0.0)
        cnt[0, r], cnt[1, r], nfac[0, r], nfac[1, r], zs[0, r], zs[1, r] = c_hi, c_lo, f_hi, f_lo, z_hi, z_lo
        mean[0, r, 0], mean[0, r, 1], mean[0, r, 2] = h0, h1, h2
        mean[1, r, 0], mean[1, r, 1], mean[1, r, 2] = l0, l1, l2
        i = e
    axis = np.zeros((n, 3))
    zsum, zcnt = np.zeros(n), np.zeros(n)
    for sd in range(2):
        side = 1.0 if sd == 0 else -1.0
        for r in range(n):
            m0, m1, m2 = mean[sd, r, 0], mean[sd, r, 1], mean[sd, r, 2]
            f = side / max(np.sqrt(m0 * m0 + m1 * m1 + m2 * m2), 1e-12)
            m0, m1, m2 = m0 * f, m1 * f, m2 * f
            c = cnt[sd, r]
            good[r] = (good[r] and 2 * nfac[sd, r] >= c
                       and m0 * closing[r, 0] + m1 * closing[r, 1] + m2 * closing[r, 2] >= cos_a)
            axis[r, 0] += m0  # the antipodal axis: mean contact normal on +Y minus that on −Y
            axis[r, 1] += m1
            axis[r, 2] += m2
            zsum[r] += zs[sd, r] / max(c, 1)
            zcnt[r] += 1.0 if c > 0 else 0.0
    for r in range(n):
        zsum[r] /= max(zcnt[r], 1.0)
    return lo, hi, good, axis, zsum


@kernel
def window_max(a, rows, b0, b1):
    """max of a[rows[i], b0[i] : b1[i] + 1] per i, as float64 (−inf where empty). a: (groups, bins)
    float32; rows, b0, b1: (m,) int64, the bins within [0, bins)."""
    out = np.full(rows.shape[0], -np.inf)
    for i in range(rows.shape[0]):
        m = np.float32(-np.inf)
        for b in range(b0[i], b1[i] + 1):
            m = max(m, a[rows[i], b])
        out[i] = m
    return out
