"""Every compiled kernel of the sampler against a plain numpy / Python reference, bit for bit, on
random inputs and on edge cases (empty groups, points on bin edges and at the crop limits, ties).

The references are written the way the numpy sampler computed them (masks, np.maximum.at, sorts),
not as copies of the kernels' loops; float32 where the kernels are float32, sums in the kernels'
order (Python loops) where the order changes the last bit.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from pbss_engine.gripper.registry import load_gripper
from pbss_engine.mesh.demo import demo_mesh
from pbss_engine.sampling import SamplerConfig, local_frames, surface_cloud
from pbss_engine.sampling.cloud import nearest_per_voxel, normal_moments
from pbss_engine.sampling.hand import BinGrid, Crop, Hands, hands, mode_geometry, rotations
from pbss_engine.sampling.inner import first_gaps, inner_open, inner_points
from pbss_engine.sampling.inner_kernels import (
    GapRule,
    InnerCrop,
    _inner_kept,
    inner_crop_points,
    inner_gate,
    inner_has_gap,
)
from pbss_engine.sampling.jit import KERNELS, f32, grow, hand_axis_row, hand_coordinate, lateral_bin
from pbss_engine.sampling.outer import _Bins, outer_slabs
from pbss_engine.sampling.outer_kernels import (
    LANES,
    ChosenHands,
    ContactPoints,
    ContactRule,
    PadRule,
    PickRule,
    Slabs,
    Windows,
    bin_max_into,
    free_depths,
    hand_bin_maxima,
    hand_pad_points,
    pad_contacts,
    pick_bins,
    slab_bin_maxima,
    slab_pad_points,
    window_max,
)
from pbss_engine.sampling.search import dedup, near_pairs_drop

F32 = np.float32
NB = 64
GRID = BinGrid(*f32(-0.032, 1000.0), NB)


# ---------------------------------------------------------------------------------------------
# References shared by several kernels


def sgemm(w: np.ndarray, q: np.ndarray) -> np.ndarray:
    """w (g, 3, 4) float32 times q (4, n) float32 as sgemm accumulates (fused multiply-adds in
    order, emulated in float64: the products are exact there), (g, 3, n) float32."""
    acc = (w[..., 0, None] * q[0]).astype(np.float32)
    for k in (1, 2, 3):
        acc = (w[..., k, None].astype(float) * q[k].astype(float) + acc).astype(np.float32)
    return acc


def bins_of(y: np.ndarray, grid: BinGrid) -> np.ndarray:
    """The lateral bin of float32 y, as numpy computes floor((y − y0)·inv) in float32, clamped."""
    v = (np.asarray(y, np.float32) - grid.y0) * grid.inv_bin
    return np.clip(np.floor(v), 0, grid.n_bins - 1).astype(np.int64)


def random_hands(rng: np.random.Generator, g: int = 40, n: int = 500) -> Hands:
    """Hands with random transforms (not rotations: every entry of w matters) and a cloud ±0.1 m."""
    q = np.vstack([rng.normal(size=(3, n)) * 0.04, np.ones((1, n))]).astype(np.float32)
    w = np.concatenate([rng.normal(size=(g, 3, 3)), rng.normal(size=(g, 3, 1)) * 0.01], axis=2)
    return Hands(w.astype(np.float32), q)


def random_slabs(rng: np.random.Generator, s: int = 12, n: int = 400, k: int = 8) -> tuple[Slabs, np.ndarray]:
    """Slabs with random sample transforms and cloud, and the cloud in each sample's basis as
    sgemm computes it, (s, 3, n) float32 (what the numpy sampler stored)."""
    bases = random_hands(rng, g=s, n=n)
    bases.q[:3, :5] = 0.0  # points exactly at the sample of sample 0 (no translation there)
    bases.w[0, :, 3] = 0.0
    loc = sgemm(bases.w, bases.q)
    assert not loc[0, :, :5].any()
    return outer_slabs(bases, rotations("outer", k)), loc


def all_kernels() -> set[str]:
    return {k.py_func.__name__ for k in KERNELS}


def test_every_kernel_has_a_reference_test() -> None:
    """A new kernel needs its test here: the list below names what this file covers."""
    covered = {
        "hand_coordinate", "hand_axis_row", "lateral_bin", "grow", "nearest_per_voxel", "normal_moments",
        "bin_max_into", "slab_bin_maxima", "hand_bin_maxima", "free_depths", "pick_bins", "slab_pad_points",
        "hand_pad_points", "pad_contacts", "window_max", "_inner_kept", "inner_crop_points",
        "inner_has_gap", "inner_gate", "near_pairs_drop",
    }
    assert all_kernels() == covered


# ---------------------------------------------------------------------------------------------
# jit: the primitives


def test_hand_coordinate_and_axis_row_equal_sgemm() -> None:
    rng = np.random.default_rng(1)
    h = random_hands(rng, g=6, n=300)
    h.q[:3, :4] = np.array([0.0, -0.0, 1e-30, 3e4], np.float32)  # zeros, tiny, large coordinates
    want = sgemm(h.w, h.q)
    got = np.array([[[hand_coordinate(h.w, g, a, h.q, p) for p in range(h.q.shape[1])] for a in range(3)]
                    for g in range(6)], np.float32)
    np.testing.assert_array_equal(got, want)
    row = np.empty(h.q.shape[1], np.float32)
    for g in range(6):
        for a in range(3):
            hand_axis_row(h.w, g, a, h.q, row)
            np.testing.assert_array_equal(row, want[g, a])


def test_lateral_bin_is_the_clamped_float32_floor() -> None:
    rng = np.random.default_rng(2)
    top = F32(NB - 1)
    edges = GRID.y0 + np.arange(NB + 3, dtype=np.float32) / GRID.inv_bin  # on the bin edges
    ys = np.concatenate([rng.uniform(-0.05, 0.05, 2000), edges, [-1.0, 1.0, 0.0, -0.0]]).astype(np.float32)
    got = np.array([lateral_bin(y, GRID.y0, GRID.inv_bin, top) for y in ys])
    np.testing.assert_array_equal(got, bins_of(ys, GRID))
    assert got.min() == 0 and got.max() == NB - 1


def test_grow_doubles_and_keeps_the_prefix() -> None:
    for a in (np.arange(5, dtype=np.int64), np.linspace(0, 1, 3).astype(np.float32), np.zeros(1, bool)):
        b = grow(a)
        assert b.dtype == a.dtype and len(b) == 2 * len(a)
        np.testing.assert_array_equal(b[: len(a)], a)


# ---------------------------------------------------------------------------------------------
# cloud


def test_nearest_per_voxel_equals_a_stable_sort() -> None:
    rng = np.random.default_rng(3)
    m, nv = 3000, 400
    voxel = rng.integers(0, nv - 10, m)  # the last ten voxels stay empty
    d2 = rng.integers(0, 20, m).astype(float) * 1e-7  # many ties: the first sample wins
    order = np.lexsort((d2, voxel))  # stable: by voxel, then d2, then index
    want = np.full(nv, -1, np.int64)
    first = np.flatnonzero(np.r_[True, voxel[order][1:] != voxel[order][:-1]])
    want[voxel[order][first]] = order[first]
    np.testing.assert_array_equal(nearest_per_voxel(d2, voxel, nv), want)
    assert nearest_per_voxel(np.zeros(0), np.zeros(0, np.int64), 3).tolist() == [-1, -1, -1]


def test_normal_moments_kernel_equals_bincount() -> None:
    """M = Σ n nᵀ and Σ n per sample, summed in np.bincount's order: bit for bit."""
    rng = np.random.default_rng(13)
    nrm = rng.normal(size=(200, 3))
    counts = rng.integers(0, 30, size=50)
    counts[:3] = 0  # samples without neighbours
    flat = rng.integers(0, 200, size=int(counts.sum()))
    owner = np.repeat(np.arange(50), counts)
    n = nrm[flat]
    m = np.einsum("ki,kj->kij", n, n).reshape(-1, 9)
    mm = np.stack([np.bincount(owner, m[:, k], minlength=50) for k in range(9)], axis=1).reshape(-1, 3, 3)
    mean = np.stack([np.bincount(owner, n[:, k], minlength=50) for k in range(3)], axis=1)
    got_mm, got_mean = normal_moments(nrm, flat, counts)
    np.testing.assert_array_equal(got_mm, mm)
    np.testing.assert_array_equal(got_mean, mean)


