"""Other tools' grasp files: read them into ``g_ref`` poses, and write datasets their loaders read.

Readers (:func:`read_grasps`), one per format, each as the format's public documentation and
loader describe it (docs/interchange.md):

- ``acronym``: ACRONYM (Eppner et al., ICRA 2021) ``.h5`` — ``grasps/transforms`` (n, 4, 4) and
  ``grasps/qualities/flex/object_in_gripper`` (n,), ``object/file`` and ``object/scale`` — or its
  ``.json`` — ``transforms``, ``quality_flex_object_in_gripper``, ``object``, ``object_scale``.
  Poses are the Panda hand frame in the object.
- ``graspgen``: GraspGen's per-object JSON — ``object.file``, ``object.scale``,
  ``grasps.transforms`` (n, 4, 4, the gripper's base link in the object) and
  ``grasps.object_in_gripper`` (n,) booleans.
- ``mgg``: MultiGripperGrasp's JSON — ``gripper``, ``object_id``, ``pose`` (n, 7: position [m] and
  quaternion w x y z of the gripper in the object frame), optional ``result`` (1 passed, 0 failed).
- PBSS's own ``grasps.xml`` (``pbss-xml``), ``grasps.h5`` (``pbss-h5``), ``candidates.json``
  (``pbss-candidates``): already ``g_ref``.
- ``npy``: a plain (n, 4, 4) array; its frame must be named (``frame=``, ``--frame``).

A file's poses are in the frame the gripper declares for the format (:mod:`pbss_engine.gripper.frames`);
a frame that cannot be known is refused with a message naming ``--frame``.

Writers (:func:`export_run`): ``acronym`` (.h5 or .json), ``graspgen`` (.json), ``mgg`` (.json)
from a finished run folder, one row per validated candidate in the run's order, in the format's
key names and gripper frame, with ``g_ref`` kept beside under PBSS's own keys, the mesh path
relative to a root, the object's scale, and a record that the labels come from PBSS's MuJoCo
trials (not FleX or Isaac).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, get_args

import numpy as np

from pbss_engine.errors import InputError
from pbss_engine.fileio import atomic_write_bytes
from pbss_engine.gripper.frames import check_transforms, from_gref, gripper_frames, to_gref
from pbss_engine.gripper.registry import G_REF, Gripper, gripper_names, load_gripper
from pbss_engine.io.results import read_results
from pbss_engine.io.run_record import RunRecord, read_run_record
from pbss_engine.metric.protocol import MetricColumn, columns_from_json, columns_json, write_h5_qualities
from pbss_engine.transforms import mat_to_quat, quat_normalize, quat_to_mat

ReadFormat = Literal["acronym", "graspgen", "mgg", "pbss-xml", "pbss-h5", "pbss-candidates", "npy"]
ExportFormat = Literal["acronym", "graspgen", "mgg"]
READ_FORMATS: tuple[str, ...] = get_args(ReadFormat)
EXPORT_FORMATS: tuple[str, ...] = get_args(ExportFormat)
PBSS_FORMATS = ("pbss-xml", "pbss-h5", "pbss-candidates")
FRAME_FORMAT = {"acronym": "acronym", "graspgen": "graspgen", "mgg": "mgg"}  # format -> the key in pbss_formats

# the gripper names other datasets use, and the PBSS gripper each is
FILE_GRIPPERS = {"panda": "franka_hand", "franka_panda": "franka_hand", "franka": "franka_hand",
                 "franka_hand": "franka_hand", "robotiq_2f85": "robotiq_2f85", "robotiq_2f_85": "robotiq_2f85",
                 "robotiq_2f-85": "robotiq_2f85"}
# what each format calls a PBSS gripper on export
EXPORT_GRIPPER_NAME = {"acronym": {"franka_hand": "panda"}, "mgg": {"franka_hand": "franka_panda"}, "graspgen": {}}

LABEL_SOURCE = ("labels from PBSS: MuJoCo trials scored by PBSS's movement metric (1 = outcome good), "
                "not FleX (ACRONYM) or Isaac Sim (GraspGen, MultiGripperGrasp)")


@dataclass(frozen=True)
class ExternalGrasps:
    """Grasps read from a file.

    transforms: (n, 4, 4) float64, g_ref in the object frame [m]; raw_transforms: the same poses as
    the file has them (``frame`` in the object). labels: (n,) bool, the file's own success labels,
    or None. object_file / scale: what the file names, or None. gripper: the PBSS gripper the frame
    was resolved with ("" when the file is g_ref and names none).
    """

    transforms: np.ndarray
    raw_transforms: np.ndarray
    labels: np.ndarray | None
    frame: str
    format: str
    source: Path
    gripper: str
    object_file: str | None = None
    scale: float | None = None
    file_gripper: str | None = None

    def __len__(self) -> int:
        return len(self.transforms)


@dataclass(frozen=True)
class _Raw:
    transforms: Any
    labels: Any | None
    object_file: str | None
    scale: float | None
    file_gripper: str | None


# -- format detection and the readers ---------------------------------------------------------


def _load_json(p: Path) -> Any:
    try:
        return json.loads(p.read_text())
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(f"cannot read grasps file '{p}': {e}") from None
    except json.JSONDecodeError as e:
        raise InputError(f"'{p}' is not valid JSON ({e}): give an ACRONYM, GraspGen or MultiGripperGrasp JSON") from None


def _json_format(doc: Any, p: Path) -> str:
    if isinstance(doc, dict):
        if "transforms" in doc:
            return "acronym"
        if isinstance(doc.get("grasps"), dict):
            return "graspgen"
        if "pose" in doc:
            return "mgg"
        if "candidates" in doc:
            return "pbss-candidates"
    keys = ", ".join(sorted(doc)[:8]) if isinstance(doc, dict) else type(doc).__name__
    raise InputError(f"'{p}' is no grasp JSON PBSS knows (top level: {keys}): expected ACRONYM (transforms), "
                     "GraspGen (grasps.transforms), MultiGripperGrasp (pose) or PBSS candidates; "
                     f"name it with --format ({', '.join(READ_FORMATS)})")


def _h5_format(p: Path) -> str:
    import h5py

    try:
        with h5py.File(p, "r") as f:
            if "grasps/qualities/flex/object_in_gripper" in f:
                return "acronym"
            if "grasps/qualities/pbss" in f:
                return "pbss-h5"
            if "grasps/transforms" in f:
                return "acronym"
            keys = ", ".join(sorted(f.keys())[:8])
    except OSError as e:
        raise InputError(f"cannot read HDF5 grasps '{p}': {e}") from None
    raise InputError(f"'{p}' has no grasps/transforms (top level: {keys or 'empty'}): "
                     "give an ACRONYM-layout .h5 or PBSS's grasps.h5")


def detect_format(path: Path) -> str:
    """The format of a grasp file, from its suffix and keys."""
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix in (".h5", ".hdf5"):
        return _h5_format(p)
    if suffix == ".json":
        return _json_format(_load_json(p), p)
    if suffix == ".xml":
        return "pbss-xml"
    if suffix == ".npy":
        return "npy"
    raise InputError(f"unknown grasp file format '{suffix or p.name}' ({p}): give .h5/.json (ACRONYM, GraspGen, "
                     f"MultiGripperGrasp), .xml (PBSS), or .npy, or name it with --format ({', '.join(READ_FORMATS)})")


def _key(doc: Any, path: str, p: Path, fmt: str) -> Any:
    cur = doc
    for k in path.split("."):
        if not isinstance(cur, dict) or k not in cur:
            raise InputError(f"'{p}' ({fmt}) has no '{path}': a {fmt} file needs it (docs/interchange.md)")
        cur = cur[k]
    return cur


def _array(value: Any, p: Path, what: str) -> np.ndarray:
    try:
        return np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"'{p}': {what} is not a numeric array (ragged or non-numbers)") from None


def _read_acronym(p: Path) -> _Raw:
    if p.suffix.lower() == ".json":
        doc = _load_json(p)
        t = _array(_key(doc, "transforms", p, "ACRONYM JSON"), p, "transforms")
        lab = doc.get("quality_flex_object_in_gripper")
        obj, scale = doc.get("object"), doc.get("object_scale")
        return _Raw(t, None if lab is None else _array(lab, p, "quality_flex_object_in_gripper"),
                    str(obj) if obj is not None else None, float(scale) if scale is not None else None,
                    str(doc["gripper"]) if isinstance(doc.get("gripper"), str) else None)
    import h5py

    def text(v: Any) -> str:
        v = v[()] if hasattr(v, "shape") else v
        return v.decode() if isinstance(v, bytes) else str(v)

    try:
        with h5py.File(p, "r") as f:
            if "grasps/transforms" not in f:
                raise InputError(f"'{p}' (ACRONYM .h5) has no 'grasps/transforms': an ACRONYM file needs it")
            t = np.asarray(f["grasps/transforms"][()], dtype=np.float64)
            key = "grasps/qualities/flex/object_in_gripper"
            lab = np.asarray(f[key][()], dtype=np.float64) if key in f else None
            obj = text(f["object/file"]) if "object/file" in f else None
            scale = float(f["object/scale"][()]) if "object/scale" in f else None
            grip = text(f["gripper/type"]) if "gripper/type" in f else None
    except OSError as e:
        raise InputError(f"cannot read HDF5 grasps '{p}': {e}") from None
    return _Raw(t, lab, obj, scale, grip)


def _read_graspgen(p: Path) -> _Raw:
    doc = _load_json(p)
    t = _array(_key(doc, "grasps.transforms", p, "GraspGen JSON"), p, "grasps.transforms")
    lab = doc["grasps"].get("object_in_gripper")
    obj = doc.get("object") if isinstance(doc.get("object"), dict) else {}
    scale = obj.get("scale")
    return _Raw(t, None if lab is None else _array(lab, p, "grasps.object_in_gripper"),
                str(obj["file"]) if "file" in obj else None, float(scale) if scale is not None else None,
                str(doc["gripper"]) if isinstance(doc.get("gripper"), str) else None)


def _read_mgg(p: Path) -> _Raw:
    doc = _load_json(p)
    pose = _array(_key(doc, "pose", p, "MultiGripperGrasp JSON"), p, "pose")
    if pose.ndim != 2 or pose.shape[1] != 7:
        raise InputError(f"'{p}': MultiGripperGrasp 'pose' must be (n, 7) (x y z, quaternion w x y z), got {pose.shape}")
    if not np.isfinite(pose).all():
        raise InputError(f"'{p}': pose {int(np.argmax(~np.isfinite(pose).all(axis=1)))} holds NaN or infinity: remove it")
    norms = np.linalg.norm(pose[:, 3:], axis=1)
    if np.any(np.abs(norms - 1.0) > 1e-3):
        i = int(np.argmax(np.abs(norms - 1.0)))
        raise InputError(f"'{p}': pose {i} has a quaternion of norm {norms[i]:.6g}, not a rotation: "
                         "MultiGripperGrasp poses are x y z + a unit quaternion w x y z")
    t = np.tile(np.eye(4), (len(pose), 1, 1))
    t[:, :3, :3] = quat_to_mat(quat_normalize(pose[:, 3:]))
    t[:, :3, 3] = pose[:, :3]
    lab = doc.get("result")
    obj = doc.get("object_id")
    return _Raw(t, None if lab is None else _array(lab, p, "result"), str(obj) if obj is not None else None, None,
                str(doc["gripper"]) if doc.get("gripper") is not None else None)


def _read_pbss_xml(p: Path) -> _Raw:
    from pbss_engine.io.grasps import read_grasps_xml

    gs = read_grasps_xml(p)
    t = np.array([g.gripper_in_object.as_matrix() for g in gs.grasps]).reshape(-1, 4, 4)
    return _Raw(t, np.ones(len(t)), gs.object or None, gs.scale, gs.gripper or None)


def _read_pbss_h5(p: Path) -> _Raw:
    from pbss_engine.io.grasps import read_grasps_h5

    h = read_grasps_h5(p)
    return _Raw(h.transforms, np.asarray(h.object_in_gripper, np.float64), str(h.obj.get("file") or "") or None,
                _float(h.obj.get("scale")), str(h.gripper.get("type") or "") or None)


def _float(v: object) -> float | None:
    return None if v is None else float(v)  # type: ignore[arg-type]


def _read_candidates(p: Path) -> _Raw:
    from pbss_engine.io.candidates import load_candidates

    cf = load_candidates(p)
    t = np.array([c.gripper_in_object.as_matrix() for c in cf.candidates]).reshape(-1, 4, 4)
    return _Raw(t, None, cf.object or None, cf.scale, cf.gripper or None)


def _read_npy(p: Path) -> _Raw:
    try:
        a = np.load(p, allow_pickle=False)
    except (OSError, ValueError) as e:
        raise InputError(f"cannot read '{p}' as a numpy array: {e}") from None
    return _Raw(a, None, None, None, None)


_READERS = {"acronym": _read_acronym, "graspgen": _read_graspgen, "mgg": _read_mgg, "pbss-xml": _read_pbss_xml,
            "pbss-h5": _read_pbss_h5, "pbss-candidates": _read_candidates, "npy": _read_npy}


def _pbss_gripper(name: str | None) -> str | None:
    if not name:
        return None
    if name in gripper_names():
        return name
    return FILE_GRIPPERS.get(name.lower())


def _check_labels(labels: np.ndarray, n: int, p: Path) -> np.ndarray:
    lab = np.asarray(labels, dtype=np.float64).reshape(-1)
    if lab.shape != (n,):
        raise InputError(f"'{p}': {lab.size} labels for {n} grasps: the file's labels must have one value per grasp")
    if not np.isfinite(lab).all():
        raise InputError(f"'{p}': label {int(np.argmax(~np.isfinite(lab)))} is NaN or infinite")
    return lab > 0.5


def resolve_frame(fmt: str, frame: str | None, gripper: Gripper | None, *, where: str) -> str:
    """The frame a file's poses are in: ``frame`` when given, else what ``gripper`` declares for ``fmt``."""
    if frame:
        return frame
    if fmt in PBSS_FORMATS:
        return G_REF
    if fmt == "npy":
        raise InputError(f"{where}: a .npy holds no frame: name it with --frame (g_ref, or a frame the gripper "
                         "declares, e.g. acronym for franka_hand)")
    if gripper is None:
        raise InputError(f"{where}: the file does not name a gripper PBSS knows, so its frame cannot be inferred: "
                         f"pass --gripper (one of {', '.join(gripper_names())}) or --frame")
    frames = gripper_frames(gripper)
    name = frames.for_format(FRAME_FORMAT[fmt])
    if name is None:
        raise InputError(f"{where}: gripper '{gripper.name}' declares no frame for {fmt} files, so the poses' frame "
                         f"cannot be inferred: pass --frame (one of {', '.join(frames.names)})")
    return name


