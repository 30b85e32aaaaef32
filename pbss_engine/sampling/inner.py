"""The inner search: the closed fingers go in through an opening and open against its walls.

Fingers closed, inserted into an opening, pads level with the sample: the closing axis is the
wall's normal; the hand slides along X onto the widest chord (through a hole's axis) and is tested
exactly, point by point, against the fingers' outline grown by a rounded clearance (a hole only a
little wider than the closed fingers' diagonal leaves no room for 1 mm bins). Viable when the
closed fingers and the palm are free, both walls at pad height lie within the opening stroke, and
the walls' contact regions over the pad footprint face the pads (:func:`search_inner`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, cast

import numpy as np
from numpy.typing import NDArray

from pbss_engine.sampling.config import F32, F64, I64, Bools, SamplerConfig
from pbss_engine.sampling.hand import BIN, Hands, ModeGeometry, hands
from pbss_engine.sampling.inner_kernels import (
    GapRule,
    InnerCrop,
    inner_crop_points,
    inner_gate,
    inner_has_gap,
)
from pbss_engine.sampling.jit import f32
from pbss_engine.sampling.records import Found

X_SEARCH = 0.003  # inner grasps: the hand slides along X up to this far, to the widest chord [m]
X_STEP = 0.00025  # ... in steps of this [m]
GAP_TOL = 0.0005  # inner orientations of a sample kept: gap within this of its widest [m]


@dataclass(frozen=True)
class InnerPoints:
    """Points of inner groups in their hand frames (origin at the sample point) [m], sorted by group:
    what the closed fingers (slid along X by up to X_SEARCH) or the palm can touch."""

    x: F32
    y: F32
    z: F32
    grp: I64
    pt: I64  # index into the cloud


def inner_reach(geo: ModeGeometry, cfg: SamplerConfig) -> tuple[float, float, float]:
    """(depth of the wall contact regions behind the first contact, lowest and highest hand-frame y
    of the finger points that matter) [m]. The sample is a near-wall point at y = 0, so nothing
    behind y = −depth touches or limits the near finger; beyond y_max lies no hand centre's wall."""
    depth = max(cfg.voxel, BIN) + cfg.contact_tol
    y_max = float(geo.placements.max()) + geo.finger_bands[0][1] + X_SEARCH + 2.0 * BIN
    return depth, -depth, y_max


def inner_crop(geo: ModeGeometry, cfg: SamplerConfig) -> InnerCrop:
    """What an inner hand can touch: the finger column widened by the X search and the rounded
    clearance, from the fingertips' clearance up; the palm's slab."""
    clr = geo.clearance
    _, y_lo, y_max = inner_reach(geo, cfg)
    hx_f, hx_p = geo.half_x + X_SEARCH, geo.palm_half[0] + X_SEARCH
    z_f, z_p = geo.tip_z - clr, geo.palm_z - clr
    py_lo, py_hi = -geo.palm_half[1], float(geo.placements.max()) + geo.palm_half[1]
    return InnerCrop(*f32(hx_f, z_f, y_lo, y_max, hx_p, z_p, py_lo, py_hi))


def inner_points(cloud: F32, origin: F64, axes: F64, geo: ModeGeometry, cfg: SamplerConfig) -> InnerPoints:
    """The points of the groups (hand axes (groups, 3, 3) rows X, Y, Z at origin (groups, 3), object
    frame) in their :func:`inner_crop`; cloud: (4, n) homogeneous."""
    cols = inner_crop_points(hands(cloud, origin, axes), inner_crop(geo, cfg))
    return InnerPoints(*cols)


def _gap_bins(geo: ModeGeometry, cfg: SamplerConfig) -> tuple[int, int]:
    """(bins from the sample to the reach, free bins that make a gap) of :func:`first_gaps`:
    generous, since sliding along X and the binning can each widen the gap a little."""
    _, _, y_max = inner_reach(geo, cfg)
    f0 = geo.finger_bands[0][1] - geo.clearance
    return int(np.ceil(y_max / BIN)) + 1, int(np.floor((2.0 * f0 - X_SEARCH - 2.0 * BIN) / BIN))


