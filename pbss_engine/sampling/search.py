"""The candidate search, end to end: mesh + hand → :class:`~pbss_engine.sampling.records.SampleResult`.

Cloud and local frames (:mod:`~pbss_engine.sampling.cloud`), then per chunk of samples two passes
per mode: pass 1 searches every (sample, orientation) group (:mod:`~pbss_engine.sampling.outer`,
:mod:`~pbss_engine.sampling.inner`); pass 2 turns each viable hand so that its closing axis is the
contacts' antipodal axis and searches again. The findings are placed, de-duplicated and made into
candidates.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from pbss_engine.gripper.registry import HandGeometry
from pbss_engine.progress import Reporter, Task, task
from pbss_engine.sampling.cloud import local_frames, surface_cloud
from pbss_engine.sampling.config import F32, F64, I64, GraspMode, SamplerConfig
from pbss_engine.sampling.hand import Hands, ModeGeometry, align_y, hands, mode_geometry, rotations
from pbss_engine.sampling.inner import inner_open, inner_points, samples_with_inner_room, search_inner
from pbss_engine.sampling.jit import kernel, kernels_cached
from pbss_engine.sampling.outer import outer_slabs, search_outer
from pbss_engine.sampling.records import Candidate, Found, SampleResult, make_candidates

# (sample, point) pairs ÷ 3 per chunk of pass 1: bounds its kernels' buffers (the candidates do not
# depend on it). At 1,500,000 the buffers were large enough that the allocator handed them back to
# the system after every chunk, and the page faults of fresh ones cost ~8 % of the sampling time
# (67,000 minor faults on the four benchmark objects; none at 600,000). Much smaller chunks pay
# the per-chunk Python and dispatch overhead instead (150,000: 1.3x slower).
CHUNK_PAIRS = 600_000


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


@dataclass(frozen=True)
class _Cloud:
    """The cloud and the samples, as every chunk of the search reads them (object frame, metres)."""

    homogeneous: F32  # (4, n) points
    normals: F32  # (n, 3)
    basis: F64  # (s, 3, 3) per sample, rows curvature axis, tangent, normal
    centres: F64  # (s, 3) the sample points
    to_basis: F32  # (s, 3, 4) object frame → each sample's basis

    @property
    def num_samples(self) -> int:
        return len(self.centres)


@dataclass
class _Findings:
    """Per mode, what pass 2 found, chunk after chunk: sample, hand axes (rows X, Y, Z, object frame)
    and the rest of :class:`~pbss_engine.sampling.records.Found`."""

    samples: list[I64] = field(default_factory=list)
    axes: list[F64] = field(default_factory=list)
    found: list[Found] = field(default_factory=list)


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
    to_basis = np.concatenate([basis, -np.einsum("sij,sj->si", basis, centres)[..., None]], axis=2)
    cloud = _Cloud(
        homogeneous=np.vstack([pts.T, np.ones(len(pts))]).astype(np.float32),
        normals=nrm.astype(np.float32),
        basis=basis,
        centres=centres,
        to_basis=to_basis.astype(np.float32),
    )
    geos = [mode_geometry(m, hand, config) for m in config.modes()]
    findings = {g.mode: _Findings() for g in geos}
    step = max(1, CHUNK_PAIRS // (3 * len(pts)))
    with task(reporter, "sampling grasp candidates", total=len(idx), unit="samples") as progress:
        _search_chunks(cloud, geos, findings, step=step, config=config, progress=progress)
    return _collect(geos, findings, centres, config, n_points=len(pts), n_samples=len(idx))


def _search_chunks(cloud: _Cloud, geos: list[ModeGeometry], findings: dict[GraspMode, _Findings], *, step: int,
                   config: SamplerConfig, progress: Task) -> None:
    """Both passes of the search over every chunk of ``step`` samples, into ``findings``."""
    rots = {g.mode: rotations(g.mode, config.num_orientations) for g in geos}
    for s0 in range(0, cloud.num_samples, step):
        smp = np.arange(s0, min(s0 + step, cloud.num_samples))
        # the cloud in each sample's basis, as transforms the kernels apply themselves
        bases = Hands(np.ascontiguousarray(cloud.to_basis[smp]), cloud.homogeneous)
        for g in geos:
            chunk = _outer_chunk if g.mode == "outer" else _inner_chunk
            gs, axes, f2 = chunk(cloud, smp, bases, rots[g.mode], geo=g, config=config)
            out = findings[g.mode]
            out.samples.append(gs[f2.group])
            out.axes.append(axes[f2.group])
            out.found.append(f2)
        progress.update(smp[-1] + 1)


def _outer_chunk(cloud: _Cloud, smp: I64, bases: Hands, rot: F64, *, geo: ModeGeometry,
                 config: SamplerConfig) -> tuple[I64, F64, Found]:
    """Outer grasps of the chunk's samples `smp`: (sample of each pass-2 group, its hand axes, what
    pass 2 found)."""
    gs = np.tile(smp, len(rot))
    axes = np.einsum("kij,sjl->ksil", rot, cloud.basis[smp]).reshape(-1, 3, 3)
    f1 = search_outer(outer_slabs(bases, rot), axes, cloud.normals, geo, config)
    # groups orientation-major; back to sample-major for pass 2
    f1 = f1.take(np.argsort((f1.group % len(smp)) * len(rot) + f1.group // len(smp)))
    # pass 2: turn each hand so its closing axis is the contacts' antipodal axis, search again
    refined = align_y(axes[f1.group], f1.axis)
    gs = gs[f1.group]
    points = hands(cloud.homogeneous, cloud.centres[gs], refined)
    return gs, refined, search_outer(points, refined, cloud.normals, geo, config)


def _inner_chunk(cloud: _Cloud, smp: I64, bases: Hands, rot: F64, *, geo: ModeGeometry,
                 config: SamplerConfig) -> tuple[I64, F64, Found]:
    """:func:`_outer_chunk` of inner grasps."""
    gs = np.repeat(smp[samples_with_inner_room(bases, geo)], len(rot))
    axes = np.einsum("kij,sjl->skil", rot, cloud.basis[gs[:: len(rot)]]).reshape(-1, 3, 3)
    has_gap = inner_open(cloud.homogeneous, cloud.centres[gs], axes, geo, config)
    gs, axes = gs[has_gap], axes[has_gap]
    pts = inner_points(cloud.homogeneous, cloud.centres[gs], axes, geo, config)
    f1 = search_inner(pts, axes, cloud.normals, geo, config, owner=gs)
    refined = align_y(axes[f1.group], f1.axis)
    gs = gs[f1.group]
    pts = inner_points(cloud.homogeneous, cloud.centres[gs], refined, geo, config)
    return gs, refined, search_inner(pts, refined, cloud.normals, geo, config, owner=gs)


def _collect(geos: list[ModeGeometry], findings: dict[GraspMode, _Findings], centres: F64,
             config: SamplerConfig, *, n_points: int, n_samples: int) -> SampleResult:
    """The candidates of every mode from the search's findings: placed, de-duplicated, made."""
    cands: list[Candidate] = []
    off_c: list[float] = []
    gpd_c: list[float] = []
    for g in geos:
        out = findings[g.mode]
        smp_f, axes_f = np.concatenate(out.samples), np.concatenate(out.axes)
        centre, depth, width, off_cen, gpd_cen, shift_x = (
            np.concatenate([getattr(f, name) for f in out.found])
            for name in ("centre", "depth", "width", "off_centre", "gpd_off_centre", "shift_x")
        )
        rot_obj = np.transpose(axes_f, (0, 2, 1))  # columns: g_ref axes in the object frame
        origin = (centres[smp_f] + shift_x[:, None] * axes_f[:, 0] + centre[:, None] * axes_f[:, 1]
                  - depth[:, None] * axes_f[:, 2])
        keep = dedup(origin, axes_f, config)
        cands.extend(make_candidates(g.mode, rot_obj[keep], origin[keep], width[keep], centres[smp_f[keep]]))
        off_c.extend(off_cen[keep].tolist())
        gpd_c.extend(gpd_cen[keep].tolist())
    return SampleResult(tuple(cands), n_points, n_samples, tuple(off_c), tuple(gpd_c))


