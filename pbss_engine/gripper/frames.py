"""Conventional gripper frames: the fixed transforms between ``g_ref`` and the frames other tools use.

A gripper MJCF declares each frame it is used with as a custom numeric ``pbss_frame:<name>``: the
pose of ``g_ref`` in that frame, ``x y z`` [m] and a quaternion ``w x y z``. A grasp given as
``T`` (the frame ``<name>`` in the object, 4×4) is ``T @ G`` in ``g_ref``, with ``G`` that pose as
a matrix. A custom text ``pbss_frame_doc:<name>`` says in words what the frame is, and the text
``pbss_formats`` maps file formats to the frame they use with this hand
(``acronym=acronym graspgen=acronym mgg=acronym``). A site named ``pbss_frame:<name>`` declares
a frame too, in the MJCF's own coordinates. ``g_ref`` itself is always available.

Built-in declarations (docs/interchange.md):

- ``franka_hand``: ``acronym``, ACRONYM's Panda hand frame (origin at the hand, +Z the approach,
  fingers closing along X, the pad midpoint 0.1034 m along +Z).
- ``robotiq_2f85``: ``tcp`` (the pad midpoint, +Z the approach, closing along Y) and ``base``
  (the coupling face, the pad midpoint 0.1479 m along +Z).
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from pbss_engine.errors import InputError
from pbss_engine.gripper.registry import G_REF, Gripper
from pbss_engine.transforms import quat_normalize, quat_to_mat

FRAME_PREFIX = "pbss_frame:"
DOC_PREFIX = "pbss_frame_doc:"
FORMATS_TEXT = "pbss_formats"

RIGID_TOL = 1e-6  # max deviation of RᵀR from I, |det R − 1| and of the last row from (0 0 0 1)


@dataclass(frozen=True)
class GripperFrame:
    """A conventional frame of a gripper: ``gref_in_frame`` (4, 4), g_ref's pose in this frame [m]."""

    name: str
    gref_in_frame: np.ndarray
    doc: str


@dataclass(frozen=True)
class GripperFrames:
    """The frames a gripper declares, and which one each file format uses with it."""

    gripper: str
    frames: dict[str, GripperFrame]
    formats: dict[str, str]  # format name -> frame name

    def get(self, name: str) -> GripperFrame:
        if name == G_REF:
            return GripperFrame(G_REF, np.eye(4), "PBSS's g_ref: the pad midpoint (fingers closed), +Z to the palm, closing along Y")
        if name not in self.frames:
            known = ", ".join([G_REF, *sorted(self.frames)])
            raise InputError(f"gripper '{self.gripper}' declares no frame '{name}': use --frame with one of {known} "
                             f"(or declare it in the gripper MJCF as <numeric name=\"{FRAME_PREFIX}{name}\">)")
        return self.frames[name]

    def for_format(self, fmt: str) -> str | None:
        """The frame the gripper uses with a file format, or None when it declares none."""
        return self.formats.get(fmt)

    @property
    def names(self) -> list[str]:
        return [G_REF, *sorted(self.frames)]


def _pose_matrix(data: list[float], where: str) -> np.ndarray:
    if len(data) != 7 or not np.all(np.isfinite(data)):
        raise InputError(f"{where} must hold 7 finite numbers (x y z [m], quaternion w x y z), got {data}")
    t = np.eye(4)
    t[:3, :3] = quat_to_mat(quat_normalize(np.asarray(data[3:], float)))
    t[:3, 3] = data[:3]
    return t


def _local(name: str) -> str:
    """A name without the prefix an import attached it under (``hand/pbss_frame:tcp``)."""
    return name.rsplit("/", 1)[-1]


def _site_frames(spec: mujoco.MjSpec) -> dict[str, np.ndarray]:
    """``g_ref`` in each site named ``pbss_frame:<name>``, the hand at its initial configuration."""
    names = [s.name for s in spec.sites if _local(s.name).startswith(FRAME_PREFIX)]
    if not names:
        return {}
    model = spec.compile()
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    b = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, G_REF)
    gref = np.eye(4)
    gref[:3, :3], gref[:3, 3] = data.xmat[b].reshape(3, 3), data.xpos[b]
    out = {}
    for n in names:
        i = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, n)
        site = np.eye(4)
        site[:3, :3], site[:3, 3] = data.site_xmat[i].reshape(3, 3), data.site_xpos[i]
        out[_local(n)[len(FRAME_PREFIX):]] = rigid_inverse(rigid_inverse(gref) @ site)
    return out


