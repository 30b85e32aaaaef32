"""Mass of meshes that are not watertight: capped mesh vs the union of CoACD's hulls vs a voxelised
solid vs the convex hull.

Test shapes with an analytic answer (the open cup and the T-junction hollow box of
``tests/test_labels.py``), then the shared YCB meshes that are not watertight after loading. For
each: mass at 1000 kg/m³ and COM error of the capped mesh (what PBSS uses), of the union (not the
sum) of the convex decomposition's hulls (manifold3d; CoACD with PBSS's default decomposition), of
a voxelised solid (trimesh: surface voxels of ``--pitch`` mm, enclosed voids filled) and of the
convex hull (what PBSS used before). CoACD's seconds are printed per shape.

    python benchmarks/bench_mass.py [--pitch 0.5] [--no-ycb]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import trimesh

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from test_labels import hollow_box, open_cup  # noqa: E402

from pbss_engine.mesh.decompose import DecompositionConfig, decompose  # noqa: E402
from pbss_engine.mesh.load import ObjectMesh, load_mesh, object_from_trimesh  # noqa: E402
from pbss_engine.mesh.mass import mass_properties  # noqa: E402

YCB = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "ycb"


def hull_union(obj: ObjectMesh, cache: Path) -> trimesh.Trimesh:
    import manifold3d

    hulls = decompose(obj, DecompositionConfig(), cache_dir=cache).hulls
    parts = [manifold3d.Manifold.hull_points(np.asarray(v, float)) for v, _ in hulls]
    union = manifold3d.Manifold.batch_boolean(parts, manifold3d.OpType.Add)
    mesh = union.to_mesh()
    return trimesh.Trimesh(np.asarray(mesh.vert_properties)[:, :3], np.asarray(mesh.tri_verts))


def voxel_solid(obj: ObjectMesh, pitch: float) -> tuple[float, np.ndarray]:
    """(volume [m³], centroid [m]) of the mesh voxelised at ``pitch`` [m], enclosed voids filled."""
    vox = obj.mesh.voxelized(pitch).fill()
    pts = vox.points
    return float(len(pts) * pitch**3), pts.mean(axis=0)


def row(name: str, obj: ObjectMesh, truth: tuple[float, np.ndarray] | None, cache: Path, pitch: float) -> None:
    capped = mass_properties(obj, 1000.0)
    t0 = time.perf_counter()
    union = hull_union(obj, cache)
    t_coacd = time.perf_counter() - t0
    union.density = 1000.0
    vol, vcom = voxel_solid(obj, pitch)
    hull = obj.mesh.convex_hull
    hull.density = 1000.0
    cols = [("capped", capped.mass, np.asarray(capped.com)), ("hull union", float(union.mass), union.center_mass),
            (f"voxels {pitch * 1000:g} mm", 1000.0 * vol, vcom), ("convex hull", float(hull.mass), hull.center_mass)]
    print(f"{name}: CoACD + union {t_coacd:.1f} s, union watertight {union.is_watertight}")
    if truth is None:
        print(f"{name:28s} " + "  ".join(f"{n} {m * 1000:8.1f} g" for n, m, _ in cols))
        return
    mass, com = truth
    print(f"{name:28s} true {mass * 1000:7.1f} g  " + "  ".join(
        f"{n} {m * 1000:7.1f} g ({100 * (m / mass - 1):+6.1f} %, COM {1000 * np.linalg.norm(c - com):5.2f} mm)"
        for n, m, c in cols))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--pitch", type=float, default=0.5, help="voxel edge of the voxelised solid [mm] (default 0.5)")
    ap.add_argument("--no-ycb", action="store_true", help="only the analytic test shapes (default: also the YCB meshes)")
    args = ap.parse_args()
    pitch = args.pitch / 1000.0
    cache = Path(tempfile.mkdtemp(prefix="pbss_mass_"))
    for shape in (open_cup, hollow_box):
        mesh, volume, com = shape()
        row(shape.__name__, object_from_trimesh(mesh, name=shape.__name__), (1000.0 * volume, com), cache, pitch)
    for p in [] if args.no_ycb else sorted(YCB.glob("*.obj")):
        obj = load_mesh(p, bodies="largest")
        if not obj.watertight:
            row(p.stem, obj, None, cache, pitch)
    return 0


if __name__ == "__main__":
    sys.exit(main())
