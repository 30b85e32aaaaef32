"""The hand as the search sees it: per grasp mode, its geometry in g_ref (:class:`ModeGeometry`), the
orientations tried per sample (:func:`rotations`), the hand transforms of groups (:class:`Hands`),
the lateral bins of the collision maxima (:class:`BinGrid`) and the crop of what a hand can touch.

g_ref: X the hand axis (the fingers' width), Y the closing axis, Z from the fingertips to the palm.
A *group* is one (sample point, orientation) pair; its hand frame is g_ref with the origin at the
sample point (shifted by the grasp's depth and centre once found). Lengths in metres.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from pbss_engine.gripper.registry import HandGeometry
from pbss_engine.sampling.config import F32, F64, GraspMode, SamplerConfig

BIN = 0.001  # lateral bin width [m] of the collision maxima (adds ≤ 1 mm of clearance)


@dataclass(frozen=True)
class ModeGeometry:
    """One grasp mode as the search sees it, in g_ref (lengths [m])."""

    mode: GraspMode
    tip_z: float  # lowest fingertip z
    palm_z: float
    finger_bands: tuple[tuple[float, float], ...]  # occupied Y intervals relative to the hand centre
    placements: F64  # lateral hand centres relative to the sample point
    depth_range: tuple[float, float]  # origin depth below the sample: (min, preferred max)
    half_x: float  # finger half extent along X
    palm_half: tuple[float, float]
    pad_band: tuple[float, float]  # pad z extent (inner grasps: where the walls are measured)
    max_width: float
    clearance: float  # included in finger_bands, half_x and palm_half


def mode_geometry(mode: GraspMode, hand: HandGeometry, cfg: SamplerConfig) -> ModeGeometry:
    """The hand of `mode`: outer, fingers open; inner, fingers closed, pads level with the sample."""
    w, fw, clr = hand.max_opening, hand.finger_width, cfg.clearance
    p = cfg.num_finger_placements
    if mode == "outer":
        bands = ((w / 2.0, w / 2.0 + fw), (-w / 2.0 - fw, -w / 2.0))
        placements = np.linspace(-w / 2.0, w / 2.0, p)
        depth = (cfg.init_bite + hand.tip_z_open, hand.palm_z)
        tip = hand.tip_z_open
    else:
        f_in = hand.min_opening / 2.0 + fw
        bands = ((-f_in, f_in),)  # type: ignore[assignment]
        placements = np.linspace(f_in + clr + BIN, max(w - f_in, f_in + clr + BIN), p)
        depth = (0.0, 0.0)  # pads level with the sample point
        tip = hand.tip_z_closed
    return ModeGeometry(
        mode=mode,
        tip_z=tip,
        palm_z=hand.palm_z,
        finger_bands=tuple((lo - clr, hi + clr) for lo, hi in bands),
        placements=placements,
        depth_range=depth,
        half_x=hand.hand_height / 2.0 + clr,
        palm_half=(hand.palm_half_extent[0] + clr, hand.palm_half_extent[1] + clr),
        pad_band=hand.pad_z,
        max_width=w,
        clearance=clr,
    )


def rotations(mode: GraspMode, k: int) -> F64:
    """(k, 3, 3): rows give the hand's (x, y, z) in the sample's (curvature, tangent, normal) basis.
    Outer: k turns about the curvature axis over [−90°, 90°); inner: the closing axis is the normal
    and the hand turns about it over [−180°, 180°)."""
    if mode == "outer":
        th = np.linspace(-np.pi / 2.0, np.pi / 2.0, k + 1)[:k] if k > 1 else np.zeros(1)
        c, s = np.cos(th), np.sin(th)
        o, z = np.ones_like(th), np.zeros_like(th)
        return np.stack([np.stack([o, z, z], -1), np.stack([z, c, s], -1), np.stack([z, -s, c], -1)], 1)
    th = np.linspace(-np.pi, np.pi, k + 1)[:k]
    c, s = np.cos(th), np.sin(th)
    z = np.zeros_like(th)
    return np.stack([np.stack([-s, c, z], -1), np.stack([z, z, z + 1.0], -1), np.stack([c, s, z], -1)], 1)


def align_y(rot: F64, axis: F64) -> F64:
    """Rotations (n, 3, 3) (rows x, y, z) turned the least so that y becomes `axis` (n, 3, unit)."""
    y = axis
    z = rot[:, 2] - np.einsum("ni,ni->n", rot[:, 2], y)[:, None] * y
    z /= np.linalg.norm(z, axis=1, keepdims=True)
    return np.stack([np.cross(y, z), y, z], axis=1)


class Hands(NamedTuple):
    """Groups as hand transforms, for the kernels that transform each point on the fly
    (:func:`~pbss_engine.sampling.jit.hand_coordinate`)."""

    w: F32  # (groups, 3, 4) rows x, y, z of [R | −R·origin]: object frame → hand frame [m]
    q: F32  # (4, n) the cloud in homogeneous coordinates, object frame [m]


def hands(cloud: F32, origin: F64, axes: F64) -> Hands:
    """Group g is the hand with axes[g] (rows X, Y, Z in the object frame) at origin[g] [m];
    cloud: (4, n) homogeneous points."""
    w = np.concatenate([axes, -np.einsum("gij,gj->gi", axes, origin)[..., None]], axis=2).astype(np.float32)
    return Hands(w, np.ascontiguousarray(cloud))


class BinGrid(NamedTuple):
    """Lateral bins along the hand's Y: bin b = ⌊(y − y0)·inv_bin⌋ clamped to [0, n_bins − 1],
    computed in float32 (:func:`~pbss_engine.sampling.jit.lateral_bin`)."""

    y0: np.float32  # [m]
    inv_bin: np.float32  # [1/m]
    n_bins: int


class Crop(NamedTuple):
    """What a hand can touch, hand frame (origin at the sample) [m], float32: finger-slab points
    (|x| ≤ half_x, z ≥ z_fin) and palm-only points (half_x < |x| ≤ palm_half_x, z ≥ z_palm)."""

    half_x: np.float32
    palm_half_x: np.float32
    z_fin: np.float32
    z_palm: np.float32


def z_floors(geo: ModeGeometry) -> tuple[float, float]:
    """Lowest hand-frame z (origin at the sample) at which a point can still matter: to the fingers
    (below the deepest fingertips nothing collides or is grasped) and to the palm."""
    d_hi = geo.depth_range[1]
    return geo.tip_z - d_hi - 2.0 * BIN, geo.palm_z - d_hi - 2.0 * BIN