# ---------------------------------------------------------------------------------------------
# outer: bin maxima, free depths, picked bins and points, contacts


def _maxima(groups: int, cell_f: tuple[np.ndarray, ...], cell_q: tuple[np.ndarray, ...]) -> tuple[np.ndarray, ...]:
    """(zf, max(zf, zq)) tables from (group, bin, z) of the finger and the palm-only points."""
    zf = np.full((groups, NB), -np.inf, np.float32)
    np.maximum.at(zf, (cell_f[0], cell_f[1]), cell_f[2])
    zq = np.full((groups, NB), -np.inf, np.float32)
    np.maximum.at(zq, (cell_q[0], cell_q[1]), cell_q[2])
    return zf, np.maximum(zf, zq)


@pytest.mark.parametrize("m", [0, 1, LANES - 1, LANES, 4 * LANES + 3, 500])
def test_bin_max_into_equals_maximum_at(m: int) -> None:
    """The interleaved scatter-maximum equals np.maximum.at on the first m points, whatever m's
    remainder by LANES, runs of one bin included, and keeps what the row already held."""
    rng = np.random.default_rng(40 + m)
    bins = rng.integers(0, NB, 510)
    bins[10:40] = 7  # a run of points in one bin
    zs = rng.normal(size=510).astype(np.float32) * 0.03
    zs[50:60] = -np.inf  # cropped points come in as −inf
    row = rng.normal(size=NB).astype(np.float32) * 0.03
    row[rng.random(NB) < 0.5] = -np.inf
    want = row.copy()
    np.maximum.at(want, bins[:m], zs[:m])
    acc = np.full((LANES, NB), 5.0, np.float32)  # scratch: whatever it held is overwritten
    bin_max_into(acc, bins, zs, m, row)
    np.testing.assert_array_equal(row, want)


