"""Similarity of a run's grasps to reference grasps (the paper's Eq. 6), and analytic references.

Grasps are compared as gripper poses in the object frame (``gripper_in_object``: the g_ref origin,
i.e. the pad midpoint, and the hand's orientation)::

    S = w_t · max(0, 1 − td / max_dist) + w_r · (1 − rd)

``td`` [m] is the distance between the two g_ref origins. ``rd`` ∈ [0, 1] is the rotation
distance: by default the geodesic angle between the orientations over π (``"angle"``: 0 same
orientation, 1 a half turn apart); ``"dot"`` gives ``1 − |q·q'|`` instead. Both treat q and −q as
the same rotation. A parallel jaw turned by π about its approach axis (g_ref Z) is the same grasp,
so with ``symmetric`` rd is the smaller of the distances to q' and to q'·Rz(π).

Analytic reference sets enumerate the canonical grasps of a box, a cylinder and a ring (centred at
the origin, axis along z, as ``trimesh.creation`` builds them) for a hand: pads centred on the
object between them (no off-centring), fully on the object, and as deep as the palm allows.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
import trimesh
from numpy.typing import ArrayLike

from pbss_engine import __version__
from pbss_engine.errors import InputError
from pbss_engine.gripper.registry import HandGeometry
from pbss_engine.io.grasps import Grasp, GraspKind, GraspSet
from pbss_engine.sampling import GraspMode
from pbss_engine.transforms import FloatArray, Pose, mat_to_quat, quat_mul

RotationDistance = Literal["angle", "dot"]
ShapeKind = Literal["box", "cylinder", "ring"]
SHAPE_KINDS: tuple[ShapeKind, ...] = ("box", "cylinder", "ring")
SHAPE_FORMS = {"box": "box:WxDxH", "cylinder": "cylinder:RxH", "ring": "ring:RinxRoutxH"}
Z_HALF_TURN = np.array([0.0, 0.0, 0.0, 1.0])  # wxyz: π about z


@dataclass(frozen=True)
class SimilarityConfig:
    """Eq. 6's weights and range. Lengths in metres."""

    max_dist: float = 0.08
    w_t: float = 0.7
    w_r: float = 0.3
    rotation_distance: RotationDistance = "angle"
    symmetric: bool = True  # a half turn about the approach axis is the same grasp
    same_mode: bool = True  # an outer grasp only matches outer grasps, an inner one inner grasps

    def __post_init__(self) -> None:
        if not self.max_dist > 0:
            raise InputError(f"similarity max_dist must be positive, got {self.max_dist}")
        if self.w_t < 0 or self.w_r < 0 or abs(self.w_t + self.w_r - 1.0) > 1e-9:
            raise InputError(f"similarity weights must be ≥ 0 and sum to 1, got {self.w_t} + {self.w_r}")


def rotation_distance(qa: ArrayLike, qb: ArrayLike, *, kind: RotationDistance = "angle") -> FloatArray:
    """rd ∈ [0, 1] between wxyz quaternions (..., 4), broadcasting; q and −q are the same."""
    a = np.asarray(qa, float)
    b = np.asarray(qb, float)
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    dot = np.clip(np.abs(np.sum(a * b, axis=-1)), 0.0, 1.0)
    if kind == "dot":
        return np.asarray(1.0 - dot)
    return np.asarray(2.0 * np.arccos(dot) / np.pi)


def grasp_rotation_distance(qa: ArrayLike, qb: ArrayLike, cfg: SimilarityConfig) -> FloatArray:
    """rd between gripper orientations, with the jaw's half-turn symmetry when ``cfg.symmetric``."""
    rd = rotation_distance(qa, qb, kind=cfg.rotation_distance)
    if cfg.symmetric:
        flipped = quat_mul(np.asarray(qb, float), Z_HALF_TURN)
        rd = np.minimum(rd, rotation_distance(qa, flipped, kind=cfg.rotation_distance))
    return rd


def similarity(pa: ArrayLike, qa: ArrayLike, pb: ArrayLike, qb: ArrayLike, cfg: SimilarityConfig | None = None) -> FloatArray:
    """Eq. 6 between gripper poses in the object frame, broadcasting.

    pa, pb: (..., 3) g_ref origins [m]; qa, qb: (..., 4) orientations, wxyz. Returns (...) in [0, 1].
    """
    cfg = cfg or SimilarityConfig()
    td = np.linalg.norm(np.asarray(pa, float) - np.asarray(pb, float), axis=-1)
    st = np.clip(1.0 - td / cfg.max_dist, 0.0, 1.0)
    return np.asarray(cfg.w_t * st + cfg.w_r * (1.0 - grasp_rotation_distance(qa, qb, cfg)))


def grasp_similarity(a: Pose, b: Pose, cfg: SimilarityConfig | None = None) -> float:
    """Eq. 6 between two gripper poses in the object frame (``gripper_in_object``)."""
    return float(similarity(a.pos, a.quat, b.pos, b.quat, cfg))