def read_grasps(path: Path, *, frame: str | None = None, fmt: str | None = None,
                gripper: str | Gripper | None = None) -> ExternalGrasps:
    """Grasps of a file, as g_ref poses in the object frame.

    fmt: one of :data:`READ_FORMATS` (default: from the suffix and keys). frame: the frame of the
    file's poses (default: the one the gripper declares for the format; g_ref for PBSS's files;
    required for .npy). gripper: a PBSS gripper name or :class:`Gripper` (default: the one the
    file names, e.g. ACRONYM's ``panda`` is ``franka_hand``).
    """
    p = Path(path)
    if not p.is_file():
        raise InputError(f"grasps file '{p}' does not exist: give an ACRONYM, GraspGen, MultiGripperGrasp or PBSS file")
    if fmt is not None and fmt not in READ_FORMATS:
        raise InputError(f"unknown grasp format '{fmt}': choose one of {', '.join(READ_FORMATS)}")
    fmt = fmt or detect_format(p)
    raw = _READERS[fmt](p)
    where = f"'{p}' ({fmt})"
    t = check_transforms(raw.transforms, where=where)
    labels = None if raw.labels is None else _check_labels(raw.labels, len(t), p)
    g: Gripper | None
    if isinstance(gripper, Gripper):
        g = gripper
    else:
        name = gripper or _pbss_gripper(raw.file_gripper)
        if name is None and fmt == "acronym" and not raw.file_gripper:
            name = "franka_hand"  # ACRONYM's grasps are all Panda grasps: its JSON files name no gripper
        g = load_gripper(name) if name else None
    name = resolve_frame(fmt, frame, g, where=where)
    if name == G_REF:
        gref = t
    else:
        if g is None:
            raise InputError(f"{where}: frame '{name}' is a gripper's frame, and the file names no gripper PBSS "
                             f"knows: pass --gripper (one of {', '.join(gripper_names())})")
        gref = to_gref(t, gripper_frames(g).get(name))
    return ExternalGrasps(transforms=gref, raw_transforms=t, labels=labels, frame=name, format=fmt, source=p,
                          gripper=g.name if g is not None else "", object_file=raw.object_file, scale=raw.scale,
                          file_gripper=raw.file_gripper)