def rigid_inverse(t: np.ndarray) -> np.ndarray:
    """The inverse of rigid transforms (..., 4, 4): (Rᵀ, −Rᵀ p)."""
    out = np.zeros_like(t)
    rt = np.swapaxes(t[..., :3, :3], -1, -2)
    out[..., :3, :3] = rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", rt, t[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def gripper_frames(gripper: Gripper) -> GripperFrames:
    """The conventional frames declared in ``gripper``'s MJCF (none for a gripper that declares none).

    A frame is a custom numeric ``pbss_frame:<name>`` (g_ref's pose in it) or a site named
    ``pbss_frame:<name>`` anywhere on the hand's base (the frame itself, in the MJCF's own
    coordinates: the easy way for an imported hand, whose g_ref PBSS places).
    """
    spec = mujoco.MjSpec.from_string(gripper.mjcf)
    docs = {_local(t.name)[len(DOC_PREFIX):]: t.data for t in spec.texts if _local(t.name).startswith(DOC_PREFIX)}
    frames = {name: GripperFrame(name, g, docs.get(name, "")) for name, g in _site_frames(spec).items()}
    for num in spec.numerics:
        if _local(num.name).startswith(FRAME_PREFIX):
            name = _local(num.name)[len(FRAME_PREFIX):]
            frames[name] = GripperFrame(name, _pose_matrix(list(num.data), f"<numeric name=\"{num.name}\">"),
                                        docs.get(name, ""))
    formats: dict[str, str] = {}
    for t in spec.texts:
        if _local(t.name) == FORMATS_TEXT:
            for item in t.data.split():
                fmt, _, frame = item.partition("=")
                if frame not in frames:
                    raise InputError(f"gripper '{gripper.name}': {FORMATS_TEXT} maps '{fmt}' to undeclared frame '{frame}'")
                formats[fmt] = frame
    return GripperFrames(gripper.name, frames, formats)


def check_transforms(t: np.ndarray, *, where: str) -> np.ndarray:
    """``t`` as (n, 4, 4) float64 homogeneous rigid transforms, or one line naming the first bad one."""
    a = np.asarray(t)
    if a.dtype == object or not np.issubdtype(a.dtype, np.number):
        raise InputError(f"{where}: transforms must be numbers, got {a.dtype}")
    a = a.astype(np.float64)
    if a.ndim == 2 and a.shape == (4, 4):
        a = a[None]
    if a.ndim != 3 or a.shape[1:] != (4, 4):
        raise InputError(f"{where}: transforms must have shape (n, 4, 4), got {a.shape}")
    if len(a) == 0:
        raise InputError(f"{where}: holds no grasps")
    bad = ~np.isfinite(a).all(axis=(1, 2))
    if bad.any():
        raise InputError(f"{where}: transform {int(np.argmax(bad))} holds NaN or infinity ({int(bad.sum())} of {len(a)}): "
                         "remove those grasps")
    r = a[:, :3, :3]
    orth = np.abs(np.einsum("nji,njk->nik", r, r) - np.eye(3)).max(axis=(1, 2))
    det = np.linalg.det(r)
    last = np.abs(a[:, 3] - np.array([0.0, 0.0, 0.0, 1.0])).max(axis=1)
    bad = (orth > RIGID_TOL) | (np.abs(det - 1.0) > RIGID_TOL) | (last > RIGID_TOL)
    if bad.any():
        i = int(np.argmax(bad))
        raise InputError(
            f"{where}: transform {i} is not a rigid transform (|RᵀR − I| = {orth[i]:.2g}, det R = {det[i]:.6g}, "
            f"last row {a[i, 3].tolist()}; {int(bad.sum())} of {len(a)} bad): give rotation + translation only, "
            "no scale or shear"
        )
    return a


def to_gref(transforms: np.ndarray, frame: GripperFrame) -> np.ndarray:
    """(n, 4, 4) poses of ``frame`` in the object → poses of g_ref in the object."""
    return np.asarray(transforms @ frame.gref_in_frame)


def from_gref(transforms: np.ndarray, frame: GripperFrame) -> np.ndarray:
    """(n, 4, 4) poses of g_ref in the object → poses of ``frame`` in the object."""
    return np.asarray(transforms @ rigid_inverse(frame.gref_in_frame))