@dataclass(frozen=True)
class SimilarityResult:
    """Per reference grasp, the most similar grasp of the run.

    best: (m,) similarity of each reference's best match (0 where the run has none of its mode);
    match: (m,) index of that grasp in the run's list, −1 where none.
    """

    reference_ids: tuple[str, ...]
    best: np.ndarray
    match: np.ndarray

    @property
    def mean(self) -> float:
        return float(self.best.mean()) if self.best.size else float("nan")


def match_references(
    references: Sequence[Grasp], grasps: Sequence[Grasp], cfg: SimilarityConfig | None = None
) -> SimilarityResult:
    """For each reference grasp, the most similar of ``grasps`` (both compared as gripper_in_object)."""
    cfg = cfg or SimilarityConfig()
    m = len(references)
    best = np.zeros(m)
    match = np.full(m, -1, int)
    if m and grasps:
        rp, rq = _poses(references)
        gp, gq = _poses(grasps)
        s = similarity(rp[:, None], rq[:, None], gp[None], gq[None], cfg)
        if cfg.same_mode:
            same = np.array([[r.mode == g.mode for g in grasps] for r in references])
            s = np.where(same, s, -1.0)
        match = np.argmax(s, axis=1)
        best = s[np.arange(m), match]
        match = np.where(best >= 0.0, match, -1)
        best = np.maximum(best, 0.0)
    return SimilarityResult(tuple(r.id for r in references), best, match)


def _poses(grasps: Sequence[Grasp]) -> tuple[FloatArray, FloatArray]:
    poses = [g.gripper_in_object for g in grasps]
    return np.array([p.pos for p in poses]), np.array([p.quat for p in poses])


# ---------------------------------------------------------------------------------------------
# Analytic shapes and their reference grasps


@dataclass(frozen=True)
class Shape:
    """A simple solid centred at the origin, axis along z. dims [m]: box (W, D, H) along x, y, z;
    cylinder (R, H); ring (R_in, R_out, H)."""

    kind: ShapeKind
    dims: tuple[float, ...]

    def __post_init__(self) -> None:
        n = {"box": 3, "cylinder": 2, "ring": 3}[self.kind]
        if len(self.dims) != n or not all(d > 0 for d in self.dims):
            raise InputError(f"a {self.kind} needs {n} positive dimensions in metres ({SHAPE_FORMS[self.kind]}), got {self.dims}")
        if self.kind == "ring" and not self.dims[0] < self.dims[1]:
            raise InputError(f"a ring needs R_in < R_out, got {self.dims[0]} ≥ {self.dims[1]}")

    @property
    def label(self) -> str:
        return f"{self.kind}:" + "x".join(f"{d:g}" for d in self.dims)


def parse_shape(text: str) -> Shape:
    """``box:WxDxH``, ``cylinder:RxH`` or ``ring:RinxRoutxH`` (metres) → Shape."""
    kind, _, rest = text.partition(":")
    if kind not in SHAPE_KINDS or not rest:
        raise InputError(
            f"analytic shape '{text}' is not understood: write one of {', '.join(SHAPE_FORMS.values())} in metres, "
            "e.g. box:0.04x0.04x0.04"
        )
    try:
        dims = tuple(float(v) for v in rest.lower().split("x"))
    except ValueError:
        raise InputError(f"analytic shape '{text}': dimensions must be numbers in metres ({SHAPE_FORMS[kind]})") from None
    return Shape(kind, dims)  # type: ignore[arg-type]


def shape_mesh(shape: Shape, *, sections: int = 64) -> trimesh.Trimesh:
    """The shape as a watertight mesh in metres, in the frame its reference grasps use."""
    d = shape.dims
    if shape.kind == "box":
        return trimesh.creation.box(extents=d)
    if shape.kind == "cylinder":
        return trimesh.creation.cylinder(radius=d[0], height=d[1], sections=sections)
    return trimesh.creation.annulus(r_min=d[0], r_max=d[1], height=d[2], sections=sections)


def _centre_depth(s_min: float, s_max: float, hand: HandGeometry, clearance: float) -> float:
    """Coordinate of the g_ref origin along an approach axis s on which the object spans
    [s_min, s_max] and the hand comes from +s (its +Z along +s): as deep as the palm allows while
    the pads stay on the object; pads centred on it when it is thinner than they are."""
    z0, z1 = hand.pad_z
    lo, hi = s_min - z0, s_max - z1
    if lo > hi:
        return 0.5 * (s_min + s_max) - 0.5 * (z0 + z1)
    return float(np.clip(s_max - (hand.palm_z - clearance), lo, hi))


def _frame(centre: FloatArray, approach: FloatArray, closing: FloatArray) -> Pose:
    """gripper_in_object from the grasp centre, the approach direction into the object (−Z of
    g_ref) and the closing axis (Y of g_ref)."""
    z = -approach / np.linalg.norm(approach)
    y = closing - z * (closing @ z)
    y /= np.linalg.norm(y)
    rot = np.stack([np.cross(y, z), y, z], axis=1)
    return Pose.from_arrays(centre, mat_to_quat(rot))


def _spread(half: float, margin: float, n: int) -> FloatArray:
    """n positions in [−(half − margin), half − margin], or just 0 when there is no room."""
    room = half - margin
    if room <= 1e-6 or n <= 1:
        return np.zeros(1)
    return np.linspace(-room, room, n)


