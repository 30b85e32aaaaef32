"""Scene geometry as triangle meshes, body poses from saved states, and the quaternion edge.

Every viewer here (rerun, Foxglove, meshcat) draws triangle meshes, so each MuJoCo geom becomes one
mesh expressed in its body's frame (the geom's own offset baked in); a frame then needs only the
bodies' world poses. Quaternions are wxyz in PBSS (MuJoCo's order); rerun and Foxglove take xyzw,
converted at the edge with :func:`pbss_engine.transforms.wxyz_to_xyzw`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import mujoco
import numpy as np
import trimesh

from pbss_engine.transforms import quat_to_mat
from pbss_engine.trials.scene import GRIPPER_PREFIX, OBJECT_BODY

VISUAL_GROUPS = (0, 1, 2)  # gripper geoms (0, 1) and the object's visual mesh (2)
HULL_GROUP = 3  # the object's convex hulls (collision only)


@dataclass(frozen=True)
class GeomMesh:
    """One geom as triangles in its body's frame.

    vertices: (n, 3) float [m] in the body frame; faces: (m, 3) int; rgba: 4 floats in [0, 1].
    """

    name: str
    body: str
    group: int
    vertices: np.ndarray = field(repr=False)
    faces: np.ndarray = field(repr=False)
    rgba: tuple[float, float, float, float]



def viewed_bodies(model: mujoco.MjModel) -> list[int]:
    """Ids of the bodies drawn: the object and every gripper link."""
    return [b for b in range(1, model.nbody) if model.body(b).name == OBJECT_BODY or model.body(b).name.startswith(GRIPPER_PREFIX)]


def _primitive(model: mujoco.MjModel, g: int) -> trimesh.Trimesh | None:
    t = int(model.geom_type[g])
    s = model.geom_size[g]
    if t == mujoco.mjtGeom.mjGEOM_BOX:
        return trimesh.creation.box(extents=2 * s)
    if t == mujoco.mjtGeom.mjGEOM_SPHERE:
        return trimesh.creation.icosphere(subdivisions=2, radius=s[0])
    if t == mujoco.mjtGeom.mjGEOM_ELLIPSOID:
        m = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
        m.vertices *= s
        return m
    if t == mujoco.mjtGeom.mjGEOM_CAPSULE:
        return trimesh.creation.capsule(height=2 * s[1], radius=s[0], count=[16, 8])
    if t == mujoco.mjtGeom.mjGEOM_CYLINDER:
        return trimesh.creation.cylinder(radius=s[0], height=2 * s[1], sections=24)
    if t == mujoco.mjtGeom.mjGEOM_MESH:
        k = int(model.geom_dataid[g])
        v0, nv = int(model.mesh_vertadr[k]), int(model.mesh_vertnum[k])
        f0, nf = int(model.mesh_faceadr[k]), int(model.mesh_facenum[k])
        return trimesh.Trimesh(model.mesh_vert[v0 : v0 + nv].copy(), model.mesh_face[f0 : f0 + nf].copy(), process=False)
    return None  # planes, height fields, SDFs: not part of a PBSS scene's bodies


def geom_rgba(model: mujoco.MjModel, g: int) -> tuple[float, float, float, float]:
    mat = int(model.geom_matid[g])
    rgba = model.mat_rgba[mat] if mat >= 0 else model.geom_rgba[g]
    return (float(rgba[0]), float(rgba[1]), float(rgba[2]), float(rgba[3]))


def scene_meshes(model: mujoco.MjModel, *, groups: Sequence[int] = (*VISUAL_GROUPS, HULL_GROUP)) -> list[GeomMesh]:
    """Every geom of the viewed bodies in ``groups`` as a mesh in its body's frame."""
    bodies = set(viewed_bodies(model))
    out = []
    for g in range(model.ngeom):
        b = int(model.geom_bodyid[g])
        if b not in bodies or int(model.geom_group[g]) not in groups:
            continue
        mesh = _primitive(model, g)
        if mesh is None:
            continue
        rot = quat_to_mat(model.geom_quat[g])
        verts = np.asarray(mesh.vertices) @ rot.T + model.geom_pos[g]
        name = model.geom(g).name or f"geom_{g}"
        out.append(
            GeomMesh(
                name=name.removeprefix(GRIPPER_PREFIX),
                body=model.body(b).name,
                group=int(model.geom_group[g]),
                vertices=verts.astype(np.float32),
                faces=np.asarray(mesh.faces, dtype=np.uint32),
                rgba=geom_rgba(model, g),
            )
        )
    return out


def body_poses(model: mujoco.MjModel, data: mujoco.MjData, qpos: np.ndarray, bodies: Sequence[int]) -> np.ndarray:
    """(k, len(bodies), 7) world poses (pos + quat wxyz) of ``bodies`` at each of (k, nq) ``qpos``."""
    out = np.empty((len(qpos), len(bodies), 7))
    idx = np.asarray(bodies, int)
    for i, q in enumerate(qpos):
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        out[i, :, :3] = data.xpos[idx]
        out[i, :, 3:] = data.xquat[idx]
    return out