def inner_open(cloud: F32, origin: F64, axes: F64, geo: ModeGeometry, cfg: SamplerConfig) -> Bools:
    """Per group, does :func:`first_gaps` find a gap between the walls? Groups without one yield no
    inner grasp (:func:`search_inner` drops them first), so they are skipped before their points
    are gathered. The same points, thresholds and bins as :func:`inner_points` and
    :func:`first_gaps`, without storing the points."""
    nb, thr = _gap_bins(geo, cfg)
    half_x, tip, palm, inv_bin = f32(geo.half_x - geo.clearance, geo.tip_z, geo.palm_z, 1.0 / BIN)
    gap = GapRule(half_x, tip, palm, inv_bin, nb, thr)
    return cast(Bools, inner_has_gap(hands(cloud, origin, axes), inner_crop(geo, cfg), gap))


def reduce_groups(op: np.ufunc, vals: NDArray[Any], grp: I64, n: int, fill: float) -> NDArray[Any]:
    """op (np.maximum, np.minimum, np.add) over the rows of vals (m, ...) of each group; grp (m,)
    sorted. Groups without rows get `fill`. Contiguous segments: one reduceat, no scatter."""
    out = np.full((n, *vals.shape[1:]), fill, vals.dtype)
    if len(grp):
        starts = np.flatnonzero(np.concatenate([[True], grp[1:] != grp[:-1]]))
        out[grp[starts]] = op.reduceat(vals, starts, axis=0)
    return out


def first_gaps(pts: InnerPoints, groups: int, geo: ModeGeometry, cfg: SamplerConfig) -> F64:
    """Per group, a hand-frame y [m] between the near and the far wall (NaN where there is none): the
    middle of the first run of free 1 mm bins from the sample (y = 0) that is nearly wide enough
    for the closed fingers, in the column the unshifted fingers (no clearance) sweep."""
    hx0 = geo.half_x - geo.clearance
    nb, min_free = _gap_bins(geo, cfg)
    m = (np.abs(pts.x) <= hx0) & (pts.z >= geo.tip_z) & (pts.z <= geo.palm_z) & (pts.y >= 0.0)
    b = np.minimum((pts.y[m] * (1.0 / BIN)).astype(np.int64), nb - 1)
    occ = np.zeros((groups, nb), bool)
    occ[pts.grp[m], b] = True
    occ[:, 0] = True  # the sample itself
    occ[:, -1] = False  # beyond the reach: no far wall
    idx = np.arange(nb)
    last = np.maximum.accumulate(np.where(occ, idx, -1), axis=1)
    prev = np.concatenate([np.full((groups, 1), -1), last[:, :-1]], axis=1)  # last occupied before
    run = np.where(occ, idx - 1 - prev, -1)  # free bins just before each occupied one
    hit = run >= min_free
    first = np.argmax(hit, axis=1)
    rows = np.arange(groups)
    mid = (prev[rows, first] + 1 + first) * (0.5 * BIN)
    return np.where(hit.any(axis=1), mid, np.nan)


@dataclass(frozen=True)
class _InnerSearch:
    """What the steps of one inner search share: the groups' points and hands, the cloud's normals
    (object frame), the finger outline without clearance [m] and the split y between the walls."""

    pts: InnerPoints
    axes: F64  # (groups, 3, 3) rows X, Y, Z in the object frame
    normals: F32  # (n, 3)
    geo: ModeGeometry
    cfg: SamplerConfig
    owner: I64  # (groups,) the sample each group belongs to
    finger_half_x: float  # closed fingers' half extent along X, no clearance
    finger_half_y: float  # ... and along Y
    split: F32  # (groups,) y between near and far wall, −inf where no gap

    @property
    def groups(self) -> int:
        return len(self.axes)