# -- writers ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class ExportRows:
    """A run's rows for export: ``gref`` (n, 4, 4) g_ref in the object, ``label`` (n,) bool."""

    ids: list[str]
    gref: np.ndarray
    label: np.ndarray
    outcome: list[str]
    kind: list[str]
    mode: list[str]
    score: np.ndarray
    width: np.ndarray
    metrics: list[MetricColumn] = field(default_factory=list)  # the run's extra metrics per row (metric.extra)


def run_rows(run_dir: Path, *, with_discovered: bool = False) -> ExportRows:
    """One row per validated candidate, in the run's order (label 1 = outcome good), then, with
    ``with_discovered``, each discovered grasp's settled pose (label 1)."""
    from pbss_engine.transforms import Pose

    folder = Path(run_dir)
    if not (folder / "run.json").is_file():
        raise InputError(f"'{folder}' is not a finished PBSS run (no run.json): give the --out folder of "
                         "`pbss run` or `pbss validate`")
    from pbss_engine.io.candidates import load_candidates

    cands = load_candidates(folder / "candidates.json").candidates
    saved = read_results(folder / "results.json")
    res = {c.id: c.row for c in saved.candidates}
    values: list[dict[str, Any] | None] = []  # per row, its trial's extra metrics (results.json's "metrics")
    ids: list[str] = []
    mode: list[str] = []
    mats, label, outcome, kind, score, width = [], [], [], [], [], []
    extra = []
    for c in cands:
        r = res.get(c.id)
        if r is None:
            continue
        ids.append(c.id)
        mats.append(c.gripper_in_object.as_matrix())
        label.append(r["outcome"] == "good")
        outcome.append(r["outcome"])
        kind.append("attempt")
        mode.append(c.mode)
        score.append(float(r["score"]))
        width.append(float(c.width))
        values.append(r.get("metrics"))
        if with_discovered and r["outcome"] == "discovered":
            extra.append((c, r))
    for c, r in extra:
        ids.append(c.id + "d")
        mats.append(Pose.from_json(r["final_pose"]).inverse().as_matrix())
        label.append(True)
        outcome.append("discovered")
        kind.append("discovered")
        mode.append(c.mode)
        score.append(float(r["per_gravity"][r["worst_gravity"]]["second_half"]))
        width.append(float(c.width))
        values.append(((r.get("confirmation") or {}).get("result") or {}).get("metrics"))  # its confirmation's
    return ExportRows(ids, np.array(mats).reshape(-1, 4, 4), np.array(label, bool), outcome, kind, mode,
                      np.array(score, np.float64), np.array(width, np.float64),
                      columns_from_json(saved.extra_metrics or {}, values))


