"""The outer search: the fingers open around the object (GPD's candidates, centred).

Per group the cloud's points are binned along the hand's Y; per (group, bin) the highest point is
all the collision test needs, because each finger is a column from its tip up to the palm and the
palm a slab above the palm face. From these maxima the deepest collision-free insertion of every
lateral placement follows at once. GPD's middle free placement is pushed as deep as it stays free,
the pads moved onto their first contacts, then the hand shifted along Y so both pads are
equidistant from the points between them (centred) where it stays free.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from pbss_engine.sampling.config import F32, F64, I64, Bools, SamplerConfig
from pbss_engine.sampling.hand import BIN, BinGrid, Crop, Hands, ModeGeometry, z_floors
from pbss_engine.sampling.jit import f32
from pbss_engine.sampling.outer_kernels import (
    ChosenHands,
    ContactPoints,
    ContactRule,
    PadRule,
    PickRule,
    Slabs,
    Windows,
    free_depths,
    hand_bin_maxima,
    hand_pad_points,
    pad_contacts,
    pick_bins,
    slab_bin_maxima,
    slab_pad_points,
    window_max,
)
from pbss_engine.sampling.records import Found


def outer_slabs(bases: Hands, rot: F64) -> Slabs:
    """Points of every (sample, rotation about the curvature axis) group; bases: per sample the
    transform into its (curvature, tangent, normal) basis and the cloud (w: (s, 3, 4), q: (4, n)).
    The curvature coordinate is the hand's x for every rotation, so the crop to the finger slab and
    the palm is one test per sample and point; only (y, z) are rotated, per orientation, inside the
    kernels (:func:`slab_bin_maxima`, :func:`slab_pad_points`). The finger points are not cropped
    in z: those below the deepest fingertips change no bin maximum that matters and meet no pad."""
    assert np.all(rot[:, 1:, 0] == 0.0) and np.all(rot[:, 0, 0] == 1.0)
    r = rot.astype(np.float32)
    return Slabs(np.ascontiguousarray(bases.w), np.ascontiguousarray(bases.q), np.ascontiguousarray(r[:, 1:, 1:]))


@dataclass(frozen=True)
class _Bins:
    """The lateral bins of one search: bin b covers y ∈ [y0 + b·BIN, y0 + (b+1)·BIN) [m], hand frame."""

    y0: float
    count: int

    @staticmethod
    def covering(geo: ModeGeometry) -> _Bins:
        """Bins over everything any placement's fingers or palm can reach, two spare on each side."""
        reach = float(np.abs(geo.placements).max()) + max(
            geo.palm_half[1], *(abs(v) for band in geo.finger_bands for v in band)
        )
        return _Bins(-reach - 2.0 * BIN, int(np.ceil(2.0 * (reach + 2.0 * BIN) / BIN)) + 1)

    def grid(self) -> BinGrid:
        y0, inv_bin = f32(self.y0, 1.0 / BIN)
        return BinGrid(y0, inv_bin, self.count)

    def of(self, y: F64 | float) -> I64:
        """The bin of y [m] (float64, unclamped)."""
        return np.floor((np.asarray(y) - self.y0) / BIN).astype(np.int64)

    def windows(self, placements: F64, bands: tuple[tuple[float, float], ...]) -> Windows:
        """The bins b0..b1 of each (placement, band) window, as the segments between all the
        windows' edges (breakpoints) and per window its first and past-the-last segment."""
        b = np.clip(self.of(placements[:, None, None] + np.asarray(bands, float)[None]), 0, self.count - 1)
        b[..., 1] += 1
        edges = np.unique(b)
        return Windows(edges, np.searchsorted(edges, b).astype(np.int64))


@dataclass(frozen=True)
class _Occupancy:
    """Per (group, bin) the highest hand z [m] of the finger-slab points (finger) and of what the
    palm or the fingers meet (palm), float32 (groups, bins)."""

    finger: NDArray[np.float32]
    palm: NDArray[np.float32]
    bins: _Bins

    def free_depth(self, geo: ModeGeometry, centre: F64, rows: I64) -> F64:
        """Deepest origin depth [m] at which the hand centred at `centre` (per row) stays free."""
        of = self.bins.of
        top = np.full(len(rows), -np.inf)
        for lo, hi in geo.finger_bands:
            top = np.maximum(top, _window_max(self.finger, rows, of(centre + lo), of(centre + hi)))
        ph = geo.palm_half[1]
        top_p = _window_max(self.palm, rows, of(centre - ph), of(centre + ph))
        return np.asarray(np.minimum(geo.tip_z - top, geo.palm_z - top_p))


