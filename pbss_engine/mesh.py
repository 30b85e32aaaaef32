"""Objects: load OBJ/STL, infer units, repair, physical properties, cached convex decomposition.

The object's frame is always the mesh file's own frame after scaling: a pose means the same in
every file PBSS writes.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import tempfile
import time
import warnings
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import trimesh

from pbss_engine.errors import ConfigError, MeshError

log = logging.getLogger(__name__)

MESH_SUFFIXES = (".obj", ".stl", ".ply", ".off", ".glb")
MM_THRESHOLD = 2.0  # a largest extent above this many units cannot be metres for a graspable object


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


def file_digest(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def load_mesh(
    path: str | os.PathLike[str],
    *,
    scale: float | None = None,
    fit_opening: float | None = None,
) -> ObjectMesh:
    """Load a mesh, in metres, in its file's own frame.

    scale: file units → metres; wins over inference. Without it, a largest extent above 2 units
    means millimetres (×0.001), otherwise metres.
    fit_opening: EGAD-style fit to a gripper [m]: after units, rescale so the largest extent
    equals the opening, then shrink if needed so the smallest extent is ≤ 0.8 × opening.
    """
    p = Path(path)
    _check_mesh_path(p)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            loaded = trimesh.load(p, force="mesh", process=True)
    except Exception as e:
        raise MeshError(f"cannot read '{p}' as a mesh ({type(e).__name__}: {e}): is it a valid OBJ/STL?") from None
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0 or len(loaded.vertices) < 4:
        raise MeshError(f"'{p}' holds no triangles: export the object as a non-empty OBJ or STL")
    mesh = loaded
    ext = float(mesh.extents.max())
    if not np.isfinite(ext) or ext <= 0.0:
        raise MeshError(f"'{p}' is degenerate (zero size): check the export")
    if scale is not None:
        if not (scale > 0.0 and np.isfinite(scale)):
            raise ConfigError(f"--scale must be a positive number, got {scale}")
        factor, reason = float(scale), f"--scale {scale}"
    elif ext > MM_THRESHOLD:
        factor, reason = 0.001, f"largest extent {ext:.4g} units > {MM_THRESHOLD}: read as millimetres"
    else:
        factor, reason = 1.0, f"largest extent {ext:.4g} units: read as metres"
    if fit_opening is not None:
        e_m = np.sort(mesh.extents * factor)
        s = fit_opening / e_m[-1]
        if e_m[0] * s > 0.8 * fit_opening:
            s = 0.8 * fit_opening / e_m[0]
        factor *= s
        reason += f"; fitted to a {fit_opening * 1000:.1f} mm opening (EGAD-style)"
    mesh = mesh.copy()
    mesh.apply_scale(factor)
    _repair(mesh)
    if not mesh.is_watertight:
        log.warning(
            "%s is not watertight: its volume and inertia come from its convex hull", p.name
        )
    return ObjectMesh(
        path=str(p.resolve()),
        mesh=mesh,
        scale=factor,
        scale_reason=reason,
        digest=file_digest(p),
        watertight=bool(mesh.is_watertight),
    )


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


def mass_properties(obj: ObjectMesh, density: float) -> MassProperties:
    """Mass, COM and inertia: from the mesh when watertight, else from its convex hull."""
    solid = obj.mesh if obj.watertight and obj.mesh.volume > 0 else obj.mesh.convex_hull
    solid = solid.copy()
    solid.density = density
    return MassProperties(
        mass=float(solid.mass),
        com=tuple(float(x) for x in solid.center_mass),  # type: ignore[arg-type]
        inertia=tuple(float(x) for x in np.asarray(solid.moment_inertia).ravel()),
        volume=float(solid.volume),
    )


# ---------------------------------------------------------------------------------------------
# Convex decomposition


@dataclass(frozen=True)
class DecompositionConfig:
    """CoACD parameters (see coacd.run_coacd); at most ``max_convex_hull`` hulls."""

    threshold: float = 0.05
    max_convex_hull: int = 150
    preprocess_mode: str = "auto"
    resolution: int = 50
    mcts_nodes: int = 20
    mcts_iterations: int = 100
    mcts_max_depth: int = 2
    max_ch_vertex: int = 64
    decimate: bool = True
    seed: int = 0

    def __post_init__(self) -> None:
        if not 0.01 <= self.threshold <= 1.0:
            raise ConfigError(f"decomposition.threshold must lie in [0.01, 1], got {self.threshold}")
        if not 1 <= self.max_convex_hull <= 1000:
            raise ConfigError(f"decomposition.max_convex_hull must lie in [1, 1000], got {self.max_convex_hull}")
        if self.preprocess_mode not in ("auto", "on", "off"):
            raise ConfigError(f"decomposition.preprocess_mode must be auto, on or off, got '{self.preprocess_mode}'")


@dataclass(frozen=True)
class Decomposition:
    hulls: list[tuple[np.ndarray, np.ndarray]] = field(repr=False)  # (vertices (n,3) m, faces (k,3))
    cache_file: str = ""
    cached: bool = False
    seconds: float = 0.0

    @property
    def volume(self) -> float:
        return float(sum(trimesh.Trimesh(v, f).convex_hull.volume for v, f in self.hulls))


def default_cache_dir() -> Path:
    env = os.environ.get("PBSS_CACHE")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "pbss"


def decomposition_key(obj: ObjectMesh, cfg: DecompositionConfig) -> str:
    payload = json.dumps({"mesh": obj.digest, "scale": obj.scale, "cfg": asdict(cfg)}, sort_keys=True)
    return hashlib.sha256(payload.encode()).hexdigest()[:20]


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write a file so that readers see the old or the new content, never half of it."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def decompose(obj: ObjectMesh, cfg: DecompositionConfig, *, cache_dir: Path | None = None) -> Decomposition:
    """Convex decomposition with CoACD, cached by mesh content, scale and parameters."""
    cache = (cache_dir or default_cache_dir()) / "hulls"
    key = decomposition_key(obj, cfg)
    file = cache / f"{key}.npz"
    if file.exists():
        t0 = time.perf_counter()
        with np.load(file) as z:
            n = int(z["count"])
            hulls = [(z[f"v{i}"], z[f"f{i}"]) for i in range(n)]
        return Decomposition(hulls, str(file), True, time.perf_counter() - t0)
    import coacd

    t0 = time.perf_counter()
    coacd.set_log_level("error")
    cm = coacd.Mesh(np.asarray(obj.mesh.vertices, float), np.asarray(obj.mesh.faces, np.int64))
    parts = coacd.run_coacd(
        cm,
        threshold=cfg.threshold,
        max_convex_hull=cfg.max_convex_hull,
        preprocess_mode=cfg.preprocess_mode,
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
    arrays: dict[str, np.ndarray] = {"count": np.array(len(hulls))}
    for i, (v, f) in enumerate(hulls):
        arrays[f"v{i}"] = v
        arrays[f"f{i}"] = f
    import io

    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)  # type: ignore[arg-type]
    atomic_write_bytes(file, buf.getvalue())
    return Decomposition(hulls, str(file), False, time.perf_counter() - t0)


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