def relative_mesh_path(mesh: str, root: Path | None) -> str:
    """The mesh path as the datasets store it: relative to ``root`` (default: the mesh's own folder)."""
    m = Path(mesh).resolve()
    r = Path(root).resolve() if root is not None else m.parent
    rel = os.path.relpath(m, r)
    if rel.startswith(".."):
        raise InputError(f"the mesh '{m}' is not under --mesh-root '{r}': give a root folder that contains it")
    return Path(rel).as_posix()


def _pbss_record(run: RunRecord, frame: str, frame_doc: str) -> dict[str, Any]:
    return {"generator": run.generator, "label_source": LABEL_SOURCE,
            "simulator": f"MuJoCo {run.versions.get('mujoco', '?')}", "frame": frame, "frame_doc": frame_doc,
            "g_ref": "PBSS g_ref: origin at the pad midpoint (fingers closed), +Z fingertips->palm, closing along Y",
            "gripper": run.gripper.name, "config_digest": run.config_digest}


def export_run(run_dir: Path, fmt: str, out: Path, *, mesh_root: Path | None = None, frame: str | None = None,
               with_discovered: bool = False) -> Path:
    """Write a finished run as ``fmt`` (acronym .h5/.json, graspgen .json, mgg .json) at ``out``.

    Transforms are in the gripper's frame for ``fmt`` (or ``frame``); g_ref is kept beside them.
    Returns the path written.
    """
    if fmt not in EXPORT_FORMATS:
        raise InputError(f"unknown export format '{fmt}': choose one of {', '.join(EXPORT_FORMATS)}")
    out = Path(out)
    suffixes = (".h5", ".json") if fmt == "acronym" else (".json",)
    if out.suffix.lower() not in suffixes:
        raise InputError(f"--out '{out}' for {fmt} must end in {' or '.join(suffixes)}")
    folder = Path(run_dir)
    rows = run_rows(folder, with_discovered=with_discovered)
    run = read_run_record(folder)
    gripper = load_gripper(run.config["gripper"])
    name = resolve_frame(fmt, frame, gripper, where=f"export of '{folder}' as {fmt}")
    fr = gripper_frames(gripper).get(name)
    t = from_gref(rows.gref, fr)
    mesh = relative_mesh_path(run.object.path, mesh_root)
    scale = run.object.scale
    gname = EXPORT_GRIPPER_NAME[fmt].get(gripper.name, gripper.name)
    record = _pbss_record(run, name, fr.doc)
    if fmt == "acronym" and out.suffix.lower() == ".h5":
        _write_acronym_h5(out, t, rows, mesh=mesh, scale=scale, gripper=gname, record=record, run=run)
        return out
    per_row = {"id": rows.ids, "g_ref": rows.gref.tolist(), "outcome": rows.outcome, "kind": rows.kind,
               "mode": rows.mode, "score": rows.score.tolist(), "width": rows.width.tolist(),
               **columns_json(rows.metrics)}
    pbss = {**record, **per_row}
    doc: dict[str, Any]
    if fmt == "acronym":
        doc = {"object": mesh, "object_scale": scale, "gripper": gname, "transforms": t.tolist(),
               "quality_flex_object_in_gripper": rows.label.astype(int).tolist(),
               "object_mass": run.scene.mass_kg, "pbss": pbss}
    elif fmt == "graspgen":
        doc = {"object": {"file": mesh, "scale": scale},
               "grasps": {"transforms": t.tolist(), "object_in_gripper": rows.label.tolist()},
               "gripper": gname, "pbss": pbss}
    else:  # mgg: x y z + quaternion w x y z of the gripper in the object frame
        q = mat_to_quat(t[:, :3, :3]) if len(t) else np.zeros((0, 4))
        pose = np.concatenate([t[:, :3, 3], q], axis=1)
        doc = {"gripper": gname, "object_id": Path(mesh).stem, "pose": pose.tolist(),
               "result": rows.label.astype(int).tolist(), "test_type": "pbss", "controller": "pbss",
               "object_file": mesh, "object_scale": scale, "pbss": pbss}
    atomic_write_bytes(out, json.dumps(doc).encode())
    return out


