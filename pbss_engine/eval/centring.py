"""Off-centring (the paper's Section 5.3): how unevenly the two pads reach the object as they close.

For a grasp, the *closing box* is the region the pads sweep, in g_ref: x within the pads' half
width, z within the pads' height (``HandGeometry.pad_z``), y between the fully open pads' inner
faces (|y| ≤ max_opening / 2). The object's mesh is taken into g_ref and the extremes of y over
its triangles clipped to the box are found exactly (no sampling).

Outer grasp: the left pad (+Y) starts at y = +o/2 and travels −Y until it touches the object
point with the largest y, y_L; the right pad travels d_R = o/2 + y_R to the smallest, y_R. So

    off-centring = |d_L − d_R| = |(o/2 − y_L) − (o/2 + y_R)| = |y_L + y_R|,

twice the offset of the object's extent between the pads from the pad midpoint. It does not depend
on the opening: an object centred between the pads scores 0, one shifted by 5 mm along Y 10 mm.
Inner grasp: the fingers open outwards inside a hole; y_L is the smallest y > 0 and y_R the largest
y < 0 of the points in the box (|y| up to o/2 plus the finger width), with the same formula.
A grasp with no part of the object in its box (inner: on one side of it) has no off-centring (NaN).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import trimesh

from pbss_engine.gripper.registry import Gripper, HandGeometry
from pbss_engine.io.grasps import Grasp


@dataclass(frozen=True)
class PadBox:
    """The pads' extent in g_ref [m]: |x| ≤ half_x, z in [z0, z1]."""

    half_x: float
    z0: float
    z1: float

    @staticmethod
    def of(hand: HandGeometry, half_x: float | None = None) -> PadBox:
        return PadBox(half_x if half_x is not None else 0.5 * hand.hand_height, *hand.pad_z)


def pad_box(gripper: Gripper) -> PadBox:
    """The pad box measured from the gripper model's pad geoms (fingers closed)."""
    return PadBox(gripper.geometry.pad_half_width, *gripper.geometry.pad_z)


@dataclass(frozen=True)
class CentringResult:
    """Per grasp [m]: d_left, d_right (outer: each pad's travel from fully open to the object;
    inner: each wall's distance from the pad midpoint) and off-centring |d_left − d_right|."""

    grasp_ids: tuple[str, ...]
    d_left: np.ndarray
    d_right: np.ndarray
    off_centring: np.ndarray

    @property
    def off_centring_mm(self) -> np.ndarray:
        return np.asarray(self.off_centring * 1000.0)


def _box_edges(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The 12 edges of an axis-aligned box: origins (12, 3) and edge vectors (12, 3)."""
    origins, dirs = [], []
    for a in range(3):
        b, c = (a + 1) % 3, (a + 2) % 3
        for vb in (lo[b], hi[b]):
            for vc in (lo[c], hi[c]):
                o = np.empty(3)
                o[a], o[b], o[c] = lo[a], vb, vc
                d = np.zeros(3)
                d[a] = hi[a] - lo[a]
                origins.append(o)
                dirs.append(d)
    return np.array(origins), np.array(dirs)


def extreme_y(tri: np.ndarray, lo: np.ndarray, hi: np.ndarray, *, eps: float = 1e-9) -> tuple[float, float]:
    """(min y, max y) over the parts of triangles (k, 3, 3) inside the box [lo, hi]; NaN if none.

    Exact: y is linear, so its extremes over a triangle clipped by the box lie at a vertex of the
    clipped polygon, which is a triangle vertex inside the box, a triangle edge crossing a box face,
    or a box edge crossing the triangle.
    """
    cands = [tri.reshape(-1, 3)]
    p0 = tri
    d = np.roll(tri, -1, axis=1) - tri
    with np.errstate(divide="ignore", invalid="ignore"):
        for axis in range(3):
            for c in (lo[axis], hi[axis]):
                t = (c - p0[..., axis]) / d[..., axis]
                ok = np.isfinite(t) & (t >= 0.0) & (t <= 1.0)
                pts = p0[ok] + t[ok][:, None] * d[ok]
                pts[:, axis] = c
                cands.append(pts)
        o, e = _box_edges(lo, hi)
        v0, e1, e2 = tri[:, 0], tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
        pv = np.cross(e[:, None], e2[None])  # (12, k, 3)
        det = np.sum(e1[None] * pv, axis=-1)
        inv = 1.0 / det
        tv = o[:, None] - v0[None]
        u = np.sum(tv * pv, axis=-1) * inv
        qv = np.cross(tv, e1[None])
        v = np.sum(e[:, None] * qv, axis=-1) * inv
        t = np.sum(e2[None] * qv, axis=-1) * inv
        ok = (np.abs(det) > 1e-18) & (u >= -eps) & (v >= -eps) & (u + v <= 1 + eps) & (t >= 0.0) & (t <= 1.0)
        cands.append((o[:, None] + t[..., None] * e[:, None])[ok])
    pts = np.concatenate(cands)
    inside = np.all((pts >= lo - eps) & (pts <= hi + eps), axis=1)
    y = pts[inside, 1]
    if not y.size:
        return float("nan"), float("nan")
    return float(y.min()), float(y.max())


def off_centring(
    mesh: trimesh.Trimesh,
    grasps: Sequence[Grasp],
    hand: HandGeometry,
    *,
    pads: PadBox | None = None,
) -> CentringResult:
    """Off-centring of each grasp on the object's mesh [m], object frame (exact on the triangles)."""
    pads = pads or PadBox.of(hand)
    verts = np.asarray(mesh.vertices, float)
    faces = np.asarray(mesh.faces, int)
    edge = float(np.linalg.norm(verts[faces] - verts[np.roll(faces, 1, axis=1)], axis=-1).max()) if len(faces) else 0.0
    o2 = 0.5 * hand.max_opening
    n = len(grasps)
    dl, dr = np.full(n, np.nan), np.full(n, np.nan)
    for i, g in enumerate(grasps):
        inner = g.mode == "inner"
        y_max = o2 + (hand.finger_width if inner else 0.0)
        lo = np.array([-pads.half_x, -y_max, pads.z0])
        hi = np.array([pads.half_x, y_max, pads.z1])
        tf = g.object_in_gripper.as_matrix()
        vg = verts @ tf[:3, :3].T + tf[:3, 3]  # in g_ref
        close = np.all((vg >= lo - edge) & (vg <= hi + edge), axis=1)  # a face within reach has such a vertex
        tri = vg[faces[close[faces].any(axis=1)]]
        tri = tri[np.all((tri.max(axis=1) >= lo) & (tri.min(axis=1) <= hi), axis=1)]
        if not len(tri):
            continue
        if inner:
            y_l = extreme_y(tri, np.array([lo[0], 0.0, lo[2]]), hi)[0]
            y_r = extreme_y(tri, lo, np.array([hi[0], 0.0, hi[2]]))[1]
            dl[i], dr[i] = y_l, -y_r  # each wall's distance from the pad midpoint
        else:
            y_r, y_l = extreme_y(tri, lo, hi)
            dl[i], dr[i] = o2 - y_l, o2 + y_r
    return CentringResult(tuple(g.id for g in grasps), dl, dr, np.abs(dl - dr))