def test_slab_bin_maxima_equals_numpy() -> None:
    rng = np.random.default_rng(4)
    sl, loc = random_slabs(rng)
    s, k = loc.shape[0], sl.rot_yz.shape[0]
    crop = Crop(*f32(0.01, 0.03, -1.0, -0.005))
    fin: list[list[np.ndarray]] = [[], [], []]
    pal: list[list[np.ndarray]] = [[], [], []]
    for o in range(k):
        r = sl.rot_yz[o]
        y = r[0, 0] * loc[:, 1] + r[0, 1] * loc[:, 2]  # float32, as the numpy sampler
        z = r[1, 0] * loc[:, 1] + r[1, 1] * loc[:, 2]
        ax = np.abs(loc[:, 0])
        for cells, m in ((fin, ax <= crop.half_x), (pal, (ax > crop.half_x) & (ax <= crop.palm_half_x)
                                                    & (z >= crop.z_palm))):
            si, p = np.nonzero(m)
            cells[0].append(o * s + si)
            cells[1].append(bins_of(y[si, p], GRID))
            cells[2].append(z[si, p])
    want = _maxima(k * s, *(tuple(np.concatenate(c) for c in cells) for cells in (fin, pal)))
    got = slab_bin_maxima(sl, crop, GRID)
    for a, b in zip(got, want, strict=True):
        np.testing.assert_array_equal(a, b)
    assert np.isfinite(want[0]).sum() > 100 and np.isneginf(want[0]).sum() > 100


def test_hand_bin_maxima_equals_numpy() -> None:
    """Pass 2's kernel transforms the points itself: the same bin maxima as numpy's crop of the
    transformed cloud and np.maximum.at."""
    rng = np.random.default_rng(7)
    h = random_hands(rng)
    crop = Crop(*f32(0.01, 0.03, -0.05, 0.02))
    x, y, z = (sgemm(h.w, h.q)[:, i] for i in range(3))
    fm = np.abs(x) <= crop.half_x
    gf, pf = np.nonzero(fm & (z >= crop.z_fin))
    gq, pq = np.nonzero(~fm & (np.abs(x) <= crop.palm_half_x) & (z >= crop.z_palm))
    assert len(gf) > 100 and len(gq) > 100
    want = _maxima(len(h.w), (gf, bins_of(y[gf, pf], GRID), z[gf, pf]), (gq, bins_of(y[gq, pq], GRID), z[gq, pq]))
    got = hand_bin_maxima(h, crop, GRID)
    for a, b in zip(got, want, strict=True):
        np.testing.assert_array_equal(a, b)


