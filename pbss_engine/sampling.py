"""GPD-style grasp candidates, numpy and numba kernels: mesh + hand geometry → list of :class:`Candidate`.

The first pipeline stage. It ports the candidate search of GPD (atenpas/gpd) and adds inner grasps,
centring and de-duplication:

1. Sample the mesh surface (area-weighted) into points with outward normals; voxelise them.
2. At each sample point, a local frame from the normals within ``nn_radius``: M = Σ n nᵀ; the
   eigenvector of the largest eigenvalue is the surface normal, of the smallest the curvature axis.
3. Every (sample, orientation) pair is a *group*. Its neighbourhood is expressed in the hand frame
   (g_ref axes: X hand axis, Y closing axis, Z from the fingertips to the palm). The points are
   binned along Y; per (group, bin) the highest point is all the collision test needs, because each
   finger is a column from its tip up to the palm and the palm a slab above the palm face. From these
   maxima the deepest collision-free insertion of every lateral placement follows at once.
4. Outer grasps (fingers open): the middle free placement, pushed as deep as it stays free (GPD),
   then shifted along Y so both pads are equidistant from the points between them (centred).
   Inner grasps (fingers closed, inserted into an opening, pads level with the sample): the
   closing axis is the wall's normal; the hand slides along X onto the widest chord (through a
   hole's axis) and is tested exactly, point by point, against the fingers' outline grown by a
   rounded clearance (a hole only a little wider than the closed fingers' diagonal leaves no room
   for 1 mm bins). Viable when the closed fingers and the palm are free, both walls at pad height
   lie within the opening stroke, and the walls' contact regions over the pad footprint face the
   pads (:func:`_search_inner`).

The per-point loops are single-threaded numba kernels (``_k_*``, compiled on first use and cached
in __pycache__): the groups' points are transformed on the fly and reduced into per-(group, bin)
maxima, the points near the extremes picked in a second pass, the contact tests run over those.
No (groups, points) arrays are built. The kernels keep numpy's float32 arithmetic (thresholds
rounded to float32, as numpy compares a float32 array with a Python float), its point order in
every sum, and the fused multiply-adds of OpenBLAS's sgemm for the hand transforms, so the
candidates are the numpy implementation's bit for bit (checked on EGAD and the test shapes).

Frames: the hand pose in the object is ``gripper_in_object`` (g_ref → object); the physics stage
uses its inverse, ``object_in_gripper``. Quaternions are wxyz.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import os
from collections.abc import Callable
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any, Literal, TypeVar, cast, get_args

import numba
import numba.extending
import numpy as np
import trimesh
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from pbss_engine.errors import ConfigError, InputError
from pbss_engine.fileio import atomic_write_bytes
from pbss_engine.gripper import HandGeometry
from pbss_engine.progress import Reporter, Task, task
from pbss_engine.transforms import Pose, mat_to_quat

GraspMode = Literal["outer", "inner"]
ModeRequest = Literal["outer", "inner", "both"]
GRASP_MODES: tuple[GraspMode, ...] = get_args(GraspMode)
MODE_REQUESTS: tuple[ModeRequest, ...] = get_args(ModeRequest)

F32 = NDArray[np.float32]
F64 = NDArray[np.float64]
I64 = NDArray[np.int64]

_BIN = 0.001  # lateral bin width [m] of the collision maxima (adds ≤ 1 mm of clearance)
_CHUNK_PAIRS = 1_500_000  # (sample, point) pairs per chunk of pass 1: bounds memory, not speed


@dataclass(frozen=True)
class SamplerConfig:
    """Options of the candidate sampler; GPD's defaults where GPD has the option. Lengths in metres."""

    num_samples: int = 500  # sample points (local frames) drawn from the voxelised cloud
    num_orientations: int = 8  # hand rotations per sample (outer: −90°…+90° about the curvature axis)
    num_finger_placements: int = 10  # lateral hand positions tried per orientation
    nn_radius: float = 0.01  # neighbourhood of the local frame
    voxel: float = 0.003  # voxel edge of the point cloud; 0 keeps the raw surface samples
    num_points: int = 20000  # surface samples before voxelising
    min_points: int = 6  # points required between the fingers (outer) or on each wall (inner: 1)
    init_bite: float = 0.01  # outer grasps: the fingertips at least this far past the sample
    clearance: float = 0.001  # free space kept around fingers and palm
    grasp_mode: ModeRequest = "both"
    seed: int = 0
    antipodal_deg: float = 20.0  # the pads' first contacts face them on average within this [deg]
    contact_cone_deg: float = 30.0  # ... and most of them lie within this cone [deg]
    contact_tol: float = 0.001  # points this close to the extreme along Y are first contacts
    dedup_pos: float = 0.001  # poses closer than this [m] ...
    dedup_angle_deg: float = 3.0  # ... and this [deg] are one candidate

    def __post_init__(self) -> None:
        _check_config(self)

    def modes(self) -> tuple[GraspMode, ...]:
        return GRASP_MODES if self.grasp_mode == "both" else (cast(GraspMode, self.grasp_mode),)

    def to_json(self) -> dict[str, Any]:
        return asdict(self)

    @staticmethod
    def from_json(d: dict[str, Any]) -> SamplerConfig:
        known = {f.name for f in fields(SamplerConfig)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ConfigError(f"unknown sampler option(s) {unknown}: valid options are {sorted(known)}")
        return SamplerConfig(**d)


def _check_config(c: SamplerConfig) -> None:
    if c.grasp_mode not in MODE_REQUESTS:
        raise ConfigError(f"sampler.grasp_mode '{c.grasp_mode}' is unknown: choose one of {', '.join(MODE_REQUESTS)}")
    for name in ("num_samples", "num_orientations", "num_finger_placements", "num_points"):
        if int(getattr(c, name)) < 1:
            raise ConfigError(f"sampler.{name} must be ≥ 1, got {getattr(c, name)}")
    positive = ("nn_radius", "dedup_pos", "dedup_angle_deg", "antipodal_deg", "contact_cone_deg",
                "contact_tol")
    for name in positive:
        if not 0.0 < float(getattr(c, name)) < np.inf:
            raise ConfigError(f"sampler.{name} must be > 0, got {getattr(c, name)}")
    for name in ("voxel", "init_bite", "clearance"):
        if not 0.0 <= float(getattr(c, name)) < np.inf:
            raise ConfigError(f"sampler.{name} must be ≥ 0, got {getattr(c, name)}")
    for name, top in (("antipodal_deg", 90.0), ("contact_cone_deg", 90.0), ("dedup_angle_deg", 180.0)):
        if float(getattr(c, name)) > top:
            raise ConfigError(f"sampler.{name} must lie in (0, {top:g}] degrees, got {getattr(c, name)}")
    if c.min_points < 1:
        raise ConfigError(f"sampler.min_points must be ≥ 1, got {c.min_points}")
    if c.seed < 0:
        raise ConfigError(f"sampler.seed must be ≥ 0, got {c.seed}")


@dataclass(frozen=True)
class Candidate:
    """One grasp proposal.

    object_in_gripper: the object's pose in g_ref (what the physics stage places); gripper_in_object
    its inverse. width [m]: outer, the extent of the object between the pads along Y; inner, the
    distance between the two walls along Y. sample_point [m]: the surface point, object frame.
    """

    id: str
    mode: GraspMode
    width: float
    object_in_gripper: Pose
    gripper_in_object: Pose
    sample_point: tuple[float, float, float]

    def to_json(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "mode": self.mode,
            "width": self.width,
            "object_in_gripper": self.object_in_gripper.to_json(),
            "gripper_in_object": self.gripper_in_object.to_json(),
            "sample_point": list(self.sample_point),
        }

    @staticmethod
    def from_json(d: dict[str, Any]) -> Candidate:
        mode = d["mode"]
        if mode not in GRASP_MODES:
            raise InputError(f"candidate '{d.get('id')}' has mode '{mode}': expected one of {GRASP_MODES}")
        oig = Pose.from_json(d["object_in_gripper"])
        gio = Pose.from_json(d["gripper_in_object"]) if "gripper_in_object" in d else oig.inverse()
        sp = d.get("sample_point", [float("nan")] * 3)
        return Candidate(
            id=str(d["id"]),
            mode=mode,
            width=float(d["width"]),
            object_in_gripper=oig,
            gripper_in_object=gio,
            sample_point=(float(sp[0]), float(sp[1]), float(sp[2])),
        )


_Fn = TypeVar("_Fn", bound=Callable[..., Any])


_KERNELS: list[Any] = []


def _kernel(f: _Fn) -> _Fn:
    """``numba.njit(cache=True, nogil=True)``: compiled once per machine (cached in __pycache__),
    no threads of its own, the Python signature kept for the type checker."""
    k = numba.njit(cache=True, nogil=True)(f)
    _KERNELS.append(k)
    return cast(_Fn, k)


def kernels_cached() -> bool | None:
    """Whether every sampler kernel is compiled in this process or has an entry in numba's
    on-disk cache for the current source (False: the next sampling compiles, ~10 s); None when
    numba's cache cannot be inspected."""
    try:
        for k in _KERNELS:
            if not k.signatures and not k._cache._cache_file._load_index():
                return False
    except Exception:  # numba internals differ: do not guess
        return None
    return True


def compile_kernels() -> bool | None:
    """Compile (or load) every sampler kernel now, so that no later run pays for it: a small
    mug sampled in both grasp modes for franka_hand's geometry (install.sh calls it; ~10 s on
    a fresh install, under a second when numba's cache holds them). Returns :func:`kernels_cached`."""
    from pbss_engine.demo import demo_mesh
    from pbss_engine.gripper import load_gripper

    hand = load_gripper("franka_hand").geometry
    search_candidates(demo_mesh(), hand, SamplerConfig(num_samples=30, num_orientations=2, grasp_mode="both"))
    return kernels_cached()


# ---------------------------------------------------------------------------------------------
# Point cloud and local frames


def surface_cloud(
    mesh: trimesh.Trimesh, *, num_points: int, voxel: float, rng: np.random.Generator
) -> tuple[F64, F64]:
    """Area-weighted surface samples with outward face normals, voxelised (centroid per voxel).

    Returns points (n, 3) [m] and unit normals (n, 3).
    """
    tri = np.asarray(mesh.triangles, dtype=float)
    area = np.asarray(mesh.area_faces, dtype=float)
    cdf = np.cumsum(area)
    face = np.minimum(np.searchsorted(cdf, rng.random(num_points) * cdf[-1], side="right"), len(area) - 1)
    uv = rng.random((num_points, 2))
    flip = uv.sum(axis=1) > 1.0
    uv[flip] = 1.0 - uv[flip]
    t = tri[face]
    pts = t[:, 0] + uv[:, :1] * (t[:, 1] - t[:, 0]) + uv[:, 1:] * (t[:, 2] - t[:, 0])
    nrm = np.asarray(mesh.face_normals, dtype=float)[face]
    if voxel <= 0.0:
        return pts, nrm
    key = np.floor(pts / voxel).astype(np.int64)
    key -= key.min(axis=0)
    span = key.max(axis=0) + 1
    flat = (key[:, 0] * span[1] + key[:, 1]) * span[2] + key[:, 2]
    _, inv, cnt = np.unique(flat, return_inverse=True, return_counts=True)
    vp = np.stack([np.bincount(inv, pts[:, k]) for k in range(3)], axis=1) / cnt[:, None]
    # each voxel keeps the normal of its sample nearest the centroid: averaging would invent
    # bisector normals at edges, which look antipodal across a box's diagonal
    d2 = np.einsum("ij,ij->i", pts - vp[inv], pts - vp[inv])
    return vp, nrm[_k_nearest_per_voxel(d2, inv, len(cnt))]


@_kernel
def _k_nearest_per_voxel(d2, inv, nv):
    """Per voxel, its sample of least d2 (ties: the first), as a stable sort by (voxel, d2) picks."""
    best = np.full(nv, -1, np.int64)
    for i in range(d2.shape[0]):
        v = inv[i]
        if best[v] < 0 or d2[i] < d2[best[v]]:
            best[v] = i
    return best


def local_frames(
    points: F64, normals: F64, tree: cKDTree, idx: I64, nn_radius: float
) -> tuple[F64, F64]:
    """GPD's local frames at points[idx]: (normal, curvature axis), each (s, 3), from M = Σ n nᵀ."""
    nbrs = tree.query_ball_point(points[idx], nn_radius)  # sorted indices, one list per sample
    counts = np.fromiter(map(len, nbrs), dtype=np.int64, count=len(nbrs))
    flat = np.fromiter(itertools.chain.from_iterable(nbrs), dtype=np.int64, count=int(counts.sum()))
    mm, mean_n = _k_normal_moments(np.ascontiguousarray(normals), flat, counts)
    _, vec = np.linalg.eigh(mm)
    normal = vec[:, :, 2]
    sign = np.where(np.einsum("ki,ki->k", normal, mean_n) < 0.0, -1.0, 1.0)
    return normal * sign[:, None], vec[:, :, 0]


@_kernel
def _k_normal_moments(normals, flat, counts):
    """Per sample, M = Σ n nᵀ (s, 3, 3) and Σ n (s, 3) over its neighbours normals[flat] (counts per
    sample, in order), summed in the order np.bincount sums them."""
    s = counts.shape[0]
    mm = np.zeros((s, 3, 3))
    mean = np.zeros((s, 3))
    e = 0
    for si in range(s):
        for _ in range(counts[si]):
            j = flat[e]
            e += 1
            for a in range(3):
                na = normals[j, a]
                mean[si, a] += na
                for b in range(3):
                    mm[si, a, b] += na * normals[j, b]
    return mm, mean


# ---------------------------------------------------------------------------------------------
# The search


@dataclass(frozen=True)
class _ModeGeometry:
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


def _mode_geometry(mode: GraspMode, hand: HandGeometry, cfg: SamplerConfig) -> _ModeGeometry:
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
        placements = np.linspace(f_in + clr + _BIN, max(w - f_in, f_in + clr + _BIN), p)
        depth = (0.0, 0.0)  # pads level with the sample point
        tip = hand.tip_z_closed
    return _ModeGeometry(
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


@dataclass(frozen=True)
class _Found:
    """Viable grasps of one mode, as arrays: group, contact axis, centre y, depth, width."""

    group: I64
    axis: F64  # (n, 3) antipodal axis of the contacts, object frame
    centre: F64
    depth: F64
    width: F64
    off_centre: F64  # remaining off-centring after centring [m] (0 unless the centred hand collides)
    gpd_off_centre: F64  # off-centring of GPD's middle placement [m]
    shift_x: F64  # hand origin offset along X from the sample's line [m] (inner grasps; outer: 0)


def _take(f: _Found, order: I64) -> _Found:
    return _Found(*(getattr(f, fl.name)[order] for fl in fields(_Found)))


def _rotations(mode: GraspMode, k: int) -> F64:
    """(k, 3, 3): rows give the hand's (x, y, z) in the sample's (curvature, tangent, normal) basis."""
    if mode == "outer":
        th = np.linspace(-np.pi / 2.0, np.pi / 2.0, k + 1)[:k] if k > 1 else np.zeros(1)
        c, s = np.cos(th), np.sin(th)
        o, z = np.ones_like(th), np.zeros_like(th)
        return np.stack([np.stack([o, z, z], -1), np.stack([z, c, s], -1), np.stack([z, -s, c], -1)], 1)
    th = np.linspace(-np.pi, np.pi, k + 1)[:k]
    c, s = np.cos(th), np.sin(th)
    z = np.zeros_like(th)
    return np.stack([np.stack([-s, c, z], -1), np.stack([z, z, z + 1.0], -1), np.stack([c, s, z], -1)], 1)


@dataclass(frozen=True)
class _Hands:
    """The groups of pass 2, unexpanded: hand transforms w (groups, 3, 4) float32, rows x, y, z of
    [R | −R·origin] (origin at the group's sample point), and the cloud q (4, n) homogeneous; the
    kernels transform each point on the fly (:func:`_k_dot4`). What a hand can touch: its
    finger-slab points (|x| within the fingers, z ≥ z_fin) and palm-only points (z ≥ z_palm)."""

    w: F32
    q: F32
    z_fin: float
    z_palm: float


def _z_floors(geo: _ModeGeometry) -> tuple[float, float]:
    """Lowest hand-frame z (origin at the sample) at which a point can still matter: to the fingers
    (below the deepest fingertips nothing collides or is grasped) and to the palm."""
    d_hi = geo.depth_range[1]
    return geo.tip_z - d_hi - 2.0 * _BIN, geo.palm_z - d_hi - 2.0 * _BIN


@dataclass(frozen=True)
class _Slabs:
    """The groups of pass 1, unexpanded: loc (s, 3, n) the cloud in each sample's basis and the
    rotations about the curvature axis, whose (y, z) rows the kernels apply per point on the fly.
    Groups are numbered orientation-major, g = orientation · s + sample."""

    loc: F32
    ryy: F32  # (k,) rot[:, 1, 1], rot[:, 1, 2], rot[:, 2, 1], rot[:, 2, 2]
    ryz: F32
    rzy: F32
    rzz: F32


def _outer_points(loc: F32, geo: _ModeGeometry, rot: F64) -> _Slabs:
    """Points of every (sample, rotation about the curvature axis) group; loc: (s, 3, n) the cloud in
    each sample's basis. The curvature coordinate is the hand's x for every rotation, so the crop to
    the finger slab and the palm is one test per sample and point; only (y, z) are rotated, per
    orientation, inside the kernels (:func:`_k_slab_maxima`, :func:`_k_slab_pick`). The finger
    points are not cropped in z: those below the deepest fingertips change no bin maximum that
    matters and meet no pad."""
    assert np.all(rot[:, 1:, 0] == 0.0) and np.all(rot[:, 0, 0] == 1.0)
    r = rot.astype(np.float32)
    return _Slabs(np.ascontiguousarray(loc), *(np.ascontiguousarray(r[:, i, j]) for i, j in
                                              ((1, 1), (1, 2), (2, 1), (2, 2))))


# ---------------------------------------------------------------------------------------------
# Compiled kernels: single-threaded, float32 arithmetic exactly as the numpy expressions they
# replace (numpy compares float32 arrays with a Python float in float32, so the thresholds come
# in as np.float32), points visited in the order the numpy code stored them.

@_kernel
def _bin_of32(y: Any, y0: Any, inv_bin: Any, top: Any) -> int:
    v = (y - y0) * inv_bin
    if v < 0.0:
        v = np.float32(0.0)
    v = min(v, top)
    return int(v)


@_kernel
def _k_slab_maxima(loc, ryy, ryz, rzy, rzz, half_x, palm_hx, z_palm, y0, inv_bin, nb):  # noqa: PLR0917
    """Per (group, bin) the highest finger-slab point (zf) and the highest point that the palm or
    the fingers meet (zp), of the pass-1 groups (:class:`_Slabs`)."""
    s, n, k = loc.shape[0], loc.shape[2], ryy.shape[0]
    top = np.float32(nb - 1)
    zf = np.full((k * s, nb), -np.inf, np.float32)
    zq = np.full((k * s, nb), -np.inf, np.float32)
    fb, fe = np.empty(n, np.float32), np.empty(n, np.float32)  # one sample's finger-slab points
    qb, qe = np.empty(n, np.float32), np.empty(n, np.float32)  # ... and its palm-only points
    for si in range(s):
        nf = nq = 0
        for p in range(n):
            a = abs(loc[si, 0, p])
            if a <= half_x:
                fb[nf], fe[nf] = loc[si, 1, p], loc[si, 2, p]
                nf += 1
            elif a <= palm_hx:
                qb[nq], qe[nq] = loc[si, 1, p], loc[si, 2, p]
                nq += 1
        for o in range(k):  # one group's row at a time
            cy, cz, dy, dz = ryy[o], ryz[o], rzy[o], rzz[o]
            row_f, row_q = zf[o * s + si], zq[o * s + si]
            for i in range(nf):
                z = dy * fb[i] + dz * fe[i]
                bi = _bin_of32(cy * fb[i] + cz * fe[i], y0, inv_bin, top)
                row_f[bi] = max(row_f[bi], z)
            for i in range(nq):
                z = dy * qb[i] + dz * qe[i]
                if z >= z_palm:
                    bi = _bin_of32(cy * qb[i] + cz * qe[i], y0, inv_bin, top)
                    row_q[bi] = max(row_q[bi], z)
    return zf, np.maximum(zf, zq)


@_kernel
def _k_slab_pick(loc, ryy, ryz, rzy, rzz, half_x, sel, pick, c32, d32, half, tip, z_top, y0, inv_bin, nb):  # noqa: PLR0917
    """The finger-slab points of the viable pass-1 groups (sel: group → row, −1 if none) in picked
    bins and between the pads: row, y relative to the row's hand centre c32, z, cloud index."""
    s, n, k = loc.shape[0], loc.shape[2], ryy.shape[0]
    top = np.float32(nb - 1)
    slab = np.empty((s, n), np.int64)  # per sample, its finger-slab points and their (b, e)
    sb, se = np.empty((s, n), np.float32), np.empty((s, n), np.float32)
    cnt = np.zeros(s, np.int64)
    for si in range(s):
        for p in range(n):
            if abs(loc[si, 0, p]) <= half_x:
                slab[si, cnt[si]] = p
                sb[si, cnt[si]], se[si, cnt[si]] = loc[si, 1, p], loc[si, 2, p]
                cnt[si] += 1
    cap = 0
    for g in range(k * s):
        if sel[g] >= 0:
            cap += cnt[g % s]
    bj, by = np.empty(cap, np.int64), np.empty(cap, np.float32)
    bz, bp = np.empty(cap, np.float32), np.empty(cap, np.int64)
    m = 0
    for o in range(k):
        cy, cz, dy, dz = ryy[o], ryz[o], rzy[o], rzz[o]
        for si in range(s):
            g = o * s + si
            r = sel[g]
            if r < 0:
                continue
            c, d = c32[r], d32[r]
            pick_g = pick[g]
            for i in range(cnt[si]):
                b, e = sb[si, i], se[si, i]
                z = dy * b + dz * e
                if not (z + d >= tip and z <= z_top):  # the cheap tests first
                    continue
                y = cy * b + cz * e
                yr = y - c
                if pick_g[_bin_of32(y, y0, inv_bin, top)] and abs(yr) < half:
                    bj[m], by[m], bz[m], bp[m] = r, yr, z, slab[si, i]
                    m += 1
    return bj[:m], by[:m], bz[:m], bp[:m]


def _group_points(p1: F32, origin: F64, axes: F64, geo: _ModeGeometry) -> _Hands:
    """Points of arbitrary groups: group g is the hand with axes[g] (rows X, Y, Z, object frame) at
    origin[g]. p1: (4, n) the cloud in homogeneous coordinates."""
    z_fin, z_palm = _z_floors(geo)
    w = np.concatenate([axes, -np.einsum("gij,gj->gi", axes, origin)[..., None]], axis=2).astype(np.float32)
    return _Hands(w, np.ascontiguousarray(p1), z_fin, z_palm)


@numba.extending.intrinsic
def _fma32(typingctx, a, b, c):  # type: ignore[no-untyped-def]
    """a·b + c rounded once (float32): how OpenBLAS's sgemm accumulates, so that the kernels'
    transforms equal numpy's matrix products bit for bit."""
    sig = numba.types.float32(numba.types.float32, numba.types.float32, numba.types.float32)

    def codegen(context, builder, signature, args):  # type: ignore[no-untyped-def]
        return builder.fma(*args)

    return sig, codegen


@_kernel
def _k_dot4(w, g, row, q, p):
    """w[g, row] · q[:, p] (q: (4, n) homogeneous points) as sgemm computes it: fused products in order."""
    acc = w[g, row, 0] * q[0, p]
    acc = _fma32(w[g, row, 1], q[1, p], acc)
    acc = _fma32(w[g, row, 2], q[2, p], acc)
    return _fma32(w[g, row, 3], q[3, p], acc)


@_kernel
def _k_grow(a):
    return np.concatenate((a, np.empty_like(a)))


@_kernel
def _k_hand_x(w, g, q, xs):
    """xs[p] = hand x of point p in group g: a loop the compiler vectorises."""
    w0, w1, w2, w3 = w[g, 0, 0], w[g, 0, 1], w[g, 0, 2], w[g, 0, 3]
    for p in range(q.shape[1]):
        xs[p] = _fma32(w3, q[3, p], _fma32(w2, q[2, p], _fma32(w1, q[1, p], w0 * q[0, p])))


@_kernel
def _k_hand_maxima(w, q, half_x, palm_hx, z_fin, z_palm, y0, inv_bin, nb):  # noqa: PLR0917
    """:func:`_k_slab_maxima` of the pass-2 groups (:class:`_Hands`)."""
    groups, n = w.shape[0], q.shape[1]
    top = np.float32(nb - 1)
    zf = np.full((groups, nb), -np.inf, np.float32)
    zq = np.full((groups, nb), -np.inf, np.float32)
    xs = np.empty(n, np.float32)
    for g in range(groups):
        _k_hand_x(w, g, q, xs)
        row_f, row_q = zf[g], zq[g]
        for p in range(n):
            a = abs(xs[p])
            if a <= half_x:
                z = _k_dot4(w, g, 2, q, p)
                if z >= z_fin:
                    bi = _bin_of32(_k_dot4(w, g, 1, q, p), y0, inv_bin, top)
                    row_f[bi] = max(row_f[bi], z)
            elif a <= palm_hx:
                z = _k_dot4(w, g, 2, q, p)
                if z >= z_palm:
                    bi = _bin_of32(_k_dot4(w, g, 1, q, p), y0, inv_bin, top)
                    row_q[bi] = max(row_q[bi], z)
    return zf, np.maximum(zf, zq)


@_kernel
def _k_hand_pick(w, q, half_x, z_fin, sel, pick, c32, d32, half, tip, z_top, y0, inv_bin, nb):  # noqa: PLR0917
    """:func:`_k_slab_pick` of the pass-2 groups (:class:`_Hands`)."""
    groups, n = w.shape[0], q.shape[1]
    top = np.float32(nb - 1)
    cap = 16 * max(n, 1)
    bj, by = np.empty(cap, np.int64), np.empty(cap, np.float32)
    bz, bp = np.empty(cap, np.float32), np.empty(cap, np.int64)
    xs = np.empty(n, np.float32)
    m = 0
    for g in range(groups):
        r = sel[g]
        if r < 0:
            continue
        if m + n > bj.shape[0]:
            bj, by, bz, bp = _k_grow(bj), _k_grow(by), _k_grow(bz), _k_grow(bp)
        _k_hand_x(w, g, q, xs)
        c, d, pick_g = c32[r], d32[r], pick[g]
        for p in range(n):
            if not abs(xs[p]) <= half_x:
                continue
            z = _k_dot4(w, g, 2, q, p)
            if not (z >= z_fin and z + d >= tip and z <= z_top):  # the cheap tests first
                continue
            y = _k_dot4(w, g, 1, q, p)
            yr = y - c
            if pick_g[_bin_of32(y, y0, inv_bin, top)] and abs(yr) < half:
                bj[m], by[m], bz[m], bp[m] = r, yr, z, p
                m += 1
    return bj[:m], by[:m], bz[:m], bp[:m]


def _f32(*v: float) -> tuple[np.float32, ...]:
    """Thresholds for the kernels, rounded as numpy rounds a Python float met by a float32 array."""
    return tuple(np.float32(x) for x in v)


def _search(pts: _Hands | _Slabs, axes: F64, nrm: F32, geo: _ModeGeometry, cfg: SamplerConfig) -> _Found:
    """Outer grasps of groups (inner ones: :func:`_search_inner`): axes (groups, 3, 3) each hand's
    rows X, Y, Z in the object frame; pts their points in the hand frames, origin at the group's
    sample point, sorted by group (or pass 1's slabs, rotated on the fly)."""
    groups = len(axes)
    d_lo, d_hi = geo.depth_range

    reach = float(np.abs(geo.placements).max()) + max(
        geo.palm_half[1], *(abs(v) for band in geo.finger_bands for v in band)
    )
    y0 = -reach - 2.0 * _BIN
    nb = int(np.ceil(2.0 * (reach + 2.0 * _BIN) / _BIN)) + 1

    y0_32, inv_bin = _f32(y0, 1.0 / _BIN)
    # the highest point per (group, bin): of the fingers' slab (zf2), of fingers and palm (zp2)
    if isinstance(pts, _Slabs):
        slab = (pts.loc, pts.ryy, pts.ryz, pts.rzy, pts.rzz)
        hx, phx, zpf = _f32(geo.half_x, geo.palm_half[0], _z_floors(geo)[1])
        zf2, zp2 = _k_slab_maxima(*slab, hx, phx, zpf, y0_32, inv_bin, nb)
    else:
        hx, phx, zfin, zpalm = _f32(geo.half_x, geo.palm_half[0], pts.z_fin, pts.z_palm)
        zf2, zp2 = _k_hand_maxima(pts.w, pts.q, hx, phx, zfin, zpalm, y0_32, inv_bin, nb)
    ph = geo.palm_half[1]

    def bin_of(v: F64 | float) -> Any:
        return np.floor((np.asarray(v) - y0) / _BIN).astype(np.int64)

    def free_depth(centre: F64, rows: I64) -> F64:
        """Deepest origin depth at which the hand centred at `centre` (per row) stays free."""
        top = np.full(len(rows), -np.inf)
        for lo, hi in geo.finger_bands:
            top = np.maximum(top, _window_max(zf2, rows, bin_of(centre + lo), bin_of(centre + hi)))
        top_p = _window_max(zp2, rows, bin_of(centre - ph), bin_of(centre + ph))
        return np.asarray(np.minimum(geo.tip_z - top, geo.palm_z - top_p))

    rows_all = np.arange(groups)
    pl = geo.placements
    # free_depth of every group's hand at every placement: bin spans (placement, finger band)
    def windows(bands: Any) -> tuple[I64, I64]:
        """The bins b0..b1 of each (placement, band) window, as the segments between all the
        windows' edges (breakpoints) and per window its first and past-the-last segment."""
        b = np.clip(bin_of(pl[:, None, None] + np.asarray(bands, float)[None]), 0, nb - 1)  # (p, bands, 2)
        b[..., 1] += 1
        edges = np.unique(b)
        return edges, np.searchsorted(edges, b).astype(np.int64)

    deep = _k_free_depths(zf2, zp2, *windows(geo.finger_bands), *windows(((-ph, ph),)), geo.tip_z, geo.palm_z)
    free = deep > d_lo
    nfree = free.sum(axis=1)
    ok = nfree > 0
    rank = np.cumsum(free, axis=1)  # GPD's middle hand: the ceil(n/2)-th free placement
    target = np.ceil(nfree / 2.0).astype(np.int64)
    choice = np.argmax(free & (rank == target[:, None]), axis=1)
    rows = rows_all[ok]
    c0 = pl[choice[ok]]
    d = np.minimum(deep[rows, choice[ok]] - 1e-6, d_hi)

    # the points each viable group's pads can meet at any depth in [d_lo, d], lateral-shifted into
    # its chosen hand. Only those near either extreme between the fingers matter (the extremes and
    # the first contacts within contact_tol of them): the bins say where they are, so one pass
    # over the points picks them out and the contact tests run on a small part of them.
    n = len(rows)
    half = geo.finger_bands[0][0]  # inner face of the left finger, clearance included
    c32, d32 = c0.astype(np.float32), d.astype(np.float32)
    e_lo, e_hi = bin_of(c0 - half), bin_of(c0 + half)  # (partial) bins at the region's edges
    # A bin holds a point between the fingers iff its highest point is high enough: both z tests
    # are monotone in z. Bins two or more inside the region's edges lie wholly inside. At the
    # shallowest depth d_lo the fewest bins qualify, so its first and last sure bins bound the
    # extremes at any depth the contact pass below may move the pads to (:func:`_k_pick_bins`).
    tb = int(np.ceil(cfg.contact_tol / _BIN)) + 1  # bins the first contacts span beyond the extreme's
    pick, counted = _k_pick_bins(zf2, rows, e_lo, e_hi, d32, d_lo, np.float32(geo.tip_z), geo.tip_z,
                                 cfg.min_points, tb, groups)
    sel = np.full(groups, -1, dtype=np.int64)
    sel[rows] = np.arange(n)
    # the picked points between the pads at some depth: row, y from the hand centre, z, cloud index
    tests = (sel, pick, c32, d32, *_f32(half, geo.tip_z, geo.palm_z - d_lo), y0_32, inv_bin, nb)
    if isinstance(pts, _Slabs):
        j, yr, z_n, pt = _k_slab_pick(*slab, np.float32(geo.half_x), *tests)
    else:
        j, yr, z_n, pt = _k_hand_pick(pts.w, pts.q, hx, zfin, *tests)
    yy, z0 = yr.astype(float), z_n.astype(float)
    ctx: dict[str, Any] = {"n": n, "ymat": axes[rows, 1], "ny_of": nrm, "pt": pt, "counted": counted, "geo": geo,
                           "cfg": cfg}
    # move the pads along Z onto the first contacts, within the free range
    _, _, good, _, zc = _contacts(j, yy, z0 + d[j], **ctx)
    d = np.clip(d - np.where(good, zc, 0.0), d_lo, d)
    lo, hi, good, axis, _ = _contacts(j, yy, z0 + d[j], **ctx)
    lo, hi = lo[good], hi[good]
    rows, c0, d, axis = rows[good], c0[good], d[good], axis[good]
    width = hi - lo
    shift = (lo + hi) / 2.0
    centre = c0 + shift
    # keep the centred hand where it is still free at the same depth, else GPD's placement
    still = free_depth(centre, rows) > d
    centre = np.where(still, centre, c0)
    off = np.where(still, 0.0, np.abs(shift))
    valid = width <= geo.max_width
    return _Found(
        group=rows[valid],
        axis=axis[valid] / np.maximum(np.linalg.norm(axis[valid], axis=1, keepdims=True), 1e-12),
        centre=centre[valid],
        depth=d[valid],
        width=width[valid],
        off_centre=off[valid],
        gpd_off_centre=np.abs(shift)[valid],
        shift_x=np.zeros(int(valid.sum())),
    )


def _contacts(
    j: I64, yy: F64, zz: F64, *, n: int, ymat: F64, ny_of: F32, pt: I64, counted: NDArray[np.bool_],
    geo: _ModeGeometry, cfg: SamplerConfig,
) -> tuple[F64, F64, NDArray[np.bool_], F64, F64]:
    """What the pads meet, per group: (lo, hi) extremes along Y, the antipodal test, the contacts'
    axis (object frame) and mean z. j: group row of each point (sorted); yy, zz: its g_ref y, z;
    ny_of[pt]: its normal (object frame); counted: groups known to hold min_points between the pads
    (the others bring all their points)."""
    cos_a = float(np.cos(np.deg2rad(cfg.antipodal_deg)))
    cos_c = float(np.cos(np.deg2rad(cfg.contact_cone_deg)))
    return cast(
        tuple[F64, F64, NDArray[np.bool_], F64, F64],
        _k_contacts(j, yy, zz, ny_of, pt, np.ascontiguousarray(ymat), counted, n,
                    geo.tip_z, geo.palm_z, cfg.min_points, cfg.contact_tol, cos_a, cos_c),
    )


@_kernel
def _k_contacts(j, yy, zz, nrm, pt, ymat, counted, n, tip, palm, min_points, tol, cos_a, cos_c):  # noqa: PLR0917
    """:func:`_contacts`: the points between the palm and the fingertips (tip ≤ z ≤ palm); on each
    side the points within tol of the extreme (the first contacts) mostly lie within the cone
    (cos_c) of ±Y, and the mean normal of those within cos_a. Sums run in the points' order."""
    lo, hi = np.full(n, np.inf), np.full(n, -np.inf)
    num = np.zeros(n, np.int64)
    for i in range(j.shape[0]):
        if zz[i] >= tip and zz[i] <= palm:
            r = j[i]
            lo[r] = min(lo[r], yy[i])
            hi[r] = max(hi[r], yy[i])
            num[r] += 1
    good = np.empty(n, np.bool_)
    for r in range(n):
        good[r] = (counted[r] or num[r] >= min_points) and np.isfinite(lo[r])
    axis = np.zeros((n, 3))
    zsum, zcnt = np.zeros(n), np.zeros(n)
    for side in (1.0, -1.0):
        edge = hi if side > 0.0 else lo
        cnt, nfac = np.zeros(n, np.int64), np.zeros(n, np.int64)
        mean, zs = np.zeros((n, 3)), np.zeros(n)
        for i in range(j.shape[0]):
            r = j[i]
            if not (zz[i] >= tip and zz[i] <= palm and abs(yy[i] - edge[r]) <= tol):
                continue
            cnt[r] += 1
            zs[r] += zz[i]
            k = pt[i]
            n0, n1, n2 = np.float64(nrm[k, 0]), np.float64(nrm[k, 1]), np.float64(nrm[k, 2])
            if side * (n0 * ymat[r, 0] + n1 * ymat[r, 1] + n2 * ymat[r, 2]) >= cos_c:
                nfac[r] += 1
                mean[r, 0] += n0
                mean[r, 1] += n1
                mean[r, 2] += n2
        for r in range(n):
            m0, m1, m2 = mean[r, 0], mean[r, 1], mean[r, 2]
            f = side / max(np.sqrt(m0 * m0 + m1 * m1 + m2 * m2), 1e-12)
            m0, m1, m2 = m0 * f, m1 * f, m2 * f
            good[r] = (good[r] and 2 * nfac[r] >= cnt[r]
                       and m0 * ymat[r, 0] + m1 * ymat[r, 1] + m2 * ymat[r, 2] >= cos_a)
            axis[r, 0] += m0  # the antipodal axis: mean contact normal on +Y minus that on −Y
            axis[r, 1] += m1
            axis[r, 2] += m2
            zsum[r] += zs[r] / max(cnt[r], 1)
            zcnt[r] += 1.0 if cnt[r] > 0 else 0.0
    for r in range(n):
        zsum[r] /= max(zcnt[r], 1.0)
    return lo, hi, good, axis, zsum


def _window_max(a: NDArray[np.float32], rows: I64, b0: Any, b1: Any) -> F64:
    """max of a[rows, b0:b1+1] per row (−inf where empty); b0, b1 scalars or per-row bin indices."""
    nb = a.shape[1]
    b0 = np.clip(np.broadcast_to(b0, rows.shape), 0, nb - 1).astype(np.int64)
    b1 = np.clip(np.broadcast_to(b1, rows.shape), 0, nb - 1).astype(np.int64)
    return cast(F64, _k_window_max(a, np.ascontiguousarray(rows, np.int64), b0, b1))


@_kernel
def _k_pick_bins(zf, rows, e_lo, e_hi, d32, d_lo, tip32, tip, min_points, tb, groups):  # noqa: PLR0917
    """The bins whose points the contact tests of each viable group (rows, at depth d32 and d_lo)
    need, as a (groups, nb) table, and the groups counted to hold min_points at any depth.

    Per row, over the bins e_lo + t, t < the widest region's bins: high, the bin's highest point
    reaches the fingertips at depth d32 (float32, as numpy adds them); a, high and within
    [e_lo, e_hi]; q, high, two or more bins inside the edges and reaching them at d_lo. The bins
    from a's first − 1 to its last + 1 (float32 y may be one bin off at an edge) hold every point
    between the pads; of those, only the ones within tb of q's first and last bin matter when q
    counts min_points (the extremes lie within them), else all."""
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


@_kernel
def _k_window_max(a, rows, b0, b1):
    """:func:`_window_max`."""
    out = np.full(rows.shape[0], -np.inf)
    for i in range(rows.shape[0]):
        m = np.float32(-np.inf)
        for b in range(b0[i], b1[i] + 1):
            m = max(m, a[rows[i], b])
        out[i] = m
    return out


@_kernel
def _k_free_depths(zf, zp, f_edges, f_win, p_edges, p_win, tip, palm):  # noqa: PLR0917
    """Per group and placement, the deepest origin depth at which the hand stays free: the
    fingertips (tip) below the highest point of zf over the finger windows, the palm face (palm)
    below the highest of zp over the palm window. Windows as segments between edges (the
    placements' windows overlap): each segment's maximum once, then a few per window."""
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
            deep[g, k] = min(tip - np.float64(top), palm - np.float64(top_p))
    return deep


# ---------------------------------------------------------------------------------------------
# Inner grasps: the closed fingers go in through an opening and open against its walls


_X_SEARCH = 0.003  # inner grasps: the hand slides along X up to this far, to the widest chord [m]
_X_STEP = 0.00025  # ... in steps of this [m]
_GAP_TOL = 0.0005  # inner orientations of a sample kept: gap within this of its widest [m]


@dataclass(frozen=True)
class _InnerPoints:
    """Points of inner groups in their hand frames (origin at the sample point), sorted by group:
    what the closed fingers (slid along X by up to _X_SEARCH) or the palm can touch."""

    x: F32
    y: F32
    z: F32
    grp: I64
    pt: I64  # index into the cloud


def _inner_reach(geo: _ModeGeometry, cfg: SamplerConfig) -> tuple[float, float, float]:
    """(depth of the wall contact regions behind the first contact, lowest and highest hand-frame y
    of the finger points that matter) [m]. The sample is a near-wall point at y = 0, so nothing
    behind y = −depth touches or limits the near finger; beyond y_max lies no hand centre's wall."""
    depth = max(cfg.voxel, _BIN) + cfg.contact_tol
    y_max = float(geo.placements.max()) + geo.finger_bands[0][1] + _X_SEARCH + 2.0 * _BIN
    return depth, -depth, y_max


def _inner_crop(origin: F64, axes: F64, geo: _ModeGeometry, cfg: SamplerConfig) -> tuple[F32, tuple[np.float32, ...]]:
    """The hand transforms w (groups, 3, 4) of :func:`_inner_points` and its crop's limits."""
    clr = geo.clearance
    _, y_lo, y_max = _inner_reach(geo, cfg)
    hx_f, hx_p = geo.half_x + _X_SEARCH, geo.palm_half[0] + _X_SEARCH
    z_f, z_p = geo.tip_z - clr, geo.palm_z - clr
    py_lo, py_hi = -geo.palm_half[1], float(geo.placements.max()) + geo.palm_half[1]
    w = np.concatenate([axes, -np.einsum("gij,gj->gi", axes, origin)[..., None]], axis=2).astype(np.float32)
    return w, _f32(hx_f, z_f, y_lo, y_max, hx_p, z_p, py_lo, py_hi)


def _inner_points(p1: F32, origin: F64, axes: F64, geo: _ModeGeometry, cfg: SamplerConfig) -> _InnerPoints:
    """Like :func:`_group_points`, with x kept and the inner crop: the finger column widened by
    the X search and the rounded clearance, from the fingertips' clearance up; the palm's slab."""
    w, lims = _inner_crop(origin, axes, geo, cfg)
    cols = _k_inner_points(w, np.ascontiguousarray(p1), *lims)
    return _InnerPoints(*cols)


def _inner_open(p1: F32, origin: F64, axes: F64, geo: _ModeGeometry, cfg: SamplerConfig) -> NDArray[np.bool_]:
    """Per group, does :func:`_first_gaps` find a gap between the walls? Groups without one yield no
    inner grasp (:func:`_search_inner` drops them first), so they are skipped before their points
    are gathered. The same points, thresholds and bins as :func:`_inner_points` and
    :func:`_first_gaps`, without storing the points."""
    w, lims = _inner_crop(origin, axes, geo, cfg)
    _, _, y_max = _inner_reach(geo, cfg)
    nb = int(np.ceil(y_max / _BIN)) + 1
    thr = int(np.floor((2.0 * (geo.finger_bands[0][1] - geo.clearance) - _X_SEARCH - 2.0 * _BIN) / _BIN))
    gap = _f32(geo.half_x - geo.clearance, geo.tip_z, geo.palm_z, 1.0 / _BIN)
    return cast(NDArray[np.bool_], _k_inner_open(w, np.ascontiguousarray(p1), lims, gap, nb, thr))


@_kernel
def _k_inner_open(w, q, lims, gap, nb, thr):  # noqa: PLR0917
    """:func:`_inner_open`: per group, the occupied bins of :func:`_first_gaps` from the points
    :func:`_k_inner_points` keeps, and whether a run of free bins before an occupied one is ≥ thr."""
    hx_f, z_f, y_lo, y_max, hx_p, z_p, py_lo, py_hi = lims
    hx0, tip, palm, inv_bin = gap
    groups, n = w.shape[0], q.shape[1]
    out = np.zeros(groups, np.bool_)
    occ = np.zeros(nb, np.bool_)
    for g in range(groups):
        occ[:] = False
        for p in range(n):
            a = abs(_k_dot4(w, g, 0, q, p))
            if not a <= hx0:  # _first_gaps' column, the narrowest of the crops
                continue
            y, z = _k_dot4(w, g, 1, q, p), _k_dot4(w, g, 2, q, p)
            kept = ((a <= hx_f and z >= z_f and y >= y_lo and y <= y_max)
                    or (a <= hx_p and z >= z_p and y >= py_lo and y <= py_hi))
            if kept and z >= tip and z <= palm and y >= 0.0:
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


@_kernel
def _k_inner_points(w, q, hx_f, z_f, y_lo, y_max, hx_p, z_p, py_lo, py_hi):  # noqa: PLR0917
    """:class:`_InnerPoints` of the groups with hand transforms w (groups, 3, 4) of the cloud q
    (4, n) (as :class:`_Hands`): the points in the finger column (|x| ≤ hx_f, z ≥ z_f,
    y_lo ≤ y ≤ y_max) or the palm's slab (|x| ≤ hx_p, z ≥ z_p, py_lo ≤ y ≤ py_hi)."""
    groups, n = w.shape[0], q.shape[1]
    cap = 16 * max(n, 1)
    o_x, o_y, o_z = np.empty(cap, np.float32), np.empty(cap, np.float32), np.empty(cap, np.float32)
    o_g, o_p = np.empty(cap, np.int64), np.empty(cap, np.int64)
    m = 0
    for g in range(groups):
        if m + n > o_x.shape[0]:
            o_x, o_y, o_z, o_g, o_p = _k_grow(o_x), _k_grow(o_y), _k_grow(o_z), _k_grow(o_g), _k_grow(o_p)
        for p in range(n):
            x = _k_dot4(w, g, 0, q, p)
            a = abs(x)
            if not (a <= hx_f or a <= hx_p):
                continue
            y, z = _k_dot4(w, g, 1, q, p), _k_dot4(w, g, 2, q, p)
            if ((a <= hx_f and z >= z_f and y >= y_lo and y <= y_max)
                    or (a <= hx_p and z >= z_p and y >= py_lo and y <= py_hi)):
                o_x[m], o_y[m], o_z[m], o_g[m], o_p[m] = x, y, z, g, p
                m += 1
    return o_x[:m], o_y[:m], o_z[:m], o_g[:m], o_p[:m]


def _reduce_groups(op: np.ufunc, vals: NDArray[Any], grp: I64, n: int, fill: float) -> NDArray[Any]:
    """op (np.maximum, np.minimum, np.add) over the rows of vals (m, ...) of each group; grp (m,)
    sorted. Groups without rows get `fill`. Contiguous segments: one reduceat, no scatter."""
    out = np.full((n, *vals.shape[1:]), fill, vals.dtype)
    if len(grp):
        starts = np.flatnonzero(np.concatenate([[True], grp[1:] != grp[:-1]]))
        out[grp[starts]] = op.reduceat(vals, starts, axis=0)
    return out


def _first_gaps(pts: _InnerPoints, groups: int, geo: _ModeGeometry, cfg: SamplerConfig) -> F64:
    """Per group, a hand-frame y between the near and the far wall (NaN where there is none): the
    middle of the first run of free 1 mm bins from the sample (y = 0) that is nearly wide enough
    for the closed fingers, in the column the unshifted fingers (no clearance) sweep."""
    _, _, y_max = _inner_reach(geo, cfg)
    hx0 = geo.half_x - geo.clearance
    f0 = geo.finger_bands[0][1] - geo.clearance
    nb = int(np.ceil(y_max / _BIN)) + 1
    m = (np.abs(pts.x) <= hx0) & (pts.z >= geo.tip_z) & (pts.z <= geo.palm_z) & (pts.y >= 0.0)
    b = np.minimum((pts.y[m] * (1.0 / _BIN)).astype(np.int64), nb - 1)
    occ = np.zeros((groups, nb), bool)
    occ[pts.grp[m], b] = True
    occ[:, 0] = True  # the sample itself
    occ[:, -1] = False  # beyond the reach: no far wall
    idx = np.arange(nb)
    last = np.maximum.accumulate(np.where(occ, idx, -1), axis=1)
    prev = np.concatenate([np.full((groups, 1), -1), last[:, :-1]], axis=1)  # last occupied before
    run = np.where(occ, idx - 1 - prev, -1)  # free bins just before each occupied one
    # generous: sliding along X and the binning can each widen the gap a little
    hit = run >= int(np.floor((2.0 * f0 - _X_SEARCH - 2.0 * _BIN) / _BIN))
    first = np.argmax(hit, axis=1)
    rows = np.arange(groups)
    mid = (prev[rows, first] + 1 + first) * (0.5 * _BIN)
    return np.where(hit.any(axis=1), mid, np.nan)


def _search_inner(
    pts: _InnerPoints, axes: F64, nrm: F32, geo: _ModeGeometry, cfg: SamplerConfig, *, owner: I64
) -> _Found:
    """Inner grasps of groups (axes: (groups, 3, 3) rows X, Y, Z in the object frame): the closed
    fingers at the sample's height, between the near wall (the sample's, y ≈ 0) and a far wall.

    1. A split y between the walls (:func:`_first_gaps`); points below it are near-wall points.
    2. Slide the hand along X (±_X_SEARCH) to the widest gap: per shift u, the near limit A(u) is the
       highest near point plus its clearance to the finger's rounded outline (clearance at |x−u| ≤
       the finger's half extent, falling off as a circle beyond it), the far limit B(u) likewise.
       The closed fingers fit where B − A ≥ their width; on a hole this centres the hand on the
       chord through the axis, which the sample's normal misses by ~r·(normal error).
    3. The walls at pad height over the pad footprint: extremes lo, hi (width = hi − lo), and the
       contact regions: per footprint cell the wall's front (within contact_tol), within a cell
       of the extreme. Their mean normals must face ±Y within antipodal_deg and most of their
       normals within contact_cone_deg. A concave wall meets a flat pad at the footprint's edges,
       so the first contacts alone would judge the wall by one edge when the hand is off-centre.
    4. The hand centred between the walls where the free range allows; the palm must stay free.
    """
    groups = len(axes)
    clr = geo.clearance
    hx0 = geo.half_x - clr
    f0 = geo.finger_bands[0][1] - clr
    split = _first_gaps(pts, groups, geo, cfg)
    ok_g = np.isfinite(split)
    sp = np.where(ok_g, split, -np.inf).astype(np.float32)

    # 2. the shift along X with the widest clearance gap; shifts ordered by |u| so ties keep the least
    k = int(round(_X_SEARCH / _X_STEP))
    us = (np.arange(1, 2 * k + 2) // 2 * np.where(np.arange(2 * k + 1) % 2, -1, 1) * _X_STEP).astype(np.float32)
    col = ok_g[pts.grp] & (pts.z >= geo.tip_z - clr) & (pts.z <= geo.palm_z) & (np.abs(pts.x) <= hx0 + _X_SEARCH + clr)
    cg, cx, cy = pts.grp[col], pts.x[col], pts.y[col]
    d = np.abs(cx[:, None] - us[None, :]) - np.float32(hx0)  # (m, shifts) outside the finger's side
    e = np.where(d <= 0.0, np.float32(clr), np.sqrt(np.maximum(np.float32(clr * clr) - d * d, 0.0)))
    touch = d < clr
    near = cy < sp[cg]
    a = np.where(touch & near[:, None], cy[:, None] + e, -np.inf).astype(np.float32)
    b = np.where(touch & ~near[:, None], cy[:, None] - e, np.inf).astype(np.float32)
    big_a = _reduce_groups(np.maximum, a, cg, groups, -np.inf)
    big_b = _reduce_groups(np.minimum, b, cg, groups, np.inf)
    gap = big_b - big_a
    best = np.argmax(gap, axis=1)
    rows = np.arange(groups)
    widest = gap[rows, best]
    fit = ok_g & (widest >= 2.0 * f0)
    # of a sample's orientations, those that open (nearly) the widest gap: the hand enters along
    # the opening's axis, not slanted across it where the wall wraps further round the fingers
    top = np.full(int(owner.max()) + 1 if groups else 0, -np.inf, np.float32)
    np.maximum.at(top, owner[fit], widest[fit])
    fit &= widest >= top[owner] - _GAP_TOL
    rows = rows[fit]
    u = us[best[fit]].astype(float)
    c_lo = big_a[rows, best[fit]].astype(float) + f0
    c_hi = big_b[rows, best[fit]].astype(float) - f0
    n = len(rows)

    # 3. the walls at pad height over the footprint of the shifted hand
    sel = np.full(groups, n, dtype=np.int64)
    sel[rows] = np.arange(n)
    j = sel[pts.grp]
    ue = np.append(u, np.inf).astype(np.float32)
    fp = (j < n) & (pts.z >= geo.pad_band[0]) & (pts.z <= geo.pad_band[1])
    fp &= np.abs(pts.x - ue[np.minimum(j, n)]) <= hx0
    j, xf, yf, zf, pt = j[fp], pts.x[fp] - ue[j[fp]], pts.y[fp], pts.z[fp], pts.pt[fp]
    far = yf >= sp[rows][j] if n else np.zeros(0, bool)
    v = np.where(far, -yf, yf).astype(float)  # distance towards the fingers: the front is the max
    nr = ~far
    lo = _reduce_groups(np.maximum, v[nr], j[nr], n, -np.inf)
    hi = -_reduce_groups(np.maximum, v[far], j[far], n, -np.inf)
    cell = max(cfg.voxel, _BIN)
    depth = cell + cfg.contact_tol
    ncx = int(np.ceil(2.0 * hx0 / cell)) + 1
    ncz = int(np.ceil((geo.pad_band[1] - geo.pad_band[0]) / cell)) + 1
    cx_i = np.clip(((xf + hx0) / cell).astype(np.int64), 0, ncx - 1)
    cz_i = np.clip(((zf - geo.pad_band[0]) / cell).astype(np.int64), 0, ncz - 1)
    key = ((j * 2 + far) * ncx + cx_i) * ncz + cz_i
    front = np.full(n * 2 * ncx * ncz, -np.inf)
    np.maximum.at(front, key, v)
    edge = np.where(far, -hi[j], lo[j])
    region = (v >= front[key] - cfg.contact_tol) & (v >= edge - depth)
    ymat = axes[rows, 1]
    cos_a = np.cos(np.deg2rad(cfg.antipodal_deg))
    cos_c = np.cos(np.deg2rad(cfg.contact_cone_deg))
    good = np.isfinite(lo) & np.isfinite(hi)
    axis = np.zeros((n, 3))
    for side in (False, True):  # near wall: normals along +Y; far wall: along −Y
        at = np.flatnonzero(region & (far == side))
        ja, nf = j[at], nrm[pt[at]].astype(float)
        sgn = -1.0 if side else 1.0
        facing = sgn * np.einsum("ni,ni->n", nf, ymat[ja]) >= cos_c
        cnt = np.bincount(ja, minlength=n)
        good &= (cnt > 0) & (2 * np.bincount(ja, facing, minlength=n) >= cnt)
        jf, nf = ja[facing], nf[facing]
        mean = np.stack([np.bincount(jf, nf[:, i], minlength=n) for i in range(3)], axis=1).astype(float)
        mean *= sgn / np.maximum(np.linalg.norm(mean, axis=1, keepdims=True), 1e-12)
        good &= np.einsum("ni,ni->n", mean, ymat) >= cos_a
        axis += mean

    # 4. centred between the walls within the free range; the palm free
    good &= np.isfinite(lo) & np.isfinite(hi)
    lo, hi = np.where(good, lo, 0.0), np.where(good, hi, 0.0)
    mid = (lo + hi) / 2.0
    centre = np.clip(mid, c_lo, c_hi)
    width = hi - lo
    palm = pts.z >= geo.palm_z - clr
    jp = sel[pts.grp[palm]]
    ok_p = jp < n
    jp = jp[ok_p]
    ce = centre[jp] if n else np.zeros(0)
    hit = (np.abs(pts.x[palm][ok_p] - u[jp]) <= geo.palm_half[0]) & (np.abs(pts.y[palm][ok_p] - ce) <= geo.palm_half[1])
    palm_free = np.bincount(jp[hit], minlength=n) == 0
    reach = float(geo.placements.max()) + geo.max_width  # what the gate in _inner_gate allows
    valid = good & palm_free & (width <= geo.max_width) & (hi <= reach)
    return _Found(
        group=rows[valid],
        axis=axis[valid] / np.maximum(np.linalg.norm(axis[valid], axis=1, keepdims=True), 1e-12),
        centre=centre[valid],
        depth=np.zeros(int(valid.sum())),
        width=width[valid],
        off_centre=np.abs(centre - mid)[valid],
        gpd_off_centre=np.abs((c_lo + c_hi) / 2.0 - mid)[valid],
        shift_x=u[valid],
    )


def _inner_gate(loc: F32, geo: _ModeGeometry) -> NDArray[np.bool_]:
    """Per sample (loc: (s, 3, n) the cloud in each sample's basis): can an inner grasp exist at all?

    Exact necessary condition, so skipping the others changes no result. For every inner
    orientation the hand's y is the normal, and the walls are points within the finger slab and pad
    band, i.e. within the cylinder a² + b² ≤ R² about the normal. The sample itself is such a point
    on the near side (y = 0), so the far wall needs 2·(closed half-width) < e ≤ last placement + stroke.
    """
    s = loc.shape[0]
    if not geo.pad_band[0] <= 0.0 <= geo.pad_band[1]:
        return np.ones(s, bool)  # the sample is not a wall point: no cheap bound, search them all
    zmax = max(abs(geo.pad_band[0]), abs(geo.pad_band[1])) + 1e-4
    r2 = (geo.half_x + _X_SEARCH) ** 2 + zmax**2
    e_lo = 2.0 * geo.finger_bands[0][1] - 1e-4
    e_hi = float(geo.placements.max()) + geo.max_width + 1e-4
    return cast(NDArray[np.bool_], _k_inner_gate(loc, *_f32(r2, e_lo, e_hi)))


@_kernel
def _k_inner_gate(loc, r2, e_lo, e_hi):
    """:func:`_inner_gate`: per sample, is any point at e_lo < e ≤ e_hi within a² + b² ≤ r2."""
    s, n = loc.shape[0], loc.shape[2]
    out = np.zeros(s, np.bool_)
    for si in range(s):
        for p in range(n):
            e = loc[si, 2, p]
            if e > e_lo and e <= e_hi:
                a, b = loc[si, 0, p], loc[si, 1, p]
                if a * a + b * b <= r2:
                    out[si] = True
                    break
    return out


@dataclass(frozen=True)
class SampleResult:
    """Candidates and what it took: cloud size, samples drawn, off-centring per candidate [m]."""

    candidates: tuple[Candidate, ...]
    num_points: int
    num_samples: int
    off_centre: tuple[float, ...]  # after centring, per candidate (same order)
    gpd_off_centre: tuple[float, ...]  # of GPD's middle placement, per candidate

    def count(self, mode: GraspMode) -> int:
        return sum(1 for c in self.candidates if c.mode == mode)


def sample_candidates(
    mesh: trimesh.Trimesh,
    hand: HandGeometry,
    config: SamplerConfig,
    *,
    rng: np.random.Generator | None = None,
    reporter: Reporter | None = None,
) -> list[Candidate]:
    """Grasp candidates on a mesh (metres, object frame) for a hand; deterministic for a seed.

    rng: defaults to ``np.random.default_rng(config.seed)``.
    reporter: told the samples done (and, on a first run, that the kernels compile).
    """
    return list(search_candidates(mesh, hand, config, rng=rng, reporter=reporter).candidates)


def search_candidates(
    mesh: trimesh.Trimesh,
    hand: HandGeometry,
    config: SamplerConfig,
    *,
    rng: np.random.Generator | None = None,
    reporter: Reporter | None = None,
) -> SampleResult:
    """:func:`sample_candidates` with the statistics the benchmark reports."""
    if reporter is not None and kernels_cached() is False:
        reporter.note("compiling the sampler's kernels once for this machine (~10 s; cached afterwards)")
    rng = np.random.default_rng(config.seed) if rng is None else rng
    pts, nrm = surface_cloud(mesh, num_points=config.num_points, voxel=config.voxel, rng=rng)
    tree = cKDTree(pts)
    idx = np.asarray(rng.choice(len(pts), size=min(config.num_samples, len(pts)), replace=False), np.int64)
    normal, curv = local_frames(pts, nrm, tree, idx, config.nn_radius)
    tangent = np.cross(normal, curv)
    basis = np.stack([curv, tangent, normal], axis=1)  # (s, 3, 3): rows c, t, n
    centres = pts[idx]
    p1 = np.vstack([pts.T, np.ones(len(pts))]).astype(np.float32)  # (4, n) homogeneous
    nrm32 = nrm.astype(np.float32)
    # the cloud in each sample's basis, (s, 3, n) per chunk of samples
    w_loc = np.concatenate([basis, -np.einsum("sij,sj->si", basis, centres)[..., None]], axis=2)
    w_loc = w_loc.astype(np.float32)

    geos = [_mode_geometry(m, hand, config) for m in config.modes()]
    rots = {g.mode: _rotations(g.mode, config.num_orientations) for g in geos}
    # per mode: (sample, hand axes in the object frame, centre, depth, width, off-centring, GPD's)
    found: dict[GraspMode, list[tuple[Any, ...]]] = {g.mode: [] for g in geos}
    step = max(1, _CHUNK_PAIRS // (3 * len(pts)))
    with task(reporter, "sampling grasp candidates", total=len(idx), unit="samples") as progress:
        _search_chunks(p1, nrm32, w_loc, basis, centres, idx, geos, rots, found, step, config, progress)
    return _collect(geos, found, centres, config, n_points=len(pts), n_samples=len(idx))


def _search_chunks(p1: F32, nrm32: F32, w_loc: F32, basis: F64, centres: F64, idx: I64,  # noqa: PLR0917
                   geos: list[_ModeGeometry], rots: dict[GraspMode, F64],
                   found: dict[GraspMode, list[tuple[Any, ...]]], step: int, config: SamplerConfig,
                   progress: Task) -> None:
    """Both passes of the search over every chunk of ``step`` samples, into ``found``."""
    npts = p1.shape[1]
    for s0 in range(0, len(idx), step):
        smp = np.arange(s0, min(s0 + step, len(idx)))
        loc = (w_loc[smp].reshape(-1, 4) @ p1).reshape(len(smp), 3, npts)
        for g in geos:
            rot = rots[g.mode]
            if g.mode == "outer":  # groups orientation-major; back to sample-major for pass 2
                gs = np.tile(smp, len(rot))
                axes = np.einsum("kij,sjl->ksil", rot, basis[smp]).reshape(-1, 3, 3)
                f1 = _search(_outer_points(loc, g, rot), axes, nrm32, g, config)
                f1 = _take(f1, np.argsort((f1.group % len(smp)) * len(rot) + f1.group // len(smp)))
            else:
                gs = np.repeat(smp[_inner_gate(loc, g)], len(rot))
                axes = np.einsum("kij,sjl->skil", rot, basis[gs[:: len(rot)]]).reshape(-1, 3, 3)
                has_gap = _inner_open(p1, centres[gs], axes, g, config)
                gs, axes = gs[has_gap], axes[has_gap]
                f1 = _search_inner(_inner_points(p1, centres[gs], axes, g, config), axes, nrm32, g, config, owner=gs)
            # pass 2: turn each hand so its closing axis is the contacts' antipodal axis, search again
            refined = _align_y(axes[f1.group], f1.axis)
            gs = gs[f1.group]
            if g.mode == "outer":
                f2 = _search(_group_points(p1, centres[gs], refined, g), refined, nrm32, g, config)
            else:
                pts_in = _inner_points(p1, centres[gs], refined, g, config)
                f2 = _search_inner(pts_in, refined, nrm32, g, config, owner=gs)
            found[g.mode].append(
                (gs[f2.group], refined[f2.group], f2.centre, f2.depth, f2.width, f2.off_centre,
                 f2.gpd_off_centre, f2.shift_x)
            )
        progress.update(smp[-1] + 1)


def _collect(geos: list[_ModeGeometry], found: dict[GraspMode, list[tuple[Any, ...]]], centres: F64,
             config: SamplerConfig, *, n_points: int, n_samples: int) -> SampleResult:
    """The candidates of every mode from the search's findings: placed, de-duplicated, made."""
    cands: list[Candidate] = []
    off_c: list[float] = []
    gpd_c: list[float] = []
    for g in geos:
        smp_f, axes_f, centre, depth, width, off_cen, gpd_cen, shift_x = (
            np.concatenate(col) for col in zip(*found[g.mode], strict=True)
        )
        rot_obj = np.transpose(axes_f, (0, 2, 1))  # columns: g_ref axes in the object frame
        origin = (centres[smp_f] + shift_x[:, None] * axes_f[:, 0] + centre[:, None] * axes_f[:, 1]
                  - depth[:, None] * axes_f[:, 2])
        keep = _dedup(origin, axes_f, config)
        cands.extend(_make(g.mode, rot_obj[keep], origin[keep], width[keep], centres[smp_f[keep]]))
        off_c.extend(off_cen[keep].tolist())
        gpd_c.extend(gpd_cen[keep].tolist())
    return SampleResult(tuple(cands), n_points, n_samples, tuple(off_c), tuple(gpd_c))


def _align_y(rot: F64, axis: F64) -> F64:
    """Rotations (n, 3, 3) (rows x, y, z) turned the least so that y becomes `axis` (n, 3)."""
    y = axis
    z = rot[:, 2] - np.einsum("ni,ni->n", rot[:, 2], y)[:, None] * y
    z /= np.linalg.norm(z, axis=1, keepdims=True)
    return np.stack([np.cross(y, z), y, z], axis=1)


def _dedup(origin: F64, axes: F64, cfg: SamplerConfig) -> I64:
    """Indices of the poses kept: of any two within both tolerances, the later one goes."""
    if len(origin) < 2:
        return np.arange(len(origin))
    ang = np.deg2rad(cfg.dedup_angle_deg)
    feat = np.concatenate([origin / cfg.dedup_pos, axes[:, 1] / ang, axes[:, 2] / ang], axis=1)
    order = np.argsort(feat[:, 0], kind="stable")
    return np.flatnonzero(~_k_near_pairs_drop(np.ascontiguousarray(feat[order]), order))


@_kernel
def _k_near_pairs_drop(feat, order):
    """Per pose, is it the later of some pair within 1 in every feature (Chebyshev distance ≤ 1, what
    ``cKDTree.query_pairs(1.0, p=inf)`` finds)? feat: (n, m) sorted by its first column, order: the
    poses' original indices; the sweep stops at the first pose more than 1 further along."""
    n, m = feat.shape
    drop = np.zeros(n, np.bool_)
    for a in range(n):
        for b in range(a + 1, n):
            if feat[b, 0] - feat[a, 0] > 1.0:
                break
            d = 0.0
            for k in range(1, m):
                d = max(d, abs(feat[b, k] - feat[a, k]))
            if d <= 1.0:
                drop[max(order[a], order[b])] = True
    return drop


def _make(mode: GraspMode, rot: F64, origin: F64, width: F64, sample: F64) -> list[Candidate]:
    """Candidates from gripper-in-object rotations (n, 3, 3) and origins (n, 3). The quaternions
    come out unit and w ≥ 0 from :func:`~pbss_engine.transforms.mat_to_quat`, so the poses are built as they are."""
    q = mat_to_quat(rot)
    inv_q = q * np.array([1.0, -1.0, -1.0, -1.0])
    inv_p = -np.einsum("nji,nj->ni", rot, origin)  # −Rᵀ p
    key_fmt = f"{mode}:" + ",".join(["{:.4f}"] * 7)
    out = []
    seen: set[str] = set()
    rows = np.concatenate([origin, q, inv_p, inv_q, sample, width[:, None]], axis=1).tolist()
    for r in rows:
        pi, qi = (r[0], r[1], r[2]), (r[3], r[4], r[5], r[6])
        key = key_fmt.format(pi[0] * 10.0, pi[1] * 10.0, pi[2] * 10.0, *qi)
        out.append(
            Candidate(
                id=_candidate_id(mode, key, seen),
                mode=mode,
                width=r[17],
                object_in_gripper=Pose((r[7], r[8], r[9]), (r[10], r[11], r[12], r[13])),
                gripper_in_object=Pose(pi, qi),
                sample_point=(r[14], r[15], r[16]),
            )
        )
    return out


def _candidate_id(mode: GraspMode, key: str, seen: set[str]) -> str:
    """A short hash of the mode and the pose rounded to 0.1 mm / 1e-4 (`key`): stable for a seed."""
    base = f"{mode[0]}{hashlib.sha1(key.encode()).hexdigest()[:9]}"
    cid, n = base, 1
    while cid in seen:
        cid, n = f"{base}-{n}", n + 1
    seen.add(cid)
    return cid


# ---------------------------------------------------------------------------------------------
# candidates.json


def save_candidates(
    path: str | os.PathLike[str],
    candidates: list[Candidate] | tuple[Candidate, ...],
    *,
    object_path: str,
    gripper_name: str,
    scale: float,
    config: SamplerConfig | None = None,
) -> Path:
    """Write candidates.json atomically (:func:`pbss_engine.fileio.atomic_write_bytes`); returns the path."""
    p = Path(path)
    doc: dict[str, Any] = {
        "object": str(object_path),
        "gripper": gripper_name,
        "scale": float(scale),
        "counts": {m: sum(1 for c in candidates if c.mode == m) for m in GRASP_MODES},
        "candidates": [c.to_json() for c in candidates],
    }
    if config is not None:
        doc["config"] = config.to_json()
    atomic_write_bytes(p, json.dumps(doc, indent=1).encode())
    return p


@dataclass(frozen=True)
class CandidateFile:
    """What candidates.json holds."""

    object: str
    gripper: str
    scale: float
    candidates: tuple[Candidate, ...]
    config: SamplerConfig | None


def load_candidates(path: str | os.PathLike[str]) -> CandidateFile:
    p = Path(path)
    if not p.is_file():
        raise InputError(f"candidates file '{p}' does not exist: run  pbss sample OBJECT --out {p}  first")
    try:
        doc = json.loads(p.read_text())
        cands = tuple(Candidate.from_json(c) for c in doc["candidates"])
        return CandidateFile(
            object=str(doc["object"]),
            gripper=str(doc["gripper"]),
            scale=float(doc["scale"]),
            candidates=cands,
            config=SamplerConfig.from_json(doc["config"]) if "config" in doc else None,
        )
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as e:
        raise InputError(f"'{p}' is not a candidates file ({type(e).__name__}: {e})") from None