@dataclass(frozen=True)
class _Chosen:
    """GPD's middle free placement of each viable group: its row, hand centre along Y [m] and
    origin depth [m] (as deep as it stays free, at most the preferred depth)."""

    rows: I64
    centre: F64
    depth: F64


@dataclass(frozen=True)
class _PadSide:
    """What the contact tests of the chosen hands look at: the picked points between the pads, in
    the hand frame at the sample origin, and the rows' closing axes (object frame)."""

    points: ContactPoints  # its depth is replaced by the one :meth:`contacts` is asked for
    closing: F64  # (rows, 3) each row's hand Y, object frame
    normals: F32  # (n, 3) the cloud's normals, object frame
    counted: Bools  # rows known to hold min_points between the pads at any depth
    rule: ContactRule

    def contacts(self, depth: F64) -> tuple[F64, F64, Bools, F64, F64]:
        """:func:`pad_contacts` with every row's origin at `depth` [m]: lo, hi, good, axis, mean z."""
        at = self.points._replace(depth=depth)
        lo, hi, good, axis, zc = pad_contacts(at, self.normals, self.closing, self.counted, self.rule)
        return lo, hi, good, axis, zc


def _window_max(a: NDArray[np.float32], rows: I64, b0: I64 | int, b1: I64 | int) -> F64:
    """max of a[rows, b0:b1+1] per row (−inf where empty); b0, b1 scalars or per-row bin indices."""
    nb = a.shape[1]
    lo = np.clip(np.broadcast_to(b0, rows.shape), 0, nb - 1).astype(np.int64)
    hi = np.clip(np.broadcast_to(b1, rows.shape), 0, nb - 1).astype(np.int64)
    out: F64 = window_max(a, np.ascontiguousarray(rows, np.int64), lo, hi)
    return out


def _occupancy(points: Hands | Slabs, geo: ModeGeometry, crop: Crop, bins: _Bins) -> _Occupancy:
    if isinstance(points, Slabs):
        finger, palm = slab_bin_maxima(points, crop, bins.grid())
    else:
        finger, palm = hand_bin_maxima(points, crop, bins.grid())
    return _Occupancy(finger, palm, bins)


def _middle_placement(occ: _Occupancy, geo: ModeGeometry) -> _Chosen:
    """Per group, the free depth of its hand at every placement, and GPD's middle hand of those free
    past the shallowest depth: the ceil(n/2)-th."""
    bins, d_lo, d_hi = occ.bins, *geo.depth_range
    finger = bins.windows(geo.placements, geo.finger_bands)
    palm = bins.windows(geo.placements, ((-geo.palm_half[1], geo.palm_half[1]),))
    deep = free_depths(occ.finger, occ.palm, finger, palm, (geo.tip_z, geo.palm_z))
    free = deep > d_lo
    nfree = free.sum(axis=1)
    ok = nfree > 0
    rank = np.cumsum(free, axis=1)
    target = np.ceil(nfree / 2.0).astype(np.int64)
    choice = np.argmax(free & (rank == target[:, None]), axis=1)
    rows = np.arange(len(deep))[ok]
    return _Chosen(rows, geo.placements[choice[ok]], np.minimum(deep[rows, choice[ok]] - 1e-6, d_hi))


