"""An object's mass, centre of mass and inertia: from the closed solid, the hole-capped solid of an
open mesh, or a given mass; and whether they can be trusted.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import trimesh

from pbss_engine.errors import MeshError
from pbss_engine.mesh.load import ObjectMesh


@dataclass(frozen=True)
class MassProperties:
    mass: float  # kg
    com: tuple[float, float, float]  # m, mesh frame
    inertia: tuple[float, ...]  # full 3x3 about the COM, row-major [kg m²]
    volume: float  # m³
    method: str = "mesh"  # see MASS_METHODS


# How an object's mass properties were obtained (run.json's object.mass_method):
MASS_METHODS = {
    "mesh": "the watertight mesh, at the density",
    "capped": "the mesh with every hole capped (a fan per boundary loop), at the density",
    "hull": "the convex hull, at the density (a mesh whose capped volume is not positive)",
    "shell": "the surface as a thin shell of the given mass (an open surface without thickness)",
}
# a mesh whose holes need more cap than this share of its surface is an open surface: no volume to trust
CAP_TRUST_FRACTION = 0.05


def cap_holes(mesh: trimesh.Trimesh) -> tuple[trimesh.Trimesh, float]:
    """The mesh with every boundary loop closed by a fan of triangles around the loop's centroid,
    oriented as the faces beside it, and the caps' net area [m²].

    The mass integrals (divergence theorem) of the capped surface are those of the solid its walls
    enclose: where caps overlap with opposite orientations (the two rims of a cup wall with its lip
    missing) they cancel, leaving the lip. A crack or T-junction has a loop of zero area. The net
    area counts what the caps really add: the vector areas of loops in one plane (within 1 % of the
    mesh's extent) are summed before their lengths are, so a cup's two rim loops add its lip.
    """
    faces = np.asarray(mesh.faces)
    if len(faces) == 0:
        return mesh.copy(), 0.0
    directed = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    key = np.sort(directed, axis=1)
    _, inverse, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    boundary = directed[counts[inverse.ravel()] == 1]
    if len(boundary) == 0:
        return mesh.copy(), 0.0
    import scipy.sparse
    from scipy.sparse.csgraph import connected_components

    verts = np.asarray(mesh.vertices, float)
    nv = len(verts)
    graph = scipy.sparse.coo_matrix((np.ones(len(boundary)), (boundary[:, 0], boundary[:, 1])), shape=(nv, nv))
    _, label = connected_components(graph, directed=False)
    loops = np.unique(label[boundary[:, 0]])
    centroids = np.array([verts[np.unique(boundary[label[boundary[:, 0]] == lp])].mean(axis=0) for lp in loops])
    centre_index = nv + np.searchsorted(loops, label[boundary[:, 0]])
    cap = np.column_stack([boundary[:, 1], boundary[:, 0], centre_index])  # reversed: the cap's normal points out
    all_verts = np.vstack([verts, centroids])
    tri = all_verts[cap]
    vector = 0.5 * np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    loop_of = np.searchsorted(loops, label[boundary[:, 0]])
    areas = np.zeros((len(loops), 3))
    np.add.at(areas, loop_of, vector)
    net = _net_area(areas, centroids, mesh) * (1.0 - _covered_fraction(tri, mesh))
    return trimesh.Trimesh(all_verts, np.vstack([faces, cap]), process=False), net


def _covered_fraction(cap: np.ndarray, mesh: trimesh.Trimesh, samples: int = 256) -> float:
    """Area-weighted share of the cap triangles (k, 3, 3) that lies on the mesh's own faces already
    (a hole that hole-filling closed twice, a T-junction): those caps invent no surface."""
    area = 0.5 * np.linalg.norm(np.cross(cap[:, 1] - cap[:, 0], cap[:, 2] - cap[:, 0]), axis=1)
    if not area.sum() > 0:
        return 1.0
    rng = np.random.default_rng(0)
    pick = rng.choice(len(cap), size=samples, p=area / area.sum())
    u, v = rng.random(samples), rng.random(samples)
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    c = cap[pick]
    pts = c[:, 0] + u[:, None] * (c[:, 1] - c[:, 0]) + v[:, None] * (c[:, 2] - c[:, 0])
    tri = np.asarray(mesh.triangles, float)
    tol = 1e-3 * float(np.max(mesh.extents))
    lo, hi = pts.min(axis=0) - tol, pts.max(axis=0) + tol
    tri = tri[((tri.max(axis=1) >= lo) & (tri.min(axis=1) <= hi)).all(axis=1)]  # faces near the caps only
    covered = np.zeros(samples, bool)
    for start in range(0, len(tri), 4096):
        t = tri[start : start + 4096]
        e0, e1 = t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]
        n = np.cross(e0, e1)
        nn = np.linalg.norm(n, axis=1)
        ok = nn > 0
        t, e0, e1, n, nn = t[ok], e0[ok], e1[ok], n[ok] / nn[ok, None], nn[ok]
        d = pts[:, None, :] - t[None, :, 0]  # (p, f, 3)
        near = np.abs(np.einsum("pfi,fi->pf", d, n)) < tol
        # barycentric coordinates of the point projected into each face
        d00, d01, d11 = (e0 * e0).sum(1), (e0 * e1).sum(1), (e1 * e1).sum(1)
        d20, d21 = np.einsum("pfi,fi->pf", d, e0), np.einsum("pfi,fi->pf", d, e1)
        den = d00 * d11 - d01 * d01
        b1 = (d11 * d20 - d01 * d21) / den
        b2 = (d00 * d21 - d01 * d20) / den
        inside = (b1 >= -1e-9) & (b2 >= -1e-9) & (b1 + b2 <= 1 + 1e-9)
        covered |= (near & inside).any(axis=1)
    return float(covered.mean())


def _net_area(areas: np.ndarray, centroids: np.ndarray, mesh: trimesh.Trimesh) -> float:
    """Σ over groups of coplanar loops of |Σ vector areas|: (k, 3) vector areas, (k, 3) centroids."""
    size = np.linalg.norm(areas, axis=1)
    tol = 0.01 * float(np.max(mesh.extents))
    group = -np.ones(len(areas), int)
    for i in np.argsort(-size):
        if group[i] >= 0:
            continue
        group[i] = i
        if size[i] == 0:
            continue
        n = areas[i] / size[i]
        for j in np.flatnonzero(group < 0):
            if size[j] > 0 and abs(float(n @ areas[j])) > 0.99 * size[j] and abs(float(n @ (centroids[j] - centroids[i]))) < tol:
                group[j] = i
    return float(sum(np.linalg.norm(areas[group == g].sum(axis=0)) for g in np.unique(group)))


def _shell_properties(mesh: trimesh.Trimesh, mass: float) -> MassProperties:
    """A thin shell of ``mass`` spread over the surface by area: COM and inertia about it."""
    tri = np.asarray(mesh.triangles, float)
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    total = float(area.sum())
    com = (area[:, None] * tri.mean(axis=1)).sum(axis=0) / total
    t = tri - com
    s = t.sum(axis=1)
    # ∫ x xᵀ dA over a triangle = A/12 (Σ vᵢ vᵢᵀ + s sᵀ), s = Σ vᵢ
    second = np.einsum("n,nij->ij", area / 12.0, np.einsum("nvi,nvj->nij", t, t) + np.einsum("ni,nj->nij", s, s))
    second *= mass / total
    inertia = np.trace(second) * np.eye(3) - second
    return MassProperties(mass, tuple(float(x) for x in com), tuple(float(x) for x in inertia.ravel()),  # type: ignore[arg-type]
                          0.0, "shell")


def _solid_properties(solid: trimesh.Trimesh, density: float, method: str) -> MassProperties:
    solid = solid.copy()
    solid.density = density
    return MassProperties(
        mass=float(solid.mass),
        com=tuple(float(x) for x in solid.center_mass),  # type: ignore[arg-type]
        inertia=tuple(float(x) for x in np.asarray(solid.moment_inertia).ravel()),
        volume=float(solid.volume),
        method=method,
    )


def mass_trust(obj: ObjectMesh) -> tuple[str, float]:
    """How the mass of ``obj`` can be measured from its mesh: ("mesh" | "capped" | "hull", cap
    fraction), or ("open", cap fraction) for an open surface without thickness (untrusted)."""
    if obj.watertight and obj.mesh.volume > 0:
        return "mesh", 0.0
    capped, cap_area = cap_holes(obj.mesh)
    fraction = cap_area / max(float(obj.mesh.area), 1e-300)
    if fraction > CAP_TRUST_FRACTION:
        return "open", fraction
    return ("capped" if abs(float(capped.volume)) > 0 else "hull"), fraction


def mass_properties(obj: ObjectMesh, density: float, *, mass: float | None = None,
                    density_given: bool = False) -> MassProperties:
    """Mass, COM and inertia of ``obj`` at ``density`` [kg/m³], or of the given ``mass`` [kg]
    (COM and inertia of the same solid, inertia scaled by mass ratio).

    A watertight mesh is integrated as it is; another one with its holes capped
    (:func:`cap_holes`), which recovers thin walls, open tops and cracks. An open surface without
    thickness (caps over :data:`CAP_TRUST_FRACTION` of its surface) has no volume to trust: with
    ``mass`` it is a thin shell of that mass; with ``density_given`` (the user's explicit density)
    its capped solid is used; otherwise :class:`MeshError`.
    """
    how, fraction = mass_trust(obj)
    if how == "mesh":
        props = _solid_properties(obj.mesh, density, "mesh")
    elif how == "open" and mass is not None:
        return _shell_properties(obj.mesh, mass)
    elif how == "open" and not density_given:
        raise MeshError(mass_refusal(obj, fraction))
    elif how == "hull":
        props = _solid_properties(obj.mesh.convex_hull, density, "hull")
    else:
        capped, _ = cap_holes(obj.mesh)
        if capped.volume < 0:
            capped.invert()
        props = _solid_properties(capped, density, "capped")
    if mass is None:
        return props
    k = mass / props.mass
    return replace(props, mass=float(mass), inertia=tuple(float(x) * k for x in props.inertia))


def mass_refusal(obj: ObjectMesh, fraction: float) -> str:
    return (f"'{Path(obj.path).name}' is an open surface without thickness (closing its holes adds "
            f"{100 * fraction:.0f} % of its surface), so its mass cannot be measured from the mesh: pass "
            "--mass KG (what the object weighs; inertia from the surface as a thin shell), or --density KG_M3 "
            "to treat it as the solid its surface encloses")
