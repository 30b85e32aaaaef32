"""Off-centring (the paper's Section 5.3): how unevenly the two pads reach the object as they close.

For a grasp, the *closing box* is the region the pads sweep, in g_ref: x within the pads' half
width, z within the pads' height (``HandGeometry.pad_z``), y between the fully open pads' inner
faces (|y| ≤ max_opening / 2). The object's surface is sampled densely (seeded) and the samples
inside the box are taken in g_ref.

Outer grasp: the left pad (+Y) starts at y = +o/2 and travels −Y until it touches the object
point with the largest y, y_L; the right pad travels d_R = o/2 + y_R to the smallest, y_R. So

    off-centring = |d_L − d_R| = |(o/2 − y_L) − (o/2 + y_R)| = |y_L + y_R|,

twice the offset of the object's extent between the pads from the pad midpoint. It does not depend
on the opening: an object centred between the pads scores 0, one shifted by 5 mm along Y 10 mm.
Inner grasp: the fingers open outwards inside a hole; y_L is the smallest y > 0 and y_R the largest
y < 0 of the points in the box (|y| up to o/2 plus the finger width), with the same formula.
A grasp with no object point in its box (inner: on one side of it) has no off-centring (NaN).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from pbss_engine.export import Grasp
from pbss_engine.gripper import (
    CTRL_CLOSED,
    CTRL_OPEN,
    Gripper,
    HandGeometry,
    _finger_groups,
    _pad_geoms,
    _settle,
)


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
    model = gripper.spec().compile()
    d_open, d_closed = _settle(model, CTRL_OPEN), _settle(model, CTRL_CLOSED)
    left, right, _ = _finger_groups(model, d_open, d_closed)
    pads = _pad_geoms(model, d_closed, left) + _pad_geoms(model, d_closed, right)
    half_x = 0.0
    for g in pads:
        c, h = model.geom_aabb[g, :3], model.geom_aabb[g, 3:]
        signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
        corners = (c + signs * h) @ d_closed.geom_xmat[g].reshape(3, 3).T + d_closed.geom_xpos[g]
        half_x = max(half_x, float(np.abs(corners[:, 0]).max()))
    return PadBox(half_x, *gripper.geometry.pad_z)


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


def surface_points(mesh: trimesh.Trimesh, *, spacing: float = 0.0004, seed: int = 0,
                   max_points: int = 400_000) -> np.ndarray:
    """(n, 3) seeded area-weighted surface samples, about one per ``spacing``² [m], plus the vertices."""
    n = int(np.clip(mesh.area / spacing**2, 20_000, max_points))
    pts, _ = trimesh.sample.sample_surface(mesh, n, seed=seed)
    return np.concatenate([np.asarray(pts, float), np.asarray(mesh.vertices, float)])


def off_centring(
    points: np.ndarray,
    grasps: Sequence[Grasp],
    hand: HandGeometry,
    *,
    pads: PadBox | None = None,
) -> CentringResult:
    """Off-centring of each grasp on an object given by surface points (n, 3) [m], object frame."""
    pads = pads or PadBox.of(hand)
    tree = cKDTree(points)
    o2 = 0.5 * hand.max_opening
    n = len(grasps)
    dl, dr = np.full(n, np.nan), np.full(n, np.nan)
    for i, g in enumerate(grasps):
        inner = g.mode == "inner"
        y_max = o2 + (hand.finger_width if inner else 0.0)
        zc = 0.5 * (pads.z0 + pads.z1)
        reach = float(np.sqrt(pads.half_x**2 + y_max**2 + (0.5 * (pads.z1 - pads.z0)) ** 2))
        gio = g.gripper_in_object
        centre = gio.apply(np.array([0.0, 0.0, zc]))
        near = tree.query_ball_point(centre, reach)
        if not near:
            continue
        p = g.object_in_gripper.apply(points[near])
        inside = (np.abs(p[:, 0]) <= pads.half_x) & (p[:, 2] >= pads.z0) & (p[:, 2] <= pads.z1) & (np.abs(p[:, 1]) <= y_max)
        y = p[inside, 1]
        if inner:
            left, right = y[y > 0.0], y[y < 0.0]
            if left.size and right.size:
                dl[i], dr[i] = float(left.min()), float(-right.max())  # distance from the pad midpoint
        elif y.size:
            dl[i], dr[i] = o2 - float(y.max()), o2 + float(y.min())
    return CentringResult(tuple(g.id for g in grasps), dl, dr, np.abs(dl - dr))
