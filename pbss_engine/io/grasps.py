"""Datasets: ``grasps.xml`` (PBSS's own format), ``grasps.npz`` (arrays learners load directly),
``grasps.h5`` (ACRONYM's layout, with the rejected attempts) and a batch's flat table (CSV or
Parquet), each written and read here.

Every pose is the object's mesh frame (the mesh file's own origin, after scaling) in ``g_ref``,
plus its inverse; positions in metres, quaternions wxyz.
"""

from __future__ import annotations

import enum
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pbss_engine.errors import InputError
from pbss_engine.fileio import atomic_write_bytes
from pbss_engine.io.candidates import parse_mode
from pbss_engine.metric.protocol import MetricColumn, npz_arrays, write_h5_qualities
from pbss_engine.sampling import GraspMode
from pbss_engine.transforms import Pose

FRAME_NOTE = "g_ref: origin at the pad midpoint (fingers closed), +Z fingertips->palm, fingers close along +-Y"


class GraspKind(str, enum.Enum):
    """What a row of a grasp file stands for (its ``kind``).

    grasps.xml and grasps.npz (the dataset) hold GOOD and DISCOVERED rows; grasps.h5 follows them
    with the rejected attempts (every other kind but REFERENCE; PREFILTERED rows only with the pre-filter); an analytic reference set
    (``pbss evaluate``'s ground truth) is all REFERENCE.
    """

    GOOD = "good"  # held under every gravity direction from the candidate pose
    DISCOVERED = "discovered"  # a discovered pose whose confirmation trial was good (id ``<candidate>d``)
    UNSETTLED = "unsettled"  # a discovered candidate's starting pose: the object moved before it settled
    UNCONFIRMED = "unconfirmed"  # a discovered pose whose confirmation was not good (id ``<candidate>d``)
    BAD = "bad"  # the outcomes of rejected candidates, as metric.Outcome names them
    FALL = "fall"
    UNSTABLE = "unstable"
    REFERENCE = "reference"  # an analytic reference grasp (eval_similarity)
    PREFILTERED = "prefiltered"  # set aside by the pre-filter before physics: a predicted failure, never simulated

    def __str__(self) -> str:
        return self.value

    @property
    def confirms(self) -> bool:
        """Whether the row is a discovered pose, whose id is ``<the candidate that discovered it>d``."""
        return self in (GraspKind.DISCOVERED, GraspKind.UNCONFIRMED)

    @classmethod
    def parse(cls, value: str, *, where: str) -> GraspKind:
        try:
            return cls(value)
        except ValueError:
            raise InputError(f"{where} has kind '{value}': expected one of {', '.join(k.value for k in cls)}") from None


