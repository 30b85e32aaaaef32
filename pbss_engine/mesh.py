"""Objects: load OBJ/STL/PLY/OFF/GLB, infer units, repair, physical properties, cached convex decomposition.

The object's frame is always the mesh file's own frame after scaling: a pose means the same in
every file PBSS writes.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import re
import time
import warnings
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Literal, get_args

import numpy as np
import trimesh

from pbss_engine.cache import key_lock, manifest_bytes, npz_bytes, read_manifest, verify
from pbss_engine.errors import ConfigError, MeshError, MissingDependencyError
from pbss_engine.fileio import atomic_write_bytes
from pbss_engine.progress import Reporter, task

log = logging.getLogger(__name__)

MESH_SUFFIXES = (".obj", ".stl", ".ply", ".off", ".glb")
MM_THRESHOLD = 2.0  # a largest extent above this many units cannot be metres for a graspable object
MIN_EXTENT = 0.001  # m: a graspable object's largest extent lies in [MIN_EXTENT, MAX_EXTENT]
MAX_EXTENT = 2.0  # m
FLAT_RATIO = 1e-5  # thinner than this × its largest extent along every direction: no volume
DEBRIS_FRACTION = 0.01  # disconnected pieces with less surface than this × the largest body's are debris
UNIT_SCALES: tuple[tuple[str, float], ...] = (
    ("metres", 1.0), ("centimetres", 0.01), ("millimetres", 0.001), ("inches", 0.0254),
)

# What to do with a mesh file of several disconnected bodies (debris is never counted):
# refuse it, keep the largest body, or keep them all as one rigid object.
BodiesPolicy = Literal["refuse", "largest", "merge"]
BODIES_POLICIES: tuple[str, ...] = get_args(BodiesPolicy)


@dataclass(frozen=True)
class Material:
    """Density [kg/m³] and the pad–object sliding friction coefficient."""

    density: float
    friction: float
    note: str = ""


# Defaults are for the paper's setting: EGAD objects 3D-printed in PLA and grasped with rubber-ish
# pads. 20 % infill PLA with walls weighs ~350-450 kg/m³ (solid PLA is 1240); rubber on PLA
# measures 0.6-0.9. Both change labels (mass alone moves about a third of outcomes), so the
# choice is explicit and saved with every run.
MATERIALS: dict[str, Material] = {
    "pla_printed": Material(400.0, 0.7, "3D-printed PLA, ~20 % infill (default)"),
    "pla_solid": Material(1240.0, 0.6, "solid PLA"),
    "abs": Material(1050.0, 0.5, "moulded ABS plastic"),
    "wood": Material(600.0, 0.5, "dry hardwood"),
    "aluminium": Material(2700.0, 0.4, "bare aluminium"),
    "foam": Material(30.0, 0.9, "polyurethane foam"),
    "cardboard": Material(150.0, 0.6, "thin-walled box, light (the ~10 g EGAD case)"),
}
DEFAULT_MATERIAL = "pla_printed"


@dataclass(frozen=True)
class ObjectMesh:
    """A loaded object: the mesh in metres (mesh-file frame) and how it was obtained."""

    path: str
    mesh: trimesh.Trimesh
    scale: float  # multiply file units by this to get metres
    scale_reason: str
    digest: str  # sha256 of the file's bytes
    watertight: bool
    fit_factor: float = 1.0  # the EGAD-style fit's factor on top of the units (1.0 without a fit)

    @property
    def extents(self) -> np.ndarray:
        return np.asarray(self.mesh.extents)


def _check_mesh_path(path: Path) -> None:
    if not path.exists():
        raise MeshError(f"object file '{path}' does not exist: give the path to an OBJ or STL mesh")
    if path.is_dir():
        raise MeshError(f"object '{path}' is a folder: give the path to an OBJ or STL mesh")
    if path.suffix.lower() not in MESH_SUFFIXES:
        raise MeshError(
            f"object '{path}' is not a mesh file ({path.suffix or 'no suffix'}): "
            f"use one of {', '.join(MESH_SUFFIXES)}"
        )
    try:
        with open(path, "rb") as f:
            f.read(1)
    except OSError as e:
        raise MeshError(f"cannot read object file '{path}' ({e.strerror or e}): check its permissions") from None


def _check_bodies_policy(bodies: str) -> None:
    if bodies not in BODIES_POLICIES:
        raise ConfigError(f"bodies must be one of {', '.join(BODIES_POLICIES)}, got {bodies!r}")


def _check_scale(scale: float | None) -> None:
    if scale is not None and not (scale > 0.0 and np.isfinite(scale)):
        raise ConfigError(f"--scale must be a positive number (file units to metres, e.g. 0.001 for mm), got {scale}")


def file_digest(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


# Python modules trimesh imports only for some files, and the packages that provide them: Pillow
# for textures (PLY, and OBJ/GLB materials), charset-normalizer for text that is not UTF-8.
PACKAGE_OF_MODULE = {"PIL": "pillow", "charset_normalizer": "charset-normalizer"}


def _missing_library(e: ImportError, p: Path, doing: str) -> MissingDependencyError:
    """A library trimesh needs for this file is not installed: say which, never "bad file"."""
    found = re.search(r"named '([\w.]+)'|import of ([\w.]+) halted", str(e))
    module = (e.name or (found and (found[1] or found[2])) or "an unknown module").split(".")[0]
    package = PACKAGE_OF_MODULE.get(module, module.replace("_", "-"))
    return MissingDependencyError(package, f"{doing} '{p.name}'", extra="")


def _read_mesh(p: Path) -> trimesh.Trimesh:
    """The file's triangles as trimesh reads them, unprocessed (NaN vertices still in)."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            loaded = trimesh.load(p, force="mesh", process=False)
    except ImportError as e:  # a library trimesh imports only for some files: not the file's fault
        raise _missing_library(e, p, "reading") from None
    except Exception as e:  # trimesh's parsers raise anything from ValueError to IndexError
        msg = str(e).splitlines()[0][:200] if str(e) else ""
        kind = p.suffix.lstrip(".").upper() or "mesh"
        raise MeshError(
            f"cannot read '{p}' as a mesh ({type(e).__name__}{': ' + msg if msg else ''}): "
            f"is it a valid {kind} file? re-export it from your CAD tool"
        ) from None
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        what = "is empty" if p.stat().st_size == 0 else f"is not a mesh or not a {p.suffix.lstrip('.').upper()} file"
        raise MeshError(f"'{p}' holds no triangles (the file {what}): export the object as a non-empty OBJ or STL")
    return loaded