def _random_table(rng: np.random.Generator, groups: int) -> np.ndarray:
    t = rng.uniform(-0.06, 0.06, (groups, NB)).astype(np.float32)
    t[rng.random(t.shape) < 0.4] = -np.inf  # empty bins
    t[0] = -np.inf  # an empty group
    return t


def _window_top(row: np.ndarray, win: Windows, k: int) -> np.float32:
    """The highest entry of `row` over placement k's windows (bins edges[span0] .. edges[span1] − 1)."""
    e, span = win.edges, win.span
    vals = [row[e[span[k, b, 0]]: e[span[k, b, 1]]] for b in range(span.shape[1])]
    return max((v.max() for v in vals if len(v)), default=np.float32(-np.inf))


def test_free_depths_equals_window_maxima() -> None:
    rng = np.random.default_rng(5)
    geo = mode_geometry("outer", load_gripper("franka_hand").geometry, SamplerConfig())
    bins = _Bins.covering(geo)
    zf = rng.uniform(-0.06, 0.06, (30, bins.count)).astype(np.float32)
    zf[rng.random(zf.shape) < 0.4] = -np.inf
    zf[0] = -np.inf
    zp = np.maximum(zf, rng.uniform(-0.06, 0.06, zf.shape).astype(np.float32))
    zp[0] = -np.inf  # a group with nothing near: free at any depth
    finger = bins.windows(geo.placements, geo.finger_bands)
    palm = bins.windows(geo.placements, ((-geo.palm_half[1], geo.palm_half[1]),))
    got = free_depths(zf, zp, finger, palm, (geo.tip_z, geo.palm_z))
    want = np.empty_like(got)
    for g in range(len(zf)):
        for k in range(len(geo.placements)):
            want[g, k] = min(geo.tip_z - float(_window_top(zf[g], finger, k)),
                             geo.palm_z - float(_window_top(zp[g], palm, k)))
    np.testing.assert_array_equal(got, want)
    assert np.isposinf(got[0]).all()


def pick_bins_reference(zf: np.ndarray, h: ChosenHands, rule: PickRule) -> tuple[np.ndarray, np.ndarray]:
    """By definition: per chosen hand, the bins from one before its first to one after its last
    'high' bin inside the region; when two-or-more-inside bins high at d_lo count min_points, only
    those from the start up to tail_bins past the first of these and from tail_bins before the
    last of these to the end."""
    groups, nb = zf.shape
    width = max([1, *(h.e_hi - h.e_lo + 1).tolist()])
    pick = np.zeros((groups, nb), bool)
    counted = np.zeros(len(h.rows), bool)
    every = np.arange(nb)
    for i, r in enumerate(h.rows):
        lo, hi = h.e_lo[i], h.e_hi[i]
        b = lo + np.arange(width)
        v = zf[r, np.clip(b, 0, nb - 1)]
        high = v + h.depth32[i] >= rule.tip32
        a = b[high & (b >= lo) & (b <= hi)]
        q = b[high & (b >= lo + 2) & (b <= hi - 2) & (v.astype(float) + rule.d_lo >= rule.tip)]
        r_lo = (a[0] if len(a) else lo) - 1
        r_hi = a[-1] + 1 if len(a) else lo + width
        counted[i] = len(q) >= rule.min_points
        if counted[i]:  # from the region's start to the first's tail, from the last's tail to its end
            keep = (((every >= r_lo) & (every <= q[0] + rule.tail_bins))
                    | ((every >= q[-1] - rule.tail_bins) & (every <= r_hi)))
        else:
            keep = (every >= r_lo) & (every <= r_hi)
        pick[r] |= keep
    return pick, counted


def _chosen(rng: np.random.Generator, groups: int, n: int) -> ChosenHands:
    rows = np.sort(rng.choice(groups, n, replace=False)).astype(np.int64)
    e_lo = rng.integers(-3, NB - 5, n).astype(np.int64)  # some regions start before bin 0 ...
    e_hi = np.minimum(e_lo + rng.integers(0, 30, n), NB + 3).astype(np.int64)  # ... or end past the last
    return ChosenHands(rows, e_lo, e_hi, rng.uniform(0.0, 0.08, n).astype(np.float32))


