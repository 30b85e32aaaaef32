"""The sampler's records: :class:`Candidate` (one grasp proposal), :class:`SampleResult` (a search's
candidates and statistics), :class:`Found` (one mode's viable grasps as arrays, what the searches
return) and how candidates are made from poses (:func:`make_candidates`, with their stable ids)."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from pbss_engine.errors import InputError
from pbss_engine.sampling.config import F64, GRASP_MODES, I64, GraspMode
from pbss_engine.transforms import Pose, mat_to_quat


@dataclass(frozen=True)
class Candidate:
    """One grasp proposal.

    object_in_gripper: the object's pose in g_ref (what the physics stage places); gripper_in_object
    its inverse. width [m]: outer, the extent of the object between the pads along Y; inner, the
    distance between the two walls along Y. sample_point [m]: the surface point, object frame.
    """

    id: str
    mode: GraspMode
    width: float
    object_in_gripper: Pose
    gripper_in_object: Pose
    sample_point: tuple[float, float, float]

    def to_json(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "mode": self.mode,
            "width": self.width,
            "object_in_gripper": self.object_in_gripper.to_json(),
            "gripper_in_object": self.gripper_in_object.to_json(),
            "sample_point": list(self.sample_point),
        }

    @staticmethod
    def from_json(d: dict[str, Any]) -> Candidate:
        mode = d["mode"]
        if mode not in GRASP_MODES:
            raise InputError(f"candidate '{d.get('id')}' has mode '{mode}': expected one of {GRASP_MODES}")
        oig = Pose.from_json(d["object_in_gripper"])
        gio = Pose.from_json(d["gripper_in_object"]) if "gripper_in_object" in d else oig.inverse()
        sp = d.get("sample_point", [float("nan")] * 3)
        return Candidate(
            id=str(d["id"]),
            mode=mode,
            width=float(d["width"]),
            object_in_gripper=oig,
            gripper_in_object=gio,
            sample_point=(float(sp[0]), float(sp[1]), float(sp[2])),
        )


@dataclass(frozen=True)
class SampleResult:
    """Candidates and what it took: cloud size, samples drawn, off-centring per candidate [m]."""

    candidates: tuple[Candidate, ...]
    num_points: int
    num_samples: int
    off_centre: tuple[float, ...]  # after centring, per candidate (same order)
    gpd_off_centre: tuple[float, ...]  # of GPD's middle placement, per candidate

    def count(self, mode: GraspMode) -> int:
        return sum(1 for c in self.candidates if c.mode == mode)


@dataclass(frozen=True)
class Found:
    """Viable grasps of one mode, one row each, as arrays (n,) unless noted; lengths [m], hand frame
    g_ref of the group (origin at its sample point) unless noted."""

    group: I64  # the group (sample, orientation) each grasp belongs to
    axis: F64  # (n, 3) unit antipodal axis of the contacts, object frame
    centre: F64  # hand centre along Y
    depth: F64  # origin depth below the sample along Z (inner grasps: 0)
    width: F64  # outer: extent between the pads along Y; inner: wall to wall
    off_centre: F64  # remaining off-centring after centring (0 unless the centred hand collides)
    gpd_off_centre: F64  # off-centring of GPD's middle placement
    shift_x: F64  # hand origin offset along X from the sample's line (inner grasps; outer: 0)

    def take(self, order: I64) -> Found:
        """The rows `order`, in that order."""
        return Found(*(getattr(self, fl.name)[order] for fl in fields(Found)))


def make_candidates(mode: GraspMode, rot: F64, origin: F64, width: F64, sample: F64) -> list[Candidate]:
    """Candidates from gripper-in-object rotations (n, 3, 3) and origins (n, 3) [m], widths (n,) [m]
    and sample points (n, 3) [m], object frame. The quaternions come out unit and w ≥ 0 from
    :func:`~pbss_engine.transforms.mat_to_quat`, so the poses are built as they are."""
    q = mat_to_quat(rot)
    inv_q = q * np.array([1.0, -1.0, -1.0, -1.0])
    inv_p = -np.einsum("nji,nj->ni", rot, origin)  # −Rᵀ p
    key_fmt = f"{mode}:" + ",".join(["{:.4f}"] * 7)
    out = []
    seen: set[str] = set()
    rows = np.concatenate([origin, q, inv_p, inv_q, sample, width[:, None]], axis=1).tolist()
    for r in rows:
        pi, qi = (r[0], r[1], r[2]), (r[3], r[4], r[5], r[6])
        key = key_fmt.format(pi[0] * 10.0, pi[1] * 10.0, pi[2] * 10.0, *qi)
        out.append(
            Candidate(
                id=candidate_id(mode, key, seen),
                mode=mode,
                width=r[17],
                object_in_gripper=Pose((r[7], r[8], r[9]), (r[10], r[11], r[12], r[13])),
                gripper_in_object=Pose(pi, qi),
                sample_point=(r[14], r[15], r[16]),
            )
        )
    return out


def candidate_id(mode: GraspMode, key: str, seen: set[str]) -> str:
    """A short hash of the mode and the pose rounded to 0.1 mm / 1e-4 (`key`): stable for a seed.
    A repeated key gets a suffix -1, -2, ...; `seen` collects the ids given."""
    base = f"{mode[0]}{hashlib.sha1(key.encode()).hexdigest()[:9]}"
    cid, n = base, 1
    while cid in seen:
        cid, n = f"{base}-{n}", n + 1
    seen.add(cid)
    return cid
