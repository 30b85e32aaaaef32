"""The demo object: a mug PBSS generates itself (outer grasps on the wall, inner ones in the mouth)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh

from pbss_engine.fileio import atomic_write_bytes


def demo_mesh(diameter: float = 0.056) -> trimesh.Trimesh:
    """A mug in metres, ``diameter`` [m] across its body (default 56 mm): a tube wall (5 mm at the
    default size), a closed bottom and a flat handle on the wall, all scaled with the diameter."""
    mug = _mug_56mm()
    if diameter != 0.056:
        mug.apply_scale(diameter / 0.056)
    return mug


def _mug_56mm() -> trimesh.Trimesh:
    wall = trimesh.creation.annulus(r_min=0.023, r_max=0.028, height=0.07, sections=48)
    bottom = trimesh.creation.cylinder(radius=0.028, height=0.006, sections=48)
    bottom.apply_translation([0.0, 0.0, -0.032])
    handle = trimesh.creation.box((0.006, 0.012, 0.045))
    handle.apply_translation([0.0305, 0.0, 0.0])  # into the wall: one body, not a floating handle
    return trimesh.boolean.union([wall, bottom, handle], engine="manifold")


def demo_object(folder: Path) -> Path:
    """Write the demo mug as an OBJ (metres) into ``folder`` and return its path."""
    path = Path(folder) / "demo_mug.obj"
    atomic_write_bytes(path, trimesh.exchange.obj.export_obj(demo_mesh()).encode())
    return path


def real_mug_mesh(diameter: float = 0.082, height: float = 0.095, wall: float = 0.004,
                  handle_radius: float = 0.03) -> trimesh.Trimesh:
    """A real-size mug in metres: ``diameter`` [m] across the body (82 mm), ``wall`` [m] thick,
    open at the top, a 6 mm bottom, and a loop handle (a 10 mm bar bent round ``handle_radius``
    [m], 30 mm: a 50 × 25 mm opening, as on a real mug) on its side.

    Wider than franka_hand's 80 mm opening, so only its rim, its wall from inside and its handle
    can be grasped; a watertight mesh (one manifold union).
    """
    r = diameter / 2.0
    body = trimesh.creation.annulus(r_min=r - wall, r_max=r, height=height, sections=64)
    bottom = trimesh.creation.cylinder(radius=r, height=0.006, sections=64)
    bottom.apply_translation([0.0, 0.0, -height / 2.0 + 0.003])
    loop = trimesh.creation.torus(major_radius=handle_radius, minor_radius=0.005, major_sections=48, minor_sections=16)
    loop.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2.0, [1.0, 0.0, 0.0]))  # in the xz plane
    span = 2.0 * (handle_radius + 0.006)
    half = trimesh.creation.box((span / 2.0, 0.02, span))
    half.apply_translation([span / 4.0, 0.0, 0.0])  # the outer half of the loop
    handle = trimesh.boolean.intersection([loop, half], engine="manifold")
    handle.apply_translation([r - wall / 2.0, 0.0, 0.0])  # its ends sink into the wall: one body
    return trimesh.boolean.union([body, bottom, handle], engine="manifold")
