"""Objects: load OBJ/STL/PLY/OFF/GLB, infer units, repair, check the size against a gripper.

The object's frame is always the mesh file's own frame after scaling: a pose means the same in
every file PBSS writes.
"""

from __future__ import annotations

import hashlib
import logging
import os
import re
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, get_args

import numpy as np
import trimesh

from pbss_engine.errors import ConfigError, MeshError, MissingDependencyError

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
