"""Datasets: ``grasps.xml`` (PBSS's own format) and ``grasps.npz`` (arrays learners load directly).

Every pose is the object's mesh frame (the mesh file's own origin, after scaling) in ``g_ref``,
plus its inverse; positions in metres, quaternions wxyz.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pbss_engine.errors import InputError
from pbss_engine.mesh import atomic_write_bytes
from pbss_engine.transforms import Pose

FRAME_NOTE = "g_ref: origin at the pad midpoint (fingers closed), +Z fingertips->palm, fingers close along +-Y"


@dataclass(frozen=True)
class Grasp:
    id: str
    kind: str  # "good" | "discovered"
    mode: str  # "outer" | "inner"
    score: float
    width: float  # m
    object_in_gripper: Pose

    @property
    def gripper_in_object(self) -> Pose:
        return self.object_in_gripper.inverse()


@dataclass(frozen=True)
class GraspSet:
    object: str
    scale: float
    gripper: str
    generator: str
    grasps: list[Grasp]


def _fmt(v: Sequence[float]) -> str:
    return " ".join(f"{x:.9g}" for x in v)


def write_grasps_xml(path: Path, gs: GraspSet) -> None:
    root = ET.Element(
        "grasps",
        {
            "object": gs.object,
            "scale": f"{gs.scale:.9g}",
            "gripper": gs.gripper,
            "units": "m",
            "quat_order": "wxyz",
            "frame": FRAME_NOTE,
            "generator": gs.generator,
            "count": str(len(gs.grasps)),
        },
    )
    for g in gs.grasps:
        el = ET.SubElement(
            root,
            "grasp",
            {"id": g.id, "kind": g.kind, "mode": g.mode, "score": f"{g.score:.6f}", "width": f"{g.width:.6f}"},
        )
        ET.SubElement(el, "object_in_gripper", {"pos": _fmt(g.object_in_gripper.pos), "quat": _fmt(g.object_in_gripper.quat)})
        gi = g.gripper_in_object
        ET.SubElement(el, "gripper_in_object", {"pos": _fmt(gi.pos), "quat": _fmt(gi.quat)})
    ET.indent(root)
    data = ET.tostring(root, encoding="utf-8", xml_declaration=True) + b"\n"
    atomic_write_bytes(Path(path), data)


def read_grasps_xml(path: Path) -> GraspSet:
    p = Path(path)
    try:
        root = ET.parse(p).getroot()
    except (OSError, ET.ParseError) as e:
        raise InputError(f"cannot read grasps XML '{p}': {e}") from None
    if root.tag != "grasps":
        raise InputError(f"'{p}' is not a PBSS grasps XML (root <{root.tag}>, expected <grasps>)")
    grasps: list[Grasp] = []
    for el in root.iter("grasp"):
        og = el.find("object_in_gripper")
        if og is not None:
            pose = Pose.from_arrays([float(x) for x in og.get("pos", "").split()], [float(x) for x in og.get("quat", "").split()])
        else:
            gi = el.find("gripper_in_object")
            if gi is None:
                raise InputError(f"grasp '{el.get('id')}' in '{p}' has no pose")
            pose = Pose.from_arrays(
                [float(x) for x in gi.get("pos", "").split()], [float(x) for x in gi.get("quat", "").split()]
            ).inverse()
        grasps.append(
            Grasp(
                id=el.get("id", str(len(grasps))),
                kind=el.get("kind", "good"),
                mode=el.get("mode", "outer"),
                score=float(el.get("score", "1")),
                width=float(el.get("width", "0")),
                object_in_gripper=pose,
            )
        )
    return GraspSet(
        object=root.get("object", ""),
        scale=float(root.get("scale", "1")),
        gripper=root.get("gripper", ""),
        generator=root.get("generator", ""),
        grasps=grasps,
    )


def write_grasps_npz(path: Path, gs: GraspSet) -> None:
    """Arrays: ``gripper_in_object`` and ``object_in_gripper`` (n, 4, 4), ``width``, ``score``,
    ``kind``, ``mode``, ``id`` (n,) and scalars ``object``, ``gripper``, ``scale``."""
    import io

    n = len(gs.grasps)
    arrays = {
        "object_in_gripper": np.array([g.object_in_gripper.as_matrix() for g in gs.grasps]).reshape(n, 4, 4),
        "gripper_in_object": np.array([g.gripper_in_object.as_matrix() for g in gs.grasps]).reshape(n, 4, 4),
        "width": np.array([g.width for g in gs.grasps]),
        "score": np.array([g.score for g in gs.grasps]),
        "kind": np.array([g.kind for g in gs.grasps], dtype=str),
        "mode": np.array([g.mode for g in gs.grasps], dtype=str),
        "id": np.array([g.id for g in gs.grasps], dtype=str),
        "object": np.array(gs.object),
        "gripper": np.array(gs.gripper),
        "scale": np.array(gs.scale),
    }
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)  # type: ignore[arg-type]
    atomic_write_bytes(Path(path), buf.getvalue())