def _pad_points(points: Hands | Slabs, occ: _Occupancy, chosen: _Chosen, *, geo: ModeGeometry,
                crop: Crop, cfg: SamplerConfig) -> tuple[ContactPoints, Bools]:
    """The points each chosen hand's pads can meet at any depth in [d_lo, depth], shifted into its
    hand (y from its centre), and the rows counted to hold min_points.

    Only those near either extreme between the fingers matter (the extremes and the first contacts
    within contact_tol of them): the bins say where they are, so one pass over the points picks
    them out and the contact tests run on a small part of them. A bin holds a point between the
    fingers iff its highest point is high enough: both z tests are monotone in z. Bins two or more
    inside the region's edges lie wholly inside. At the shallowest depth d_lo the fewest bins
    qualify, so its first and last sure bins bound the extremes at any depth the contact pass may
    move the pads to (:func:`pick_bins`)."""
    d_lo = geo.depth_range[0]
    groups = occ.finger.shape[0]
    half = geo.finger_bands[0][0]  # inner face of the left finger, clearance included
    centre32, depth32 = chosen.centre.astype(np.float32), chosen.depth.astype(np.float32)
    edges = ChosenHands(chosen.rows, occ.bins.of(chosen.centre - half), occ.bins.of(chosen.centre + half),
                        depth32)
    tail = int(np.ceil(cfg.contact_tol / BIN)) + 1  # bins the first contacts span beyond the extreme's
    pick, counted = pick_bins(occ.finger, edges, PickRule(d_lo, np.float32(geo.tip_z), geo.tip_z,
                                                          cfg.min_points, tail))
    row_of_group = np.full(groups, -1, dtype=np.int64)
    row_of_group[chosen.rows] = np.arange(len(chosen.rows))
    pads = PadRule(row_of_group, pick, centre32, depth32, *f32(half, geo.tip_z, geo.palm_z - d_lo))
    if isinstance(points, Slabs):
        row, y, z, pt = slab_pad_points(points, crop, pads, occ.bins.grid())
    else:
        row, y, z, pt = hand_pad_points(points, crop, pads, occ.bins.grid())
    return ContactPoints(row, y, z, pt, chosen.depth), counted


def search_outer(points: Hands | Slabs, axes: F64, normals: F32, geo: ModeGeometry, cfg: SamplerConfig) -> Found:
    """Outer grasps of groups (inner ones: :func:`~pbss_engine.sampling.inner.search_inner`).

    axes: (groups, 3, 3) each hand's rows X, Y, Z in the object frame; points: the groups' hands
    (pass 2) or pass 1's slabs, rotated on the fly; normals: (n, 3) float32 the cloud's."""
    d_lo = geo.depth_range[0]
    crop = Crop(*f32(geo.half_x, geo.palm_half[0], *z_floors(geo)))
    occ = _occupancy(points, geo, crop, _Bins.covering(geo))
    chosen = _middle_placement(occ, geo)
    picked, counted = _pad_points(points, occ, chosen, geo=geo, crop=crop, cfg=cfg)
    rule = ContactRule(geo.tip_z, geo.palm_z, cfg.min_points, cfg.contact_tol,
                       float(np.cos(np.deg2rad(cfg.antipodal_deg))), float(np.cos(np.deg2rad(cfg.contact_cone_deg))))
    pads = _PadSide(picked, np.ascontiguousarray(axes[chosen.rows, 1]), normals, counted, rule)
    # move the pads along Z onto the first contacts, within the free range
    depth = chosen.depth
    _, _, good, _, contact_z = pads.contacts(depth)
    depth = np.clip(depth - np.where(good, contact_z, 0.0), d_lo, depth)
    lo, hi, good, axis, _ = pads.contacts(depth)
    lo, hi = lo[good], hi[good]
    rows, c0, depth, axis = chosen.rows[good], chosen.centre[good], depth[good], axis[good]
    width = hi - lo
    shift = (lo + hi) / 2.0
    centre = c0 + shift
    # keep the centred hand where it is still free at the same depth, else GPD's placement
    still = occ.free_depth(geo, centre, rows) > depth
    centre = np.where(still, centre, c0)
    off = np.where(still, 0.0, np.abs(shift))
    valid = width <= geo.max_width
    return Found(
        group=rows[valid],
        axis=axis[valid] / np.maximum(np.linalg.norm(axis[valid], axis=1, keepdims=True), 1e-12),
        centre=centre[valid],
        depth=depth[valid],
        width=width[valid],
        off_centre=off[valid],
        gpd_off_centre=np.abs(shift)[valid],
        shift_x=np.zeros(int(valid.sum())),
    )