@pytest.mark.parametrize("min_points", [1, 3, 6])
def test_pick_bins_equals_its_definition(min_points: int) -> None:
    rng = np.random.default_rng(6 + min_points)
    zf = _random_table(rng, 50)
    h = _chosen(rng, 50, 35)
    rule = PickRule(0.02, F32(0.05), 0.05, min_points, 2)
    got, got_c = pick_bins(zf, h, rule)
    want, want_c = pick_bins_reference(zf, h, rule)
    np.testing.assert_array_equal(got_c, want_c)
    np.testing.assert_array_equal(got, want)
    assert 0 < want_c.sum() < len(want_c) or min_points > 1


def _pads(rng: np.random.Generator, groups: int, frac: float = 0.6) -> PadRule:
    viable = np.flatnonzero(rng.random(groups) < frac)
    row_of_group = np.full(groups, -1, np.int64)
    row_of_group[viable] = np.arange(len(viable))
    pick = rng.random((groups, NB)) < 0.7
    centre = rng.uniform(-0.01, 0.01, len(viable)).astype(np.float32)
    depth = rng.uniform(0.0, 0.05, len(viable)).astype(np.float32)
    return PadRule(row_of_group, pick, centre, depth, *f32(0.02, 0.045, 0.03))


def _pad_filter(pads: PadRule, g: int, y: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    r = pads.row_of_group[g]
    yr = y - pads.centre[r]
    m = ((z + pads.depth[r] >= pads.tip) & (z <= pads.z_top) & pads.pick[g][bins_of(y, GRID)]
         & (np.abs(yr) < pads.half))
    return m, yr


def _assert_points(got: tuple[np.ndarray, ...], want: list[list[np.ndarray]]) -> None:
    for a, b in zip(got, (np.concatenate(c) for c in want), strict=True):
        np.testing.assert_array_equal(a, b)
    assert len(got[0]) > 50


def test_slab_pad_points_equals_numpy() -> None:
    rng = np.random.default_rng(8)
    sl, loc = random_slabs(rng)
    s, k = loc.shape[0], sl.rot_yz.shape[0]
    crop = Crop(*f32(0.012, 0.03, -1.0, -0.005))
    pads = _pads(rng, k * s)
    want: list[list[np.ndarray]] = [[], [], [], []]
    for o in range(k):  # orientation-major, as the groups are numbered
        r = sl.rot_yz[o]
        for si in range(s):
            g = o * s + si
            if pads.row_of_group[g] < 0:
                continue
            p = np.flatnonzero(np.abs(loc[si, 0]) <= crop.half_x)
            b, e = loc[si, 1, p], loc[si, 2, p]
            y, z = r[0, 0] * b + r[0, 1] * e, r[1, 0] * b + r[1, 1] * e
            m, yr = _pad_filter(pads, g, y, z)
            for c, v in zip(want, (np.full(m.sum(), pads.row_of_group[g]), yr[m], z[m], p[m]), strict=True):
                c.append(v)
    _assert_points(slab_pad_points(sl, crop, pads, GRID), want)


def test_hand_pad_points_equals_numpy() -> None:
    rng = np.random.default_rng(9)
    h = random_hands(rng, g=60, n=400)
    crop = Crop(*f32(0.03, 0.05, -0.02, 0.0))
    pads = _pads(rng, len(h.w))
    x, y, z = (sgemm(h.w, h.q)[:, i] for i in range(3))
    want: list[list[np.ndarray]] = [[], [], [], []]
    for g in np.flatnonzero(pads.row_of_group >= 0):
        m, yr = _pad_filter(pads, g, y[g], z[g])
        m &= (np.abs(x[g]) <= crop.half_x) & (z[g] >= crop.z_fin)
        p = np.flatnonzero(m)
        for c, v in zip(want, (np.full(len(p), pads.row_of_group[g]), yr[p], z[g, p], p), strict=True):
            c.append(v)
    _assert_points(hand_pad_points(h, crop, pads, GRID), want)


def pad_contacts_reference(pts: ContactPoints, normals: np.ndarray, closing: np.ndarray,
                           counted: np.ndarray, rule: ContactRule) -> tuple[np.ndarray, ...]:
    """Row by row, with masks; the normals summed one by one in the points' order (as the kernel)."""
    pts = pts._replace(y=pts.y.astype(float), z=pts.z.astype(float) + pts.depth[pts.row])
    n = len(counted)
    lo, hi, good = np.full(n, np.inf), np.full(n, -np.inf), np.zeros(n, bool)
    axis, zmean = np.zeros((n, 3)), np.zeros(n)
    between = (pts.z >= rule.tip) & (pts.z <= rule.palm)
    for r in range(n):
        mine = between & (pts.row == r)
        if mine.any():
            lo[r], hi[r] = pts.y[mine].min(), pts.y[mine].max()
        ok = bool((counted[r] or mine.sum() >= rule.min_points) and np.isfinite(lo[r]))
        zs, sides = 0.0, 0.0
        for side, edge in ((1.0, hi[r]), (-1.0, lo[r])):
            first = np.flatnonzero(mine & (np.abs(pts.y - edge) <= rule.tol))
            nf = normals[pts.point[first]].astype(float)
            c = closing[r]
            facing = side * (nf[:, 0] * c[0] + nf[:, 1] * c[1] + nf[:, 2] * c[2]) >= rule.cos_cone
            m = [0.0, 0.0, 0.0]
            for v in nf[facing]:
                m = [m[0] + v[0], m[1] + v[1], m[2] + v[2]]
            f = side / max(float(np.sqrt(m[0] * m[0] + m[1] * m[1] + m[2] * m[2])), 1e-12)
            m = [m[0] * f, m[1] * f, m[2] * f]
            ok = ok and 2 * int(facing.sum()) >= len(first) and m[0] * c[0] + m[1] * c[1] + m[2] * c[2] >= rule.cos_antipodal
            axis[r] += m
            zsum = 0.0
            for zz in pts.z[first]:
                zsum += zz
            zs += zsum / max(len(first), 1)
            sides += 1.0 if len(first) else 0.0
        good[r], zmean[r] = ok, zs / max(sides, 1.0)
    return lo, hi, good, axis, zmean


@pytest.mark.parametrize("runs", ["sorted", "shuffled"])
def test_pad_contacts_equals_a_row_by_row_reference(runs: str) -> None:
    """Sorted by row as the pad-point kernels give them, or shuffled (a row's points in many runs:
    its sums must still be taken in the points' order)."""
    rng = np.random.default_rng(10)
    n, m = 40, 3000
    row = np.sort(rng.integers(1, n, m))  # row 0 holds no point
    if runs == "shuffled":
        row = rng.permutation(row)
    y = np.round(rng.uniform(-0.03, 0.03, m), 3)  # on a mm grid: ties at the extremes
    z = rng.uniform(-0.03, 0.07, m)
    normals = rng.normal(size=(500, 3)).astype(np.float32)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    normals[:20] = 0.0  # zero normals: the 1e-12 guard
    closing = np.linalg.qr(rng.normal(size=(n, 3, 3)))[0][:, 0]
    depth = rng.uniform(0.0, 0.04, n)
    pts = ContactPoints(row, y.astype(np.float32), z.astype(np.float32), rng.integers(0, 500, m), depth)
    counted = rng.random(n) < 0.3
    for rule in (ContactRule(0.02, 0.09, 6, 0.001, 0.0, -0.5), ContactRule(0.02, 0.09, 60, 0.004, -1.0, -1.0)):
        got = pad_contacts(pts, normals, closing, counted, rule)
        want = pad_contacts_reference(pts, normals, closing, counted, rule)
        for a, b in zip(got, want, strict=True):
            np.testing.assert_array_equal(a, b)
    assert got[2].sum() > 0 and not got[2].all()


def test_window_max_equals_slices() -> None:
    rng = np.random.default_rng(11)
    a = _random_table(rng, 20)
    rows = rng.integers(0, 20, 300).astype(np.int64)
    b0 = rng.integers(0, NB, 300).astype(np.int64)
    b1 = np.clip(b0 + rng.integers(-2, 10, 300), 0, NB - 1).astype(np.int64)  # some empty windows
    want = [float(a[r, i:j + 1].max()) if j >= i else -np.inf for r, i, j in zip(rows, b0, b1, strict=True)]
    np.testing.assert_array_equal(window_max(a, rows, b0, b1), np.array(want))


# ---------------------------------------------------------------------------------------------
# inner


INNER_CROP = InnerCrop(*f32(0.012, -0.01, -0.004, 0.06, 0.03, 0.02, -0.02, 0.07))


def inner_kept_reference(a: np.ndarray, y: np.ndarray, z: np.ndarray, c: InnerCrop) -> np.ndarray:
    return (((a <= c.finger_half_x) & (z >= c.finger_z) & (y >= c.finger_y_lo) & (y <= c.finger_y_hi))
            | ((a <= c.palm_half_x) & (z >= c.palm_z) & (y >= c.palm_y_lo) & (y <= c.palm_y_hi)))


def test_inner_kept_equals_the_crop_masks() -> None:
    rng = np.random.default_rng(12)
    c = INNER_CROP
    limits = np.array(c, np.float32)
    a, y, z = (rng.choice(np.concatenate([limits, rng.uniform(-0.05, 0.08, 50).astype(np.float32)]), 4000)
               for _ in range(3))  # the limits themselves: ≤ and ≥ are inclusive
    a = np.abs(a)
    got = np.array([_inner_kept(ai, yi, zi, c) for ai, yi, zi in zip(a, y, z, strict=True)])
    want = inner_kept_reference(a, y, z, c)
    np.testing.assert_array_equal(got, want)
    assert 0 < want.sum() < len(want)


def test_inner_crop_points_equals_numpy() -> None:
    rng = np.random.default_rng(14)
    h = random_hands(rng, g=50, n=400)
    x, y, z = (sgemm(h.w, h.q)[:, i] for i in range(3))
    g, p = np.nonzero(inner_kept_reference(np.abs(x), y, z, INNER_CROP))  # group-major, point order
    got = inner_crop_points(h, INNER_CROP)
    for a, b in zip(got, (x[g, p], y[g, p], z[g, p], g, p), strict=True):
        np.testing.assert_array_equal(a, b)
    assert len(g) > 100
    empty = inner_crop_points(Hands(h.w[:0], h.q), INNER_CROP)
    assert all(len(c) == 0 for c in empty)


def test_inner_has_gap_equals_runs_of_free_bins() -> None:
    rng = np.random.default_rng(15)
    h = random_hands(rng, g=80, n=300)
    h.q[:3] *= 0.5
    gap = GapRule(*f32(0.01, -0.03, 0.03, 1000.0), 40, 6)
    x, y, z = (sgemm(h.w, h.q)[:, i] for i in range(3))
    m = (inner_kept_reference(np.abs(x), y, z, INNER_CROP) & (np.abs(x) <= gap.half_x)
         & (z >= gap.tip) & (z <= gap.palm) & (y >= 0.0))
    want = np.zeros(len(h.w), bool)
    for g in range(len(h.w)):
        occ = np.zeros(gap.bins, bool)
        occ[np.minimum((y[g, m[g]] * gap.inv_bin).astype(np.int64), gap.bins - 1)] = True
        occ[0], occ[-1] = True, False
        runs = np.diff(np.r_[-1, np.flatnonzero(occ)]) - 1  # free bins before each occupied one
        want[g] = bool((runs >= gap.min_free).any())
    np.testing.assert_array_equal(inner_has_gap(h, INNER_CROP, gap), want)
    assert 0 < want.sum() < len(want)


def test_inner_open_equals_first_gaps() -> None:
    """The inner gate's kernel finds a gap exactly where first_gaps over the gathered points does,
    on a tube's and the mug's groups (some open, some not)."""
    hand = load_gripper("franka_hand").geometry
    cfg = SamplerConfig()
    geo = mode_geometry("inner", hand, cfg)
    rng = np.random.default_rng(5)
    tube = trimesh.creation.annulus(r_min=0.03, r_max=0.04, height=0.03, sections=64)
    for mesh in (tube, demo_mesh()):
        pts, nrm = surface_cloud(mesh, num_points=cfg.num_points, voxel=cfg.voxel, rng=rng)
        idx = rng.choice(len(pts), 60, replace=False)
        normal, curv = local_frames(pts, nrm, cKDTree(pts), idx, cfg.nn_radius)
        basis = np.stack([curv, np.cross(normal, curv), normal], axis=1)
        axes = np.einsum("kij,sjl->skil", rotations("inner", 8), basis).reshape(-1, 3, 3)
        origin = np.repeat(pts[idx], 8, axis=0)
        p1 = np.vstack([pts.T, np.ones(len(pts))]).astype(np.float32)
        want = np.isfinite(first_gaps(inner_points(p1, origin, axes, geo, cfg), len(axes), geo, cfg))
        got = inner_open(p1, origin, axes, geo, cfg)
        assert 0 < want.sum() < len(want)
        np.testing.assert_array_equal(got, want)
        assert hands(p1, origin, axes).w.dtype == np.float32


def test_inner_gate_equals_numpy() -> None:
    """The gate transforms the cloud into each sample's basis itself (as sgemm): the same answer as
    numpy's masks on the transformed cloud, and the limits e_lo (excluded) and e_hi (included)."""
    rng = np.random.default_rng(16)
    r2, e_lo, e_hi = f32(4e-4, 0.02, 0.09)
    bases = random_hands(rng, g=60, n=300)
    bases.w[0] = 0.0  # every point at the sample: e = 0, never in (e_lo, e_hi]
    loc = sgemm(bases.w, bases.q)
    a, b, e = loc[:, 0], loc[:, 1], loc[:, 2]
    want = ((e > e_lo) & (e <= e_hi) & (a * a + b * b <= r2)).any(axis=1)
    np.testing.assert_array_equal(inner_gate(bases, r2, e_lo, e_hi), want)
    assert not want[0] and 0 < want.sum() < len(want)
    # one point on each limit, the basis the identity: e ≤ e_hi counts, e > e_lo strictly
    eye = np.broadcast_to(np.eye(3, 4, dtype=np.float32), (2, 3, 4)).copy()
    for e_pt, inside in ((e_hi, True), (e_lo, False)):
        q = np.array([[0.0], [0.0], [e_pt], [1.0]], np.float32)
        assert sgemm(eye, q)[0, 2, 0] == e_pt
        np.testing.assert_array_equal(inner_gate(Hands(eye, q), r2, e_lo, e_hi), [inside, inside])


# ---------------------------------------------------------------------------------------------
# search: de-duplication


def test_near_pairs_drop_equals_kd_tree_pairs() -> None:
    """The sort-and-sweep de-duplication drops what cKDTree.query_pairs(1, p=inf) pairs drop."""
    rng = np.random.default_rng(11)
    cfg = SamplerConfig()
    origin = rng.integers(0, 6, size=(3000, 3)) * 0.0007 + rng.normal(size=(3000, 3)) * 1e-4
    axes = np.linalg.qr(rng.normal(size=(4, 3, 3)))[0][rng.integers(0, 4, 3000)]
    ang = np.deg2rad(cfg.dedup_angle_deg)
    feat = np.concatenate([origin / cfg.dedup_pos, axes[:, 1] / ang, axes[:, 2] / ang], axis=1)
    pairs = cKDTree(feat).query_pairs(1.0, p=np.inf, output_type="ndarray")
    drop = np.zeros(len(origin), bool)
    drop[pairs.max(axis=1)] = True
    assert 0 < drop.sum() < len(drop)
    np.testing.assert_array_equal(dedup(origin, axes, cfg), np.flatnonzero(~drop))
    order = np.argsort(feat[:, 0], kind="stable")
    np.testing.assert_array_equal(near_pairs_drop(np.ascontiguousarray(feat[order]), order), drop)
    one = np.zeros((1, 9))
    assert near_pairs_drop(one, np.zeros(1, np.int64)).tolist() == [False]


def test_kernel_modules_are_where_the_docs_say() -> None:
    root = Path(__file__).resolve().parents[1] / "pbss_engine" / "sampling"
    assert not (root.parent / "sampling.py").exists()
    for k in KERNELS:
        assert Path(k.py_func.__code__.co_filename).parent == root