@dataclass(frozen=True)
class Grasp:
    id: str
    kind: GraspKind
    mode: GraspMode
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
            {"id": g.id, "kind": g.kind.value, "mode": g.mode, "score": f"{g.score:.6f}", "width": f"{g.width:.6f}"},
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
        gid = el.get("id", str(len(grasps)))
        grasps.append(
            Grasp(
                id=gid,
                kind=GraspKind.parse(el.get("kind", "good"), where=f"grasp '{gid}' in '{p}'"),
                mode=parse_mode(el.get("mode", "outer"), where=f"grasp '{gid}' in '{p}'"),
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


def write_grasps_npz(path: Path, gs: GraspSet, *, metrics: Sequence[MetricColumn] = ()) -> None:
    """Arrays: ``gripper_in_object`` and ``object_in_gripper`` (n, 4, 4), ``width``, ``score``,
    ``kind``, ``mode``, ``id`` (n,) and scalars ``object``, ``gripper``, ``scale``; the file's bytes
    depend only on the grasps (no zip timestamps). ``metrics``: the extra metrics' columns, one
    (n,) float64 array ``<metric>.<field>`` each (NaN where not defined)."""
    from pbss_engine.cache import npz_bytes

    n = len(gs.grasps)
    arrays = {
        "object_in_gripper": np.array([g.object_in_gripper.as_matrix() for g in gs.grasps]).reshape(n, 4, 4),
        "gripper_in_object": np.array([g.gripper_in_object.as_matrix() for g in gs.grasps]).reshape(n, 4, 4),
        "width": np.array([g.width for g in gs.grasps]),
        "score": np.array([g.score for g in gs.grasps]),
        "kind": np.array([g.kind.value for g in gs.grasps], dtype=str),
        "mode": np.array([g.mode for g in gs.grasps], dtype=str),
        "id": np.array([g.id for g in gs.grasps], dtype=str),
        "object": np.array(gs.object),
        "gripper": np.array(gs.gripper),
        "scale": np.array(gs.scale),
        **npz_arrays(metrics),
    }
    atomic_write_bytes(Path(path), npz_bytes(arrays))


@dataclass(frozen=True, eq=False)
class NpzGrasps:
    """grasps.npz read back, as the arrays it holds: ``object_in_gripper`` and ``gripper_in_object``
    (n, 4, 4) [m], ``width`` [m] and ``score`` (n,), ``kind``, ``mode``, ``id`` (n,) str."""

    id: np.ndarray
    kind: np.ndarray
    mode: np.ndarray
    score: np.ndarray
    width: np.ndarray
    object_in_gripper: np.ndarray
    gripper_in_object: np.ndarray
    object: str
    gripper: str
    scale: float

    def __len__(self) -> int:
        return len(self.id)


def read_grasps_npz(path: Path) -> NpzGrasps:
    p = Path(path)
    try:
        with np.load(p, allow_pickle=False) as z:
            return NpzGrasps(id=z["id"].astype(str), kind=z["kind"].astype(str), mode=z["mode"].astype(str),
                             score=z["score"].astype(float), width=z["width"].astype(float),
                             object_in_gripper=z["object_in_gripper"].reshape(-1, 4, 4),
                             gripper_in_object=z["gripper_in_object"].reshape(-1, 4, 4),
                             object=str(z["object"]) if "object" in z.files else "",
                             gripper=str(z["gripper"]) if "gripper" in z.files else "",
                             scale=float(z["scale"]) if "scale" in z.files else 1.0)
    except (OSError, ValueError, KeyError, EOFError) as e:
        raise InputError(f"cannot read grasps '{p}' ({type(e).__name__}: {e}): is it a PBSS grasps.npz?") from None


# -- ACRONYM-style HDF5 and the flat table ---------------------------------------------------------

H5_SOURCE = "pbss"  # the quality group: grasps/qualities/pbss/...


def write_grasps_h5(
    path: Path,
    gs: GraspSet,
    *,
    rejected: Sequence[Grasp],
    obj: dict[str, object],
    gripper: dict[str, object],
    reasons: Sequence[str] | None = None,
    contacts: Sequence[tuple[int, int, int]] | None = None,
    metrics: Sequence[MetricColumn] = (),
) -> None:
    """One object's grasps, ACRONYM's layout (Eppner et al., ICRA 2021), written atomically.

    Rows are the dataset's grasps (``gs``: good and discovered, as in grasps.xml) followed by the
    rejected attempts (bad, fall, unstable candidates, and a discovered candidate's starting pose),
    so a learner sees positives and negatives. ``grasps/transforms`` (n, 4, 4) is g_ref in the
    object's mesh frame [m]; ``grasps/qualities/pbss/object_in_gripper`` (n,) is 1 exactly for the
    rows of grasps.xml; ``.../score`` the PBSS score. ``grasps/pbss/{id,kind,mode,width}`` say which
    candidate each row is. ``obj``: file, scale, density, friction, mass (+ anything else, stored as
    ``object/<key>``); ``gripper``: type, configuration, and extras under ``gripper/``.
    reasons: per rejected attempt, why it is not a grasp (``grasps/pbss/reason``, "" for the grasps:
    dropped, pivoted, slid, crept, unstable, or why a discovered pose was not confirmed);
    ``grasps/pbss/confirms`` names, for a discovered or unconfirmed row (id ``<candidate>d``), the
    candidate whose trial discovered it ("" for other rows). contacts: per row (grasps, then rejected),
    the contacts of the left finger, right finger and palm at the trial's last record
    (``grasps/pbss/finger_contacts_end``, (n, 3) int). metrics: per row, the extra metrics' columns,
    each at ACRONYM's place for a quality, ``grasps/qualities/<metric>/<field>`` (with its unit).
    """
    import io

    import h5py

    rows = [*gs.grasps, *rejected]
    n = len(rows)
    label = np.array([1] * len(gs.grasps) + [0] * len(rejected), np.int8)
    buf = io.BytesIO()
    with h5py.File(buf, "w", track_order=True) as f:
        f.attrs["generator"] = gs.generator
        f.attrs["frame"] = FRAME_NOTE
        g = f.create_group("grasps")
        g.create_dataset("transforms", data=np.array([r.gripper_in_object.as_matrix() for r in rows]).reshape(n, 4, 4))
        q = g.create_group(f"qualities/{H5_SOURCE}")
        q.create_dataset("object_in_gripper", data=label)
        q.create_dataset("score", data=np.array([r.score for r in rows], np.float64))
        p = g.create_group(H5_SOURCE)
        for key, values in (("id", [r.id for r in rows]), ("kind", [r.kind.value for r in rows]), ("mode", [r.mode for r in rows])):
            p.create_dataset(key, data=np.array(values, dtype=object), dtype=h5py.string_dtype())
        p.create_dataset("width", data=np.array([r.width for r in rows], np.float64))
        if reasons is not None:
            why = ["" for _ in gs.grasps] + list(reasons)
            links = [r.id[:-1] if r.kind.confirms else "" for r in rows]
            for key, values in (("reason", why), ("confirms", links)):
                p.create_dataset(key, data=np.array(values, dtype=object), dtype=h5py.string_dtype())
        if contacts is not None:
            p.create_dataset("finger_contacts_end", data=np.array(contacts, np.int16).reshape(n, 3))
        write_h5_qualities(g, metrics)
        for group, meta in (("object", obj), ("gripper", gripper)):
            grp = f.create_group(group)
            for key, value in meta.items():
                grp.create_dataset(key, data=value if not isinstance(value, str) else np.array(value, dtype=object),
                                   dtype=h5py.string_dtype() if isinstance(value, str) else None)
    atomic_write_bytes(Path(path), buf.getvalue())


@dataclass(frozen=True)
class H5Grasps:
    """An ACRONYM-style file read back: ``transforms`` (n, 4, 4) g_ref in the object frame."""

    transforms: np.ndarray
    object_in_gripper: np.ndarray
    score: np.ndarray
    ids: list[str]
    kinds: list[str]
    modes: list[str]
    widths: np.ndarray
    obj: dict[str, object]
    gripper: dict[str, object]
    reasons: list[str] | None = None  # why each row is not a grasp ("" for grasps); None in older files
    confirms: list[str] | None = None  # the candidate that discovered a discovered/unconfirmed row
    finger_contacts_end: np.ndarray | None = None  # (n, 3) left, right, palm contacts at the end


def read_grasps_h5(path: Path) -> H5Grasps:
    import h5py

    p = Path(path)
    try:
        f = h5py.File(p, "r")
    except OSError as e:
        raise InputError(f"cannot read HDF5 grasps '{p}': {e}") from None

    def text(ds: h5py.Dataset) -> list[str]:
        return [x.decode() if isinstance(x, bytes) else str(x) for x in ds[()]]

    def meta(grp: h5py.Group) -> dict[str, object]:
        out: dict[str, object] = {}
        for k, ds in grp.items():
            v = ds[()]
            out[k] = v.decode() if isinstance(v, bytes) else v
        return out

    with f:
        if "grasps/transforms" not in f:
            raise InputError(f"'{p}' is not an ACRONYM-style grasp file (no grasps/transforms)")
        q = f[f"grasps/qualities/{H5_SOURCE}"]
        pb = f[f"grasps/{H5_SOURCE}"]
        return H5Grasps(
            transforms=f["grasps/transforms"][()],
            object_in_gripper=q["object_in_gripper"][()],
            score=q["score"][()],
            ids=text(pb["id"]),
            kinds=text(pb["kind"]),
            modes=text(pb["mode"]),
            widths=pb["width"][()],
            obj=meta(f["object"]),
            gripper=meta(f["gripper"]),
            reasons=text(pb["reason"]) if "reason" in pb else None,
            confirms=text(pb["confirms"]) if "confirms" in pb else None,
            finger_contacts_end=pb["finger_contacts_end"][()] if "finger_contacts_end" in pb else None,
        )


TABLE_COLUMNS = ("object", "grasp_id", "kind", "mode", "object_in_gripper", "score", "width",
                 "pos_x", "pos_y", "pos_z", "quat_w", "quat_x", "quat_y", "quat_z")


def table_rows(name: str, h5: H5Grasps) -> list[tuple[object, ...]]:
    """One object's rows of the flat grasp table: the gripper in the object frame, m and wxyz."""
    from pbss_engine.transforms import mat_to_quat

    quats = mat_to_quat(h5.transforms[:, :3, :3]) if len(h5.transforms) else np.zeros((0, 4))
    rows = []
    for i in range(len(h5.ids)):
        p, qq = h5.transforms[i, :3, 3], quats[i]
        rows.append((name, h5.ids[i], h5.kinds[i], h5.modes[i], int(h5.object_in_gripper[i]), float(h5.score[i]),
                     float(h5.widths[i]), *map(float, p), *map(float, qq)))
    return rows


def write_table(path: Path, rows: Sequence[tuple[object, ...]], *, fmt: str) -> None:
    """The flat table of a dataset's grasps, CSV or Parquet (pyarrow), written atomically."""
    import io

    if fmt == "csv":
        import csv

        text = io.StringIO()
        w = csv.writer(text, lineterminator="\n")
        w.writerow(TABLE_COLUMNS)
        for r in rows:
            w.writerow([f"{v:.9g}" if isinstance(v, float) else v for v in r])
        atomic_write_bytes(Path(path), text.getvalue().encode())
        return
    if fmt != "parquet":
        raise InputError(f"table format '{fmt}' is unknown: use csv or parquet")
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        from pbss_engine.errors import MissingDependencyError

        raise MissingDependencyError("pyarrow", "the Parquet grasp table", "parquet") from None
    cols: list[list[object]] = [[r[i] for r in rows] for i in range(len(TABLE_COLUMNS))]
    table = pa.table(dict(zip(TABLE_COLUMNS, cols, strict=True)))
    sink = pa.BufferOutputStream()
    pq.write_table(table, sink)
    atomic_write_bytes(Path(path), sink.getvalue().to_pybytes())
