"""The object's point cloud and GPD's local frames: area-weighted surface samples with outward normals,
voxelised (:func:`surface_cloud`), and per sample point the surface normal and curvature axis from
the normals around it (:func:`local_frames`). Object frame, metres."""

from __future__ import annotations

import itertools

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from pbss_engine.sampling.config import F64, I64
from pbss_engine.sampling.jit import kernel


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
    return vp, nrm[nearest_per_voxel(d2, inv, len(cnt))]


@kernel
def nearest_per_voxel(d2, voxel_of, n_voxels):
    """Per voxel, the sample of least d2 (ties: the first), as a stable sort by (voxel, d2) picks.

    d2: (m,) float64 squared distance [m²] of each sample to its voxel's centroid; voxel_of: (m,)
    int64 the voxel of each sample, in [0, n_voxels). Returns (n_voxels,) int64 sample indices
    (−1 for a voxel without samples)."""
    best = np.full(n_voxels, -1, np.int64)
    for i in range(d2.shape[0]):
        v = voxel_of[i]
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
    mm, mean_n = normal_moments(np.ascontiguousarray(normals), flat, counts)
    _, vec = np.linalg.eigh(mm)
    normal = vec[:, :, 2]
    sign = np.where(np.einsum("ki,ki->k", normal, mean_n) < 0.0, -1.0, 1.0)
    return normal * sign[:, None], vec[:, :, 0]


@kernel
def normal_moments(normals, flat, counts):
    """Per sample, the second moment M = Σ n nᵀ (s, 3, 3) and the sum Σ n (s, 3) of its neighbours'
    unit normals (object frame), summed in the order np.bincount sums them.

    normals: (n, 3) float64 the cloud's normals; flat: the neighbours' indices into normals, sample
    after sample; counts: (s,) int64 how many of flat belong to each sample."""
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