@dataclass(frozen=True)
class _Fits:
    """The groups whose closed fingers fit between the walls: their rows, the X shift [m] with the
    widest gap, and the range of hand centres along Y [m] that keeps the fingers free."""

    rows: I64
    shift: F64
    centre_lo: F64
    centre_hi: F64

    @property
    def n(self) -> int:
        return len(self.rows)


def _shifts() -> F32:
    """The X shifts tried [m], ordered by |u| (0, +step, −step, ...) so that ties keep the least."""
    k = int(round(X_SEARCH / X_STEP))
    return (np.arange(1, 2 * k + 2) // 2 * np.where(np.arange(2 * k + 1) % 2, -1, 1) * X_STEP).astype(np.float32)


def _widest_shift(s: _InnerSearch) -> _Fits:
    """Step 2: per group the shift along X with the widest clearance gap between the walls, kept
    where the closed fingers fit and the orientation opens (nearly) its sample's widest gap."""
    geo, pts, clr = s.geo, s.pts, s.geo.clearance
    hx0, f0, groups = s.finger_half_x, s.finger_half_y, s.groups
    has_gap = np.isfinite(s.split)
    shifts = _shifts()
    col = (has_gap[pts.grp] & (pts.z >= geo.tip_z - clr) & (pts.z <= geo.palm_z)
           & (np.abs(pts.x) <= hx0 + X_SEARCH + clr))
    col_group, col_x, col_y = pts.grp[col], pts.x[col], pts.y[col]
    # per (point, shift): how far the point lies outside the finger's side, and the rounded
    # clearance there (full clearance beside the finger, a circle beyond its side)
    outside = np.abs(col_x[:, None] - shifts[None, :]) - np.float32(hx0)
    rounded = np.where(outside <= 0.0, np.float32(clr),
                       np.sqrt(np.maximum(np.float32(clr * clr) - outside * outside, 0.0)))
    touch = outside < clr
    near = col_y < s.split[col_group]
    near_limit = np.where(touch & near[:, None], col_y[:, None] + rounded, -np.inf).astype(np.float32)
    far_limit = np.where(touch & ~near[:, None], col_y[:, None] - rounded, np.inf).astype(np.float32)
    near_max = reduce_groups(np.maximum, near_limit, col_group, groups, -np.inf)
    far_min = reduce_groups(np.minimum, far_limit, col_group, groups, np.inf)
    gap = far_min - near_max
    best = np.argmax(gap, axis=1)
    rows = np.arange(groups)
    widest = gap[rows, best]
    fit = has_gap & (widest >= 2.0 * f0)
    # of a sample's orientations, those that open (nearly) the widest gap: the hand enters along
    # the opening's axis, not slanted across it where the wall wraps further round the fingers
    top = np.full(int(s.owner.max()) + 1 if groups else 0, -np.inf, np.float32)
    np.maximum.at(top, s.owner[fit], widest[fit])
    fit &= widest >= top[s.owner] - GAP_TOL
    rows = rows[fit]
    return _Fits(rows, shifts[best[fit]].astype(float),
                 near_max[rows, best[fit]].astype(float) + f0, far_min[rows, best[fit]].astype(float) - f0)


@dataclass(frozen=True)
class _Walls:
    """Step 3's result per fitting group: the walls' fronts lo (near) and hi (far) along Y [m], whether
    their contact regions face the pads, and the antipodal axis (object frame, not normalised)."""

    lo: F64
    hi: F64
    good: Bools
    axis: F64


def _walls(s: _InnerSearch, fits: _Fits) -> _Walls:
    """Step 3: the walls at pad height over the footprint of the shifted hand.

    Extremes lo, hi (width = hi − lo), and the contact regions: per footprint cell the wall's front
    (within contact_tol), within a cell of the extreme. Their mean normals must face ±Y within
    antipodal_deg and most of their normals within contact_cone_deg. A concave wall meets a flat
    pad at the footprint's edges, so the first contacts alone would judge the wall by one edge when
    the hand is off-centre."""
    geo, cfg, pts, hx0, n = s.geo, s.cfg, s.pts, s.finger_half_x, fits.n
    row_of_group = np.full(s.groups, n, dtype=np.int64)
    row_of_group[fits.rows] = np.arange(n)
    j = row_of_group[pts.grp]
    shift_ext = np.append(fits.shift, np.inf).astype(np.float32)
    footprint = (j < n) & (pts.z >= geo.pad_band[0]) & (pts.z <= geo.pad_band[1])
    footprint &= np.abs(pts.x - shift_ext[np.minimum(j, n)]) <= hx0
    j, xf, yf, zf, pt = (j[footprint], pts.x[footprint] - shift_ext[j[footprint]], pts.y[footprint],
                         pts.z[footprint], pts.pt[footprint])
    far = yf >= s.split[fits.rows][j] if n else np.zeros(0, bool)
    towards = np.where(far, -yf, yf).astype(float)  # distance towards the fingers: the front is the max
    near = ~far
    lo = reduce_groups(np.maximum, towards[near], j[near], n, -np.inf)
    hi = -reduce_groups(np.maximum, towards[far], j[far], n, -np.inf)
    cell = max(cfg.voxel, BIN)
    depth = cell + cfg.contact_tol
    ncx = int(np.ceil(2.0 * hx0 / cell)) + 1
    ncz = int(np.ceil((geo.pad_band[1] - geo.pad_band[0]) / cell)) + 1
    cx_i = np.clip(((xf + hx0) / cell).astype(np.int64), 0, ncx - 1)
    cz_i = np.clip(((zf - geo.pad_band[0]) / cell).astype(np.int64), 0, ncz - 1)
    key = ((j * 2 + far) * ncx + cx_i) * ncz + cz_i
    front = np.full(n * 2 * ncx * ncz, -np.inf)
    np.maximum.at(front, key, towards)
    edge = np.where(far, -hi[j], lo[j])
    region = (towards >= front[key] - cfg.contact_tol) & (towards >= edge - depth)
    closing = s.axes[fits.rows, 1]
    cos_a = np.cos(np.deg2rad(cfg.antipodal_deg))
    cos_c = np.cos(np.deg2rad(cfg.contact_cone_deg))
    good = np.isfinite(lo) & np.isfinite(hi)
    axis = np.zeros((n, 3))
    for side in (False, True):  # near wall: normals along +Y; far wall: along −Y
        at = np.flatnonzero(region & (far == side))
        ja, nf = j[at], s.normals[pt[at]].astype(float)
        sgn = -1.0 if side else 1.0
        facing = sgn * np.einsum("ni,ni->n", nf, closing[ja]) >= cos_c
        cnt = np.bincount(ja, minlength=n)
        good &= (cnt > 0) & (2 * np.bincount(ja, facing, minlength=n) >= cnt)
        jf, nf = ja[facing], nf[facing]
        mean = np.stack([np.bincount(jf, nf[:, i], minlength=n) for i in range(3)], axis=1).astype(float)
        mean *= sgn / np.maximum(np.linalg.norm(mean, axis=1, keepdims=True), 1e-12)
        good &= np.einsum("ni,ni->n", mean, closing) >= cos_a
        axis += mean
    return _Walls(lo, hi, good, axis)


def _palm_free(s: _InnerSearch, fits: _Fits, centre: F64) -> Bools:
    """Step 4's palm test: no point in the palm's slab over the shifted, centred hand."""
    geo, pts, n = s.geo, s.pts, fits.n
    row_of_group = np.full(s.groups, n, dtype=np.int64)
    row_of_group[fits.rows] = np.arange(n)
    palm = pts.z >= geo.palm_z - geo.clearance
    jp = row_of_group[pts.grp[palm]]
    in_fit = jp < n
    jp = jp[in_fit]
    ce = centre[jp] if n else np.zeros(0)
    hit = ((np.abs(pts.x[palm][in_fit] - fits.shift[jp]) <= geo.palm_half[0])
           & (np.abs(pts.y[palm][in_fit] - ce) <= geo.palm_half[1]))
    return cast(Bools, np.bincount(jp[hit], minlength=n) == 0)


def search_inner(
    pts: InnerPoints, axes: F64, normals: F32, geo: ModeGeometry, cfg: SamplerConfig, *, owner: I64
) -> Found:
    """Inner grasps of groups (axes: (groups, 3, 3) rows X, Y, Z in the object frame; owner: the
    sample of each group): the closed fingers at the sample's height, between the near wall (the
    sample's, y ≈ 0) and a far wall.

    1. A split y between the walls (:func:`first_gaps`); points below it are near-wall points.
    2. Slide the hand along X (±X_SEARCH) to the widest gap: per shift u, the near limit A(u) is the
       highest near point plus its clearance to the finger's rounded outline (clearance at |x−u| ≤
       the finger's half extent, falling off as a circle beyond it), the far limit B(u) likewise.
       The closed fingers fit where B − A ≥ their width; on a hole this centres the hand on the
       chord through the axis, which the sample's normal misses by ~r·(normal error).
    3. The walls at pad height over the pad footprint (:func:`_walls`).
    4. The hand centred between the walls where the free range allows; the palm must stay free.
    """
    split = first_gaps(pts, len(axes), geo, cfg)
    s = _InnerSearch(pts, axes, normals, geo, cfg, owner, geo.half_x - geo.clearance,
                     geo.finger_bands[0][1] - geo.clearance,
                     np.where(np.isfinite(split), split, -np.inf).astype(np.float32))
    fits = _widest_shift(s)
    walls = _walls(s, fits)
    # 4. centred between the walls within the free range; the palm free
    good = walls.good & np.isfinite(walls.lo) & np.isfinite(walls.hi)
    lo, hi = np.where(good, walls.lo, 0.0), np.where(good, walls.hi, 0.0)
    mid = (lo + hi) / 2.0
    centre = np.clip(mid, fits.centre_lo, fits.centre_hi)
    width = hi - lo
    reach = float(geo.placements.max()) + geo.max_width  # what inner_gate allows
    valid = good & _palm_free(s, fits, centre) & (width <= geo.max_width) & (hi <= reach)
    return Found(
        group=fits.rows[valid],
        axis=walls.axis[valid] / np.maximum(np.linalg.norm(walls.axis[valid], axis=1, keepdims=True), 1e-12),
        centre=centre[valid],
        depth=np.zeros(int(valid.sum())),
        width=width[valid],
        off_centre=np.abs(centre - mid)[valid],
        gpd_off_centre=np.abs((fits.centre_lo + fits.centre_hi) / 2.0 - mid)[valid],
        shift_x=fits.shift[valid],
    )


def samples_with_inner_room(bases: Hands, geo: ModeGeometry) -> Bools:
    """Per sample (bases: the transforms into each sample's basis and the cloud, w · q the cloud in
    it): can an inner grasp exist at all?

    Exact necessary condition, so skipping the others changes no result. For every inner
    orientation the hand's y is the normal, and the walls are points within the finger slab and pad
    band, i.e. within the cylinder a² + b² ≤ R² about the normal. The sample itself is such a point
    on the near side (y = 0), so the far wall needs 2·(closed half-width) < e ≤ last placement + stroke.
    """
    s = bases.w.shape[0]
    if not geo.pad_band[0] <= 0.0 <= geo.pad_band[1]:
        return np.ones(s, bool)  # the sample is not a wall point: no cheap bound, search them all
    zmax = max(abs(geo.pad_band[0]), abs(geo.pad_band[1])) + 1e-4
    r2 = (geo.half_x + X_SEARCH) ** 2 + zmax**2
    e_lo = 2.0 * geo.finger_bands[0][1] - 1e-4
    e_hi = float(geo.placements.max()) + geo.max_width + 1e-4
    return cast(Bools, inner_gate(bases, *f32(r2, e_lo, e_hi)))
