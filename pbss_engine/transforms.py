"""Rigid transforms. Quaternions are wxyz (MuJoCo's order) everywhere in PBSS."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]


def quat_normalize(q: ArrayLike) -> FloatArray:
    """Unit quaternion(s) with non-negative w. q: (..., 4) wxyz."""
    a = np.asarray(q, dtype=float)
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    sign = np.where(a[..., :1] < 0.0, -1.0, 1.0)
    return np.asarray(a * sign)


def quat_mul(a: ArrayLike, b: ArrayLike) -> FloatArray:
    """Hamilton product a ⊗ b of wxyz quaternions, broadcasting over leading axes."""
    qa = np.asarray(a, dtype=float)
    qb = np.asarray(b, dtype=float)
    aw, ax, ay, az = np.moveaxis(qa, -1, 0)
    bw, bx, by, bz = np.moveaxis(qb, -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def quat_conj(q: ArrayLike) -> FloatArray:
    return np.asarray(q, dtype=float) * np.array([1.0, -1.0, -1.0, -1.0])


def quat_to_mat(q: ArrayLike) -> FloatArray:
    """Rotation matrices (..., 3, 3) from wxyz quaternions (..., 4)."""
    a = np.asarray(q, dtype=float)
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(a, -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=-2,
    )


def mat_to_quat(m: ArrayLike) -> FloatArray:
    """wxyz quaternions (..., 4), unit, w ≥ 0, from rotation matrices (..., 3, 3); vectorised Shepperd."""
    mats = np.asarray(m, dtype=float)
    r = mats.reshape(-1, 3, 3)
    tr = np.trace(r, axis1=1, axis2=2)
    diag = np.stack([tr, r[:, 0, 0], r[:, 1, 1], r[:, 2, 2]], axis=1)
    best = np.argmax(diag, axis=1)
    q = np.empty((len(r), 4))
    rows = np.arange(len(r))
    for b in range(4):
        idx = rows[best == b]
        rr = r[idx]
        if b == 0:
            s = 2.0 * np.sqrt(1.0 + tr[idx])
            q[idx] = np.stack([0.25 * s, (rr[:, 2, 1] - rr[:, 1, 2]) / s, (rr[:, 0, 2] - rr[:, 2, 0]) / s,
                             (rr[:, 1, 0] - rr[:, 0, 1]) / s], 1)
        elif b == 1:
            s = 2.0 * np.sqrt(1.0 + rr[:, 0, 0] - rr[:, 1, 1] - rr[:, 2, 2])
            q[idx] = np.stack([(rr[:, 2, 1] - rr[:, 1, 2]) / s, 0.25 * s, (rr[:, 0, 1] + rr[:, 1, 0]) / s,
                             (rr[:, 0, 2] + rr[:, 2, 0]) / s], 1)
        elif b == 2:
            s = 2.0 * np.sqrt(1.0 + rr[:, 1, 1] - rr[:, 0, 0] - rr[:, 2, 2])
            q[idx] = np.stack([(rr[:, 0, 2] - rr[:, 2, 0]) / s, (rr[:, 0, 1] + rr[:, 1, 0]) / s, 0.25 * s,
                             (rr[:, 1, 2] + rr[:, 2, 1]) / s], 1)
        else:
            s = 2.0 * np.sqrt(1.0 + rr[:, 2, 2] - rr[:, 0, 0] - rr[:, 1, 1])
            q[idx] = np.stack([(rr[:, 1, 0] - rr[:, 0, 1]) / s, (rr[:, 0, 2] + rr[:, 2, 0]) / s,
                             (rr[:, 1, 2] + rr[:, 2, 1]) / s, 0.25 * s], 1)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return np.asarray(q * np.where(q[:, :1] < 0.0, -1.0, 1.0)).reshape(mats.shape[:-2] + (4,))


def quat_rotate(q: ArrayLike, v: ArrayLike) -> FloatArray:
    """Rotate vectors v (..., 3) by wxyz quaternions q (..., 4)."""
    return np.einsum("...ij,...j->...i", quat_to_mat(q), np.asarray(v, dtype=float))


def axis_angle_quat(axis: ArrayLike, angle: float) -> FloatArray:
    u = np.asarray(axis, dtype=float)
    u = u / np.linalg.norm(u)
    return np.concatenate([[np.cos(angle / 2.0)], np.sin(angle / 2.0) * u])


def wxyz_to_xyzw(q: ArrayLike) -> FloatArray:
    """For libraries (rerun, foxglove, scipy) that store the scalar last."""
    return np.roll(np.asarray(q, dtype=float), -1, axis=-1)


def xyzw_to_wxyz(q: ArrayLike) -> FloatArray:
    return np.roll(np.asarray(q, dtype=float), 1, axis=-1)


@dataclass(frozen=True)
class Pose:
    """A rigid transform: position [m] and unit quaternion wxyz.

    ``a_in_b`` reads "the pose of frame a expressed in frame b": it maps a's coordinates to b's.
    """

    pos: tuple[float, float, float]
    quat: tuple[float, float, float, float]

    @staticmethod
    def identity() -> Pose:
        return Pose((0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))

    @staticmethod
    def from_arrays(pos: ArrayLike, quat: ArrayLike) -> Pose:
        p = np.asarray(pos, dtype=float).reshape(3)
        q = quat_normalize(np.asarray(quat, dtype=float).reshape(4))
        return Pose((float(p[0]), float(p[1]), float(p[2])), (float(q[0]), float(q[1]), float(q[2]), float(q[3])))

    @staticmethod
    def from_matrix(t: ArrayLike) -> Pose:
        m = np.asarray(t, dtype=float)
        return Pose.from_arrays(m[:3, 3], mat_to_quat(m[:3, :3]))

    @staticmethod
    def from_array7(a: ArrayLike) -> Pose:
        v = np.asarray(a, dtype=float).reshape(7)
        return Pose.from_arrays(v[:3], v[3:])

    def as_array7(self) -> FloatArray:
        return np.array([*self.pos, *self.quat])

    def as_matrix(self) -> FloatArray:
        t = np.eye(4)
        t[:3, :3] = quat_to_mat(self.quat)
        t[:3, 3] = self.pos
        return t

    def inverse(self) -> Pose:
        qi = quat_conj(self.quat)
        return Pose.from_arrays(-quat_rotate(qi, self.pos), qi)

    def __matmul__(self, other: Pose) -> Pose:
        """Composition: (a_in_b @ c_in_a) = c_in_b."""
        return Pose.from_arrays(
            np.asarray(self.pos) + quat_rotate(self.quat, other.pos), quat_mul(self.quat, other.quat)
        )

    def apply(self, points: ArrayLike) -> FloatArray:
        """Map points (..., 3) from this pose's frame into its parent frame."""
        return np.asarray(quat_rotate(self.quat, points) + np.asarray(self.pos))

    def to_json(self) -> dict[str, list[float]]:
        return {"pos": [float(x) for x in self.pos], "quat": [float(x) for x in self.quat]}

    @staticmethod
    def from_json(d: Any) -> Pose:
        return Pose.from_arrays(d["pos"], d["quat"])