def _weld_seams(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """The mesh with its seams closed: vertices that differ only in their texture coordinates or
    normals (a textured OBJ/GLB/PLY repeats a vertex on every UV seam) merged by position.

    Seams make a closed surface look open (its volume would come from the convex hull) and CoACD
    crashes on them. A mesh without seams is returned as it is (its results do not change).
    """
    geo = trimesh.Trimesh(np.asarray(mesh.vertices), np.asarray(mesh.faces), process=True)
    return geo if len(geo.vertices) < len(mesh.vertices) else mesh


def _check_finite(mesh: trimesh.Trimesh, p: Path) -> None:
    v = np.asarray(mesh.vertices)
    bad = ~np.isfinite(v).all(axis=1)
    if bad.any():
        raise MeshError(
            f"'{p}' has {int(bad.sum())} vertices with NaN or infinite coordinates "
            f"(first: vertex {int(np.argmax(bad)) + 1}): repair or re-export the mesh"
        )
    if np.abs(v).max(initial=0.0) > 1e12:
        raise MeshError(f"'{p}' has coordinates as large as {np.abs(v).max():.3g}: repair or re-export the mesh")


def _check_not_degenerate(mesh: trimesh.Trimesh, p: Path) -> None:
    """Refuse meshes without volume: no triangles, one point, a line or a plane."""
    if len(mesh.faces) == 0:
        raise MeshError(f"'{p}' holds no triangles: export the object as a non-empty OBJ or STL")
    pts = np.asarray(mesh.vertices)[np.unique(mesh.faces)]
    ext = float(np.ptp(pts, axis=0).max())
    if not ext > 0.0:
        raise MeshError(f"'{p}' is degenerate: all its vertices are one point; check the export")
    centred = pts - pts.mean(axis=0)
    _, axes = np.linalg.eigh(centred.T @ centred)
    spans = np.sort(np.ptp(centred @ axes, axis=0))[::-1]  # extents along the principal axes, largest first
    if spans[1] <= FLAT_RATIO * ext:
        raise MeshError(f"'{p}' is degenerate: all its vertices lie on one line, so it has no volume; "
                        "export the object as a closed solid")
    if spans[2] <= FLAT_RATIO * ext or not float(mesh.area) > 0.0:
        raise MeshError(
            f"'{p}' is flat: all its vertices lie in one plane (thickness {spans[2]:.3g} of a {ext:.4g} extent), "
            "so it has no volume to simulate; export the object as a closed solid"
        )


def _select_bodies(mesh: trimesh.Trimesh, bodies: str, p: Path, notes: list[str]) -> tuple[trimesh.Trimesh, str]:
    """Apply the ``bodies`` policy; returns the mesh to use and a tag ("" when the file is used whole).

    Bodies are the connected pieces of the surface (vertices merged by position, so texture seams
    do not split it); pieces with < DEBRIS_FRACTION of the largest body's area are debris: they
    are never counted, and kept with the mesh unless only the largest body is kept.
    """
    geo = trimesh.Trimesh(np.asarray(mesh.vertices), np.asarray(mesh.faces), process=True)
    parts = geo.split(only_watertight=False)
    if len(parts) <= 1:
        return mesh, ""
    areas = np.array([float(c.area) for c in parts])
    order = np.argsort(-areas, kind="stable")
    parts = [parts[i] for i in order]
    areas = areas[order]
    if not areas[0] > 0.0:
        return mesh, ""
    significant = areas >= DEBRIS_FRACTION * areas[0]
    n_bodies, n_debris = int(significant.sum()), int((~significant).sum())
    if n_bodies > 1 and bodies == "refuse":
        second = 100.0 * areas[1] / areas[0]
        raise MeshError(
            f"'{p}' holds {n_bodies} disconnected bodies (the second has {second:.3g} % of the largest's surface) "
            "but PBSS simulates one rigid object: pass --bodies largest (keep the largest) or --bodies merge "
            "(all as one rigid object), or set \"bodies\" in the config"
        )
    if n_debris:
        notes.append(
            f"{p.name}: {n_debris} tiny disconnected piece(s) (< {DEBRIS_FRACTION:.0%} of the largest body's "
            f"surface) {'dropped' if bodies == 'largest' else 'not counted as bodies, kept with the object'}"
        )
    if bodies != "largest":
        if n_bodies > 1:
            notes.append(f"{p.name}: {n_bodies} disconnected bodies kept as one rigid object (bodies = merge)")
        return mesh, ""
    if n_bodies > 1:
        notes.append(f"{p.name}: kept the largest of {n_bodies} disconnected bodies (bodies = largest)")
    return parts[0], f"bodies=largest:{len(parts)}"


def _units(ext: float, scale: float | None) -> tuple[float, str]:
    if scale is not None:
        return float(scale), f"--scale {scale:g}"
    if ext > MM_THRESHOLD:
        return 0.001, f"largest extent {ext:.4g} units > {MM_THRESHOLD}: read as millimetres"
    return 1.0, f"largest extent {ext:.4g} units: read as metres"


def _size_text(metres: float) -> str:
    if metres >= 1.0:
        return f"{metres:.4g} m"
    if metres >= 0.001:
        return f"{metres * 1000:.4g} mm"
    return f"{metres * 1e6:.4g} µm"


def _check_plausible_size(p: Path, ext: float, factor: float, scale: float | None) -> None:
    """A largest extent outside [MIN_EXTENT, MAX_EXTENT] means the units are wrong."""
    size = ext * factor
    if MIN_EXTENT <= size <= MAX_EXTENT:
        return
    fits = [(name, s) for name, s in UNIT_SCALES if MIN_EXTENT <= ext * s <= MAX_EXTENT and s != factor]
    fits.sort(key=lambda ns: abs(np.log(ext * ns[1] / 0.1)))  # closest to a 10 cm object first
    if fits:
        name, s = fits[0]
        hint = f"if the file is in {name} pass --scale {s:g}"
    else:
        hint = f"pass --scale with its unit in metres (e.g. --scale {0.1 / ext:.3g} makes it 10 cm)"
    how = f"with --scale {scale:g}" if scale is not None else ("read as millimetres" if factor == 0.001 else "read as metres")
    raise MeshError(
        f"'{p}' would be {_size_text(size)} across {how} (largest extent {ext:.4g} units), outside the "
        f"{_size_text(MIN_EXTENT)} to {_size_text(MAX_EXTENT)} of a graspable object: {hint}, "
        "or pass --fit to size it to the gripper"
    )


def load_mesh(
    path: str | os.PathLike[str],
    *,
    scale: float | None = None,
    fit_opening: float | None = None,
    bodies: BodiesPolicy = "refuse",
) -> ObjectMesh:
    """Load a mesh, in metres, in its file's own frame.

    scale: file units → metres; wins over inference. Without it, a largest extent above 2 units
    means millimetres (×0.001), otherwise metres. Either way the object must measure 1 mm to 2 m.
    fit_opening: EGAD-style fit to a gripper [m]: after units, rescale so the largest extent
    equals the opening, then shrink if needed so the smallest extent is ≤ 0.8 × opening.
    bodies: a file of several disconnected bodies is refused, reduced to its largest body, or
    kept whole as one rigid object ("refuse", "largest", "merge"); tiny debris never counts.

    Unusable files raise MeshError (ConfigError for a bad ``scale``/``bodies``); warnings are
    logged only once the mesh has passed every check.
    """
    p = Path(path)
    _check_mesh_path(p)
    _check_bodies_policy(bodies)
    _check_scale(scale)
    raw = _read_mesh(p)
    _check_finite(raw, p)
    raw.process()
    raw = _weld_seams(raw)
    _check_not_degenerate(raw, p)
    notes: list[str] = []
    mesh, body_tag = _select_bodies(raw, bodies, p, notes)
    ext = float(mesh.extents.max())
    factor, reason = _units(ext, scale)
    fit = 1.0
    if fit_opening is None:
        _check_plausible_size(p, ext, factor, scale)
    else:
        e_m = np.sort(mesh.extents * factor)
        s = fit_opening / e_m[-1]
        if e_m[0] * s > 0.8 * fit_opening:
            s = 0.8 * fit_opening / e_m[0]
        factor *= s
        fit = s
        reason += f"; fitted to a {fit_opening * 1000:.1f} mm opening (EGAD-style)"
    mesh = mesh.copy()
    mesh.apply_scale(factor)
    try:
        _repair(mesh)
    except ImportError as e:  # trimesh's repair needs networkx
        raise _missing_library(e, p, "repairing") from None
    if not mesh.is_watertight:
        notes.append(f"{p.name} is not watertight: its mass, COM and inertia come from the mesh with its holes "
                     "capped (see run.json's object.mass_method)")
    for note in notes:
        log.warning("%s", note)
    digest = file_digest(p)
    if body_tag:  # not the whole file: caches keyed by the digest must not mix the two
        digest = hashlib.sha256(f"{digest}|{body_tag}".encode()).hexdigest()
    return ObjectMesh(
        path=str(p.resolve()),
        mesh=mesh,
        scale=factor,
        scale_reason=reason,
        digest=digest,
        watertight=bool(mesh.is_watertight),
        fit_factor=float(fit),
    )


def min_width(mesh: trimesh.Trimesh) -> float:
    """The narrowest width of the mesh's convex hull over directions [mesh units].

    Exact where the narrowest width lies across a hull face (face–vertex); edge–edge widths are
    checked too for hulls of up to 300 edges. Never more than the smallest axis-aligned extent.
    """
    best = float(np.min(mesh.extents))
    try:
        hull = mesh.convex_hull
    except Exception:  # qhull refuses degenerate point sets: keep the extent bound
        return best
    v = np.asarray(hull.vertices, float)
    dirs = [np.asarray(hull.face_normals, float)]
    edges = np.asarray(hull.edges_unique)
    if 0 < len(edges) <= 300:
        e = v[edges[:, 1]] - v[edges[:, 0]]
        i, j = np.triu_indices(len(e), k=1)
        c = np.cross(e[i], e[j])
        n = np.linalg.norm(c, axis=1)
        ok = n > 1e-12 * max(1.0, float(np.abs(v).max())) ** 2
        dirs.append(c[ok] / n[ok, None])
    d = np.concatenate(dirs)
    for start in range(0, len(d), 512):
        proj = v @ d[start : start + 512].T
        best = min(best, float(np.ptp(proj, axis=0).min()))
    return best


def check_fits_gripper(obj: ObjectMesh, opening: float, *, gripper: str = "the gripper", why: str = "",
                       more: str = "") -> ObjectMesh:
    """``obj`` itself, or MeshError when it is wider than the opening [m] in every direction.
    ``why`` and ``more``: what led to the check and further fixes, joined into the message."""
    if float(np.min(obj.extents)) <= opening:
        return obj  # fits across its thinnest axis: nothing to measure
    width = min_width(obj.mesh)
    if width > opening:
        raise MeshError(
            f"'{Path(obj.path).name}' is too large for {gripper}: {why}it is at least {width * 1000:.1f} mm wide in "
            f"every direction but the gripper opens {opening * 1000:.1f} mm: pass --fit to scale it to the "
            f"gripper, check --scale, or choose a gripper with a wider opening{more}"
        )
    return obj


def _repair(mesh: trimesh.Trimesh) -> None:
    mesh.merge_vertices()
    mesh.update_faces(mesh.nondegenerate_faces())
    mesh.update_faces(mesh.unique_faces())
    mesh.remove_unreferenced_vertices()
    trimesh.repair.fix_normals(mesh)
    if not mesh.is_watertight:
        trimesh.repair.fill_holes(mesh)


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


# ---------------------------------------------------------------------------------------------
# Convex decomposition


DECOMPOSERS = ("coacd", "vhacd")
_VHACD_FIELDS = ("method", "vhacd_resolution", "vhacd_error")
_COACD_FIELDS = ("threshold", "preprocess_mode", "resolution", "preprocess_resolution", "mcts_nodes",
                 "mcts_iterations", "mcts_max_depth", "seed")


@dataclass(frozen=True)
class DecompositionConfig:
    """CoACD parameters (see coacd.run_coacd); at most ``max_convex_hull`` hulls.

    ``resolution`` is CoACD's surface sampling for its concavity metric (its ``resolution``),
    ``preprocess_resolution`` the voxel grid of its manifold preprocessing (used when
    ``preprocess_mode`` is "on", or "auto" and the mesh is not manifold). Before CoACD:
    ``simplify_faces`` > 0 decimates the input to about that many triangles (quadric decimation)
    when it has more; ``convex_ratio`` > 0 skips CoACD for a watertight object whose volume is at
    least that fraction of its convex hull's (nearly convex: the hull, decimated to
    ``max_ch_vertex`` vertices when ``decimate``, is its one part).

    ``method`` "vhacd" decomposes with V-HACD 4 (voxels; the optional ``vhacdx`` package) instead
    of CoACD: ``vhacd_resolution`` voxels, split until a part's hull exceeds it by less than
    ``vhacd_error`` percent of volume, at most ``max_convex_hull`` parts of ``max_ch_vertex``
    vertices. CoACD's own options (threshold, MCTS, resolutions) then do not apply.
    """

    threshold: float = 0.05  # 0.08 + convex_ratio 0.98 is 1.5x faster, measured opt-in: docs/benchmarks.md
    max_convex_hull: int = 150
    preprocess_mode: str = "auto"
    resolution: int = 50
    preprocess_resolution: int = 50
    mcts_nodes: int = 20
    mcts_iterations: int = 100
    mcts_max_depth: int = 2
    max_ch_vertex: int = 64
    decimate: bool = True
    seed: int = 0
    simplify_faces: int = 0
    convex_ratio: float = 0.0
    method: str = "coacd"
    vhacd_resolution: int = 100_000
    vhacd_error: float = 1.0

    def __post_init__(self) -> None:
        if self.method not in DECOMPOSERS:
            raise ConfigError(f"decomposition.method must be one of {', '.join(DECOMPOSERS)}, got '{self.method}'")
        if not 10_000 <= self.vhacd_resolution <= 64_000_000:
            raise ConfigError(f"decomposition.vhacd_resolution must lie in [10000, 64000000] voxels, "
                              f"got {self.vhacd_resolution}")
        if not 0.001 <= self.vhacd_error <= 50.0:
            raise ConfigError(f"decomposition.vhacd_error must lie in [0.001, 50] percent, got {self.vhacd_error}")
        if not 0.01 <= self.threshold <= 1.0:
            raise ConfigError(f"decomposition.threshold must lie in [0.01, 1], got {self.threshold}")
        if not 1 <= self.max_convex_hull <= 1000:
            raise ConfigError(f"decomposition.max_convex_hull must lie in [1, 1000], got {self.max_convex_hull}")
        if self.preprocess_mode not in ("auto", "on", "off"):
            raise ConfigError(f"decomposition.preprocess_mode must be auto, on or off, got '{self.preprocess_mode}'")
        if not 0.0 <= self.convex_ratio <= 1.0:
            raise ConfigError(f"decomposition.convex_ratio must lie in [0, 1] (0: always run CoACD), "
                              f"got {self.convex_ratio}")
        if self.simplify_faces and self.simplify_faces < 100:
            raise ConfigError(f"decomposition.simplify_faces must be 0 (off) or ≥ 100, got {self.simplify_faces}")
        for name, low in (("resolution", 1), ("preprocess_resolution", 1), ("mcts_nodes", 1), ("mcts_iterations", 1), ("mcts_max_depth", 1),
                          ("max_ch_vertex", 4), ("seed", 0)):
            if getattr(self, name) < low:
                raise ConfigError(f"decomposition.{name} must be ≥ {low}, got {getattr(self, name)}")


@dataclass(frozen=True)
class Decomposition:
    hulls: list[tuple[np.ndarray, np.ndarray]] = field(repr=False)  # (vertices (n,3) m, faces (k,3))
    cache_file: str = ""
    cached: bool = False
    seconds: float = 0.0  # this call's time: CoACD, or reading the cache
    coacd_seconds: float = 0.0  # what CoACD took when the entry was built (0: unknown)

    @property
    def volume(self) -> float:
        return float(sum(trimesh.Trimesh(v, f).convex_hull.volume for v, f in self.hulls))


def default_cache_dir() -> Path:
    env = os.environ.get("PBSS_CACHE")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "pbss"


def effective_decomposition(obj: ObjectMesh, cfg: DecompositionConfig) -> DecompositionConfig:
    """``cfg`` with the pre-CoACD options that do not apply to ``obj`` switched off: the same hulls
    come out either way, so the cache entry (keyed by the result) is shared. ``convex_ratio`` is
    dropped for an object below it, and ``simplify_faces`` for a mesh with no more faces; an object
    nearly convex enough to skip CoACD keys only on the options the hull depends on."""
    if cfg.convex_ratio > 0.0 and obj.watertight and convexity(obj.mesh) >= cfg.convex_ratio:
        return DecompositionConfig(max_ch_vertex=cfg.max_ch_vertex, decimate=cfg.decimate, convex_ratio=1e-9)
    changes: dict[str, object] = {}
    if cfg.convex_ratio > 0.0:
        changes["convex_ratio"] = 0.0
    if cfg.simplify_faces and len(obj.mesh.faces) <= cfg.simplify_faces:
        changes["simplify_faces"] = 0
    return replace(cfg, **changes) if changes else cfg  # type: ignore[arg-type]


def decomposition_fields(cfg: DecompositionConfig) -> dict[str, object]:
    """``cfg`` as the fields its hulls depend on, for cache keys: a CoACD setting leaves out the
    V-HACD fields (so keys from before they existed hold), a V-HACD one CoACD's own options."""
    d = asdict(cfg)
    for name in _VHACD_FIELDS if cfg.method == "coacd" else _COACD_FIELDS:
        d.pop(name)
    return d


def decomposition_key(obj: ObjectMesh, cfg: DecompositionConfig) -> str:
    """The hull cache key of ``obj`` under ``cfg``: its mesh, scale and effective parameters."""
    eff = decomposition_fields(effective_decomposition(obj, cfg))
    payload = json.dumps({"mesh": obj.digest, "scale": obj.scale, "cfg": eff}, sort_keys=True)
    return hashlib.sha256(payload.encode()).hexdigest()[:20]


def _read_hulls(file: Path) -> list[tuple[np.ndarray, np.ndarray]]:
    """Every hull of a cached ``.npz``; ``ValueError`` when any array is unreadable or malformed."""
    try:
        with np.load(file, allow_pickle=False) as z:
            n = int(z["count"])
            hulls = [(np.asarray(z[f"v{i}"], float), np.asarray(z[f"f{i}"])) for i in range(n)]
    except Exception as e:  # zip CRC, truncation, missing member: all mean "not this file"
        raise ValueError(f"unreadable ({type(e).__name__}: {e})") from None
    for v, f in hulls:
        if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3 or not np.isfinite(v).all():
            raise ValueError("malformed hull arrays")
    if not hulls:
        raise ValueError("no hulls")
    return hulls


def _cached_hulls(file: Path, manifest: Path) -> tuple[list[tuple[np.ndarray, np.ndarray]] | None, float]:
    """The hulls of a valid cache entry and the CoACD seconds it took, or (None, 0) to rebuild.

    A corrupt entry is reported (warning) and rebuilt; an entry from before manifests is adopted
    when every array reads back (see :mod:`pbss_engine.cache`).
    """
    if manifest.exists():
        reason = verify(manifest, file.parent)
        if not reason:
            try:
                seconds = float(read_manifest(manifest).get("coacd_seconds", 0.0))  # type: ignore[arg-type]
                return _read_hulls(file), seconds
            except ValueError as e:
                reason = f"{file.name} {e}"
        log.warning("hull cache entry %s is corrupt (%s): rebuilding it", file, reason)
        return None, 0.0
    if not file.exists():
        return None, 0.0
    try:
        hulls = _read_hulls(file)
    except ValueError as e:
        log.warning("hull cache entry %s (no manifest) is corrupt (%s): rebuilding it", file, e)
        return None, 0.0
    log.info("adopting hull cache entry %s written before manifests", file)
    atomic_write_bytes(manifest, manifest_bytes({file.name: file.read_bytes()}))
    return hulls, 0.0


def decompose(obj: ObjectMesh, cfg: DecompositionConfig, *, cache_dir: Path | None = None,
              reporter: Reporter | None = None) -> Decomposition:
    """Convex decomposition with CoACD, cached by mesh content, scale and parameters.

    The entry is checksummed and built under a per-key lock (:mod:`pbss_engine.cache`): a corrupt
    entry is rebuilt, and a second process asking for the same entry waits and reuses it.
    reporter: told while CoACD runs (seconds to minutes; once per mesh, scale and parameters).
    """
    cache = (cache_dir or default_cache_dir()) / "hulls"
    cfg = effective_decomposition(obj, cfg)
    key = decomposition_key(obj, cfg)
    file = cache / f"{key}.npz"
    manifest = cache / f"{key}.manifest.json"
    with key_lock(cache / f"{key}.lock"):
        t0 = time.perf_counter()
        cached, coacd_seconds = _cached_hulls(file, manifest)
        if cached is not None:
            return Decomposition(cached, str(file), True, time.perf_counter() - t0, coacd_seconds)
        with task(reporter, f"convex decomposition of {Path(obj.path).name} with "
                  f"{'V-HACD' if cfg.method == 'vhacd' else 'CoACD'} (once; cached)"):
            hulls = _run_coacd(obj, cfg)
        seconds = time.perf_counter() - t0
        arrays: dict[str, np.ndarray] = {"count": np.array(len(hulls))}
        for i, (v, f) in enumerate(hulls):
            arrays[f"v{i}"] = v
            arrays[f"f{i}"] = f
        data = npz_bytes(arrays)
        atomic_write_bytes(file, data)
        atomic_write_bytes(manifest, manifest_bytes({file.name: data}, coacd_seconds=seconds))  # last
        return Decomposition(hulls, str(file), False, seconds, seconds)


def convexity(mesh: trimesh.Trimesh) -> float:
    """Volume over convex-hull volume of a watertight mesh (1: convex); 0 when not watertight."""
    if not mesh.is_watertight:
        return 0.0
    hull = float(mesh.convex_hull.volume)
    return float(mesh.volume) / hull if hull > 0.0 else 0.0


def _farthest_points(v: np.ndarray, k: int) -> np.ndarray:
    """Indices of ``k`` of the points ``v`` spread by farthest-point sampling (deterministic:
    it starts at the point farthest from the centroid)."""
    d = np.linalg.norm(v - v.mean(axis=0), axis=1)
    pick = [int(np.argmax(d))]
    dist = np.linalg.norm(v - v[pick[0]], axis=1)
    for _ in range(k - 1):
        i = int(np.argmax(dist))
        pick.append(i)
        dist = np.minimum(dist, np.linalg.norm(v - v[i], axis=1))
    return np.asarray(pick)


def _hull_part(mesh: trimesh.Trimesh, cfg: DecompositionConfig) -> tuple[np.ndarray, np.ndarray]:
    """The convex hull of ``mesh`` as one part, with at most ``max_ch_vertex`` vertices when
    ``decimate`` (the hull of the farthest-spread subset of its vertices: inside the full hull)."""
    hull = mesh.convex_hull
    v = np.asarray(hull.vertices, float)
    if cfg.decimate and len(v) > cfg.max_ch_vertex:
        hull = trimesh.Trimesh(v[_farthest_points(v, cfg.max_ch_vertex)]).convex_hull
    return np.asarray(hull.vertices, float), np.asarray(hull.faces, np.int32)


def _coacd_input(obj: ObjectMesh, cfg: DecompositionConfig) -> trimesh.Trimesh:
    """The mesh CoACD decomposes: the object's, decimated to ``simplify_faces`` when it has more."""
    mesh = obj.mesh
    if cfg.simplify_faces and len(mesh.faces) > cfg.simplify_faces:
        try:
            simple = mesh.simplify_quadric_decimation(face_count=cfg.simplify_faces)
        except ImportError:
            raise MissingDependencyError(
                "fast-simplification", "decimating the mesh before CoACD (decomposition.simplify_faces)", extra="simplify"
            ) from None
        if len(simple.faces) >= 4 and simple.volume > 0.0:  # a failed decimation keeps the full mesh
            mesh = simple
    return mesh


def _run_coacd(obj: ObjectMesh, cfg: DecompositionConfig) -> list[tuple[np.ndarray, np.ndarray]]:
    if cfg.convex_ratio > 0.0 and obj.watertight and convexity(obj.mesh) >= cfg.convex_ratio:
        return [_hull_part(obj.mesh, cfg)]
    if cfg.method == "vhacd":
        return _run_vhacd(obj, cfg)
    import coacd

    coacd.set_log_level("error")
    mesh = _coacd_input(obj, cfg)
    cm = coacd.Mesh(np.asarray(mesh.vertices, float), np.asarray(mesh.faces, np.int64))
    parts = coacd.run_coacd(
        cm,
        threshold=cfg.threshold,
        max_convex_hull=cfg.max_convex_hull,
        preprocess_mode=cfg.preprocess_mode,
        preprocess_resolution=cfg.preprocess_resolution,
        resolution=cfg.resolution,
        mcts_nodes=cfg.mcts_nodes,
        mcts_iterations=cfg.mcts_iterations,
        mcts_max_depth=cfg.mcts_max_depth,
        decimate=cfg.decimate,
        max_ch_vertex=cfg.max_ch_vertex,
        seed=cfg.seed,
    )
    hulls = [(np.asarray(v, float), np.asarray(f, np.int32)) for v, f in parts]
    if not hulls:
        raise MeshError(f"CoACD found no convex parts in '{obj.path}': is the mesh a closed surface?")
    return hulls


def _run_vhacd(obj: ObjectMesh, cfg: DecompositionConfig) -> list[tuple[np.ndarray, np.ndarray]]:
    """V-HACD 4 on one thread (deterministic), each part re-hulled so its faces point outwards."""
    try:
        import vhacdx
    except ImportError:
        raise MissingDependencyError("vhacdx", "convex decomposition with V-HACD (decomposition.method vhacd)",
                                     extra="vhacd") from None
    mesh = _coacd_input(obj, cfg)
    faces = np.column_stack((np.full(len(mesh.faces), 3), mesh.faces)).ravel()  # VTK polygons: 3 i j k
    parts = vhacdx.compute_vhacd(
        np.ascontiguousarray(mesh.vertices, np.float64), np.ascontiguousarray(faces, np.uint32),
        maxConvexHulls=cfg.max_convex_hull, resolution=cfg.vhacd_resolution,
        minimumVolumePercentErrorAllowed=cfg.vhacd_error, maxNumVerticesPerCH=cfg.max_ch_vertex,
        asyncACD=False,
    )
    hulls = []
    for v, _ in parts:
        hull = trimesh.Trimesh(np.asarray(v, float)).convex_hull
        if len(hull.faces) >= 4 and hull.volume > 0.0:
            hulls.append((np.asarray(hull.vertices, float), np.asarray(hull.faces, np.int32)))
    if not hulls:
        raise MeshError(f"V-HACD found no convex parts in '{obj.path}': is the mesh a closed surface?")
    return hulls


def object_from_trimesh(mesh: trimesh.Trimesh, *, name: str = "generated") -> ObjectMesh:
    """An in-memory mesh (already in metres) as an ObjectMesh; its digest hashes the geometry."""
    m = mesh.copy()
    _repair(m)
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(m.vertices, dtype=np.float64).tobytes())
    h.update(np.ascontiguousarray(m.faces, dtype=np.int64).tobytes())
    return ObjectMesh(
        path=name, mesh=m, scale=1.0, scale_reason="in-memory mesh, metres",
        digest=h.hexdigest(), watertight=bool(m.is_watertight),
    )