def analytic_grasps(
    shape: Shape,
    hand: HandGeometry,
    *,
    positions: int = 3,
    angles: int = 12,
    clearance: float = 0.001,
    pad_half_width: float | None = None,
) -> list[Grasp]:
    """The canonical grasps of ``shape`` for ``hand``, as Grasps (kind ``reference``).

    Box: fingers on each pair of opposite faces that fits the opening, approaching along each of
    the other two axes from both sides, at ``positions`` places along the third axis. Cylinder:
    across the diameter from the side at ``angles`` approach angles and ``positions`` heights, and
    from both ends; across the flat ends when the height fits. Ring: outer grasps across the wall
    from both ends at ``angles`` places around it, grasps around the whole ring when it fits, and
    inner grasps (closed fingers opening inside the hole) when the hole takes the closed fingers.
    pad_half_width [m]: the pads' half size along g_ref X (default: half the finger width; pass
    ``eval_centring.pad_box(gripper).half_x`` for the measured pads).
    """
    hx = pad_half_width if pad_half_width is not None else 0.5 * hand.hand_height
    fits = hand.max_opening - 2.0 * clearance
    ex, ey, ez = np.eye(3)
    poses: list[tuple[GraspMode, Pose, float]] = []

    def across(width: float) -> bool:
        return hand.min_opening < width <= fits

    def ring_dirs(n: int, full: bool) -> list[FloatArray]:
        span = 2.0 * np.pi if full else np.pi
        return [np.array([np.cos(a), np.sin(a), 0.0]) for a in np.arange(max(1, n)) * span / max(1, n)]

    d = shape.dims
    if shape.kind == "box":
        axes = (ex, ey, ez)
        for a in range(3):
            if not across(d[a]):
                continue
            for b in range(3):
                if b == a:
                    continue
                c = 3 - a - b
                for sign in (1.0, -1.0):
                    s = _centre_depth(-d[b] / 2, d[b] / 2, hand, clearance)
                    for t in _spread(d[c] / 2, hx, positions):
                        centre = sign * s * axes[b] + t * axes[c]
                        poses.append(("outer", _frame(centre, -sign * axes[b], axes[a]), d[a]))
    elif shape.kind == "cylinder":
        r, h = d
        if across(2 * r):
            s = _centre_depth(-r, r, hand, clearance)
            for u in ring_dirs(angles, True):
                for t in _spread(h / 2, hx, positions):
                    poses.append(("outer", _frame(s * u + t * ez, -u, np.cross(ez, u)), 2 * r))
            s = _centre_depth(-h / 2, h / 2, hand, clearance)
            for sign in (1.0, -1.0):
                for u in ring_dirs(angles // 2, False):
                    poses.append(("outer", _frame(sign * s * ez, -sign * ez, u), 2 * r))
        if across(h):
            s = _centre_depth(-r, r, hand, clearance)
            for u in ring_dirs(angles, True):
                poses.append(("outer", _frame(s * u, -u, ez), h))
    else:
        r_in, r_out, h = d
        s = _centre_depth(-h / 2, h / 2, hand, clearance)
        if across(r_out - r_in):
            # the curved inner wall is nearest to its pad at the pad's ends (±hx tangentially)
            mid = 0.5 * (r_out + np.sqrt(max(r_in**2 - hx**2, 0.0)))
            for u in ring_dirs(angles, True):
                for sign in (1.0, -1.0):
                    poses.append(("outer", _frame(mid * u + sign * s * ez, -sign * ez, u), r_out - r_in))
        if across(2 * r_out):
            side = _centre_depth(-r_out, r_out, hand, clearance)
            for u in ring_dirs(angles, True):
                for t in _spread(h / 2, hx, positions):
                    poses.append(("outer", _frame(side * u + t * ez, -u, np.cross(ez, u)), 2 * r_out))
            for sign in (1.0, -1.0):
                for u in ring_dirs(angles // 2, False):
                    poses.append(("outer", _frame(sign * s * ez, -sign * ez, u), 2 * r_out))
        closed = hand.min_opening + 2.0 * hand.finger_width + 2.0 * clearance
        if closed < 2 * r_in <= hand.max_opening + 2.0 * hand.finger_width:
            for sign in (1.0, -1.0):
                for u in ring_dirs(angles // 2, False):
                    poses.append(("inner", _frame(sign * s * ez, -sign * ez, u), 2 * r_in))
    out = []
    for i, (mode, gio, width) in enumerate(poses):
        out.append(Grasp(f"ref{i:04d}", GraspKind.REFERENCE, mode, 1.0, float(width), gio.inverse()))
    return out


def reference_set(shape: Shape, hand: HandGeometry, *, gripper: str, pad_half_width: float | None = None) -> GraspSet:
    """The analytic references of ``shape`` as a GraspSet, ready for ``write_grasps_xml``."""
    grasps = analytic_grasps(shape, hand, pad_half_width=pad_half_width)
    return GraspSet(object=shape.label, scale=1.0, gripper=gripper, generator=f"pbss {__version__} analytic", grasps=grasps)
