"""Convex decomposition for contacts: CoACD hulls (or one hull for a nearly convex object),
cached by the mesh and the options that apply.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
import trimesh

from pbss_engine.cache import key_lock, manifest_bytes, npz_bytes, read_manifest, verify
from pbss_engine.errors import ConfigError, MeshError, MissingDependencyError
from pbss_engine.fileio import atomic_write_bytes
from pbss_engine.mesh.load import ObjectMesh
from pbss_engine.progress import Reporter, task

log = logging.getLogger(__name__)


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
    # an object >= 99 % as voluminous as its convex hull is its own hull: on the EGAD set A0 and C0,
    # 98.9-99.0 % of labels as with CoACD's hulls (two CoACD seeds: 98.5 %), 3.5x cheaper trials;
    # at 0.98 C1 and G0 (98.3 / 98.6 %) would skip too, at 94 / 90 % agreement (docs/benchmarks.md)
    convex_ratio: float = 0.99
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