def dedup(origin: F64, axes: F64, cfg: SamplerConfig) -> I64:
    """Indices of the poses kept (origin (n, 3) [m], hand axes (n, 3, 3) rows X, Y, Z): of any two
    within both tolerances (dedup_pos, dedup_angle_deg on the Y and Z axes), the later one goes."""
    if len(origin) < 2:
        return np.arange(len(origin))
    ang = np.deg2rad(cfg.dedup_angle_deg)
    feat = np.concatenate([origin / cfg.dedup_pos, axes[:, 1] / ang, axes[:, 2] / ang], axis=1)
    order = np.argsort(feat[:, 0], kind="stable")
    return np.flatnonzero(~near_pairs_drop(np.ascontiguousarray(feat[order]), order))


@kernel
def near_pairs_drop(feat, order):
    """Per pose, is it the later of some pair within 1 in every feature (Chebyshev distance ≤ 1, what
    ``cKDTree.query_pairs(1.0, p=inf)`` finds)? feat: (n, m) float64 scaled features sorted by its
    first column; order: (n,) the poses' original indices; the sweep stops at the first pose more
    than 1 further along. Returns (n,) bool indexed by original pose."""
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


def compile_kernels() -> bool | None:
    """Compile (or load) every sampler kernel now, so that no later run pays for it: a small
    mug sampled in both grasp modes for franka_hand's geometry (install.sh calls it; ~10 s on
    a fresh install, under a second when numba's cache holds them). Returns :func:`kernels_cached`."""
    from pbss_engine.gripper.registry import load_gripper
    from pbss_engine.mesh.demo import demo_mesh

    hand = load_gripper("franka_hand").geometry
    search_candidates(demo_mesh(), hand, SamplerConfig(num_samples=30, num_orientations=2, grasp_mode="both"))
    return kernels_cached()
