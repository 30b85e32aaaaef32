"""GPD-style grasp candidates, numpy and numba kernels: mesh + hand geometry → list of :class:`Candidate`.

The first pipeline stage. It ports the candidate search of GPD (atenpas/gpd) and adds inner grasps,
centring and de-duplication:

1. Sample the mesh surface (area-weighted) into points with outward normals; voxelise them
   (:mod:`~pbss_engine.sampling.cloud`).
2. At each sample point, a local frame from the normals within ``nn_radius``: M = Σ n nᵀ; the
   eigenvector of the largest eigenvalue is the surface normal, of the smallest the curvature axis.
3. Every (sample, orientation) pair is a *group*. Its neighbourhood is expressed in the hand frame
   (g_ref axes: X hand axis, Y closing axis, Z from the fingertips to the palm;
   :mod:`~pbss_engine.sampling.hand`). The points are binned along Y; per (group, bin) the highest
   point is all the collision test needs, because each finger is a column from its tip up to the
   palm and the palm a slab above the palm face. From these maxima the deepest collision-free
   insertion of every lateral placement follows at once.
4. Outer grasps (fingers open; :mod:`~pbss_engine.sampling.outer`): the middle free placement,
   pushed as deep as it stays free (GPD), then shifted along Y so both pads are equidistant from
   the points between them (centred). Inner grasps (fingers closed, inserted into an opening, pads
   level with the sample; :mod:`~pbss_engine.sampling.inner`): the closing axis is the wall's
   normal; the hand slides along X onto the widest chord (through a hole's axis) and is tested
   exactly, point by point, against the fingers' outline grown by a rounded clearance.
5. Pass 2 turns each viable hand so its closing axis is the contacts' antipodal axis and searches
   again; the findings are placed, de-duplicated and made into candidates
   (:mod:`~pbss_engine.sampling.search`, :mod:`~pbss_engine.sampling.records`).

The per-point loops are single-threaded numba kernels (:mod:`~pbss_engine.sampling.jit`,
``*_kernels`` modules; compiled on first use and cached in __pycache__): the groups' points are
transformed on the fly and reduced into per-(group, bin) maxima, the points near the extremes
picked in a second pass, the contact tests run over those. No (groups, points) arrays are built.
The kernels keep numpy's float32 arithmetic (thresholds rounded to float32, as numpy compares a
float32 array with a Python float), its point order in every sum, and the fused multiply-adds of
OpenBLAS's sgemm for the hand transforms, so the candidates are the numpy implementation's bit for
bit (checked on EGAD and the test shapes); each kernel has a numpy reference test.

Frames: the hand pose in the object is ``gripper_in_object`` (g_ref → object); the physics stage
uses its inverse, ``object_in_gripper``. Quaternions are wxyz. candidates.json:
:mod:`pbss_engine.io.candidates`.
"""

from pbss_engine.sampling.cloud import local_frames, surface_cloud
from pbss_engine.sampling.config import GRASP_MODES, MODE_REQUESTS, GraspMode, ModeRequest, SamplerConfig
from pbss_engine.sampling.jit import kernels_cached
from pbss_engine.sampling.records import Candidate, SampleResult
from pbss_engine.sampling.search import compile_kernels, sample_candidates, search_candidates

__all__ = [
    "GRASP_MODES",
    "MODE_REQUESTS",
    "Candidate",
    "GraspMode",
    "ModeRequest",
    "SampleResult",
    "SamplerConfig",
    "compile_kernels",
    "kernels_cached",
    "local_frames",
    "sample_candidates",
    "search_candidates",
    "surface_cloud",
]