def export_dataset(dataset_dir: Path, fmt: str, out_dir: Path, *, mesh_root: Path | None = None,
                   frame: str | None = None, with_discovered: bool = False) -> list[Path]:
    """Every finished object of a ``pbss batch`` dataset (its sub-folders with a run.json), one
    file each in ``out_dir`` named after the object's folder, as :func:`export_run` writes it
    (ACRONYM and GraspGen datasets are folders of per-object files). Returns the paths written."""
    folder = Path(dataset_dir)
    runs = sorted(p.parent for p in folder.glob("*/run.json"))
    if not runs:
        raise InputError(f"'{folder}' holds no finished run (no run.json in it or its sub-folders): give a run "
                         "folder or a `pbss batch` dataset")
    ext = "h5" if fmt == "acronym" else "json"
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    return [export_run(r, fmt, out / f"{r.name}.{ext}", mesh_root=mesh_root, frame=frame,
                       with_discovered=with_discovered) for r in runs]


def _write_acronym_h5(out: Path, t: np.ndarray, rows: ExportRows, *, mesh: str, scale: float, gripper: str,
                      record: dict[str, Any], run: RunRecord) -> None:
    import io

    import h5py

    buf = io.BytesIO()
    s = h5py.string_dtype()
    with h5py.File(buf, "w", track_order=True) as f:
        for k in ("generator", "label_source", "simulator", "frame", "frame_doc", "g_ref"):
            f.attrs[k] = record[k]
        g = f.create_group("grasps")
        g.create_dataset("transforms", data=t)
        flex = g.create_group("qualities/flex")
        flex.attrs["label_source"] = LABEL_SOURCE  # the key name ACRONYM's loader reads; the labels are PBSS's
        ds = flex.create_dataset("object_in_gripper", data=rows.label.astype(np.float64))
        ds.attrs["label_source"] = LABEL_SOURCE
        q = g.create_group("qualities/pbss")
        q.create_dataset("object_in_gripper", data=rows.label.astype(np.int8))
        q.create_dataset("score", data=rows.score)
        pb = g.create_group("pbss")
        pb.attrs["g_ref"] = record["g_ref"]
        pb.create_dataset("g_ref", data=rows.gref)
        for key, values in (("id", rows.ids), ("outcome", rows.outcome), ("kind", rows.kind), ("mode", rows.mode)):
            pb.create_dataset(key, data=np.array(values, dtype=object), dtype=s)
        pb.create_dataset("width", data=rows.width)
        write_h5_qualities(g, rows.metrics)
        o = f.create_group("object")
        o.create_dataset("file", data=mesh, dtype=s)
        o.create_dataset("scale", data=scale)
        o.create_dataset("mass", data=run.scene.mass_kg)
        phys = run.config.get("physics", {})
        for k in ("density", "friction"):
            if f"object_{k}" in phys:
                o.create_dataset(k, data=float(phys[f"object_{k}"]))
        gr = f.create_group("gripper")
        gr.create_dataset("type", data=gripper, dtype=s)
        gr.create_dataset("configuration", data=np.array([run.gripper.max_opening_m / 2.0]))
    atomic_write_bytes(out, buf.getvalue())
