"""``pbss validate``: PBSS's trial and metric on grasps given from outside, into a normal run folder.

The grasps become candidates (one per pose, in input order, ids ``v00000``…) and go through the
same stages as ``pbss run`` (:func:`pbss_engine.orchestration.stages.run_stages`: scene, simulation, scoring,
export) with sampling replaced by the given poses, so ``pbss app``, ``eval``, ``rescore`` and
``export`` work on the folder. When the grasps carry their own labels, ``agreement.json`` holds
the confusion table of PBSS's outcomes against them and, for every disagreement, why.
"""

from __future__ import annotations

import json
import threading
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from pbss_engine.config import RunConfig
from pbss_engine.errors import InputError
from pbss_engine.fileio import atomic_write_bytes
from pbss_engine.gripper.frames import check_transforms, gripper_frames, to_gref
from pbss_engine.gripper.registry import G_REF, HandGeometry
from pbss_engine.io.interchange import ExternalGrasps, read_grasps
from pbss_engine.io.results import CandidateResult
from pbss_engine.mesh.load import ObjectMesh
from pbss_engine.metric import Outcome
from pbss_engine.orchestration.run_folder import RunObserver, RunSummary, load_inputs
from pbss_engine.orchestration.stages import run_stages
from pbss_engine.progress import Reporter
from pbss_engine.sampling import Candidate, GraspMode
from pbss_engine.transforms import Pose

__all__ = ["ExternalGrasps", "ValidationResult", "agreement_table", "poses_to_candidates", "read_grasps",
           "validate_poses"]

NEAR_FRACTION = 0.5  # at least this share of the grasps' pad midpoints must lie near the object


@dataclass(frozen=True)
class ValidationResult:
    """out: the run folder; results: one per given pose, in input order; agreement: the confusion
    table against the given labels (None without labels)."""

    out: Path
    results: list[CandidateResult]
    summary: RunSummary
    agreement: dict[str, Any] | None


def _pad_widths(gref: np.ndarray, obj: ObjectMesh, hand: HandGeometry) -> np.ndarray:
    """Per grasp, the object's extent along the closing axis between the open fingers [m] (0 when
    nothing lies between them), measured on 2048 surface points (seeded) and ≤ 512 vertices:
    informative only (the trial does not use it), to ~1 mm."""
    import trimesh

    pts, _ = trimesh.sample.sample_surface(obj.mesh, 2048, seed=0)
    v = np.asarray(obj.mesh.vertices, np.float64)
    if len(v) > 512:
        v = v[:: int(np.ceil(len(v) / 512))]
    v = np.concatenate([np.asarray(pts, np.float64), v]).astype(np.float32)
    half_x, half_y = hand.hand_height / 2.0, hand.max_opening / 2.0
    out = np.zeros(len(gref))
    for i in range(0, len(gref), 128):
        r = gref[i : i + 128, :3, :3].astype(np.float32)
        p = gref[i : i + 128, None, :3, 3].astype(np.float32)
        local = np.matmul(v[None], r) - np.matmul(p, r)  # rows: Rᵀ (v − p)
        inside = ((np.abs(local[..., 0]) <= half_x) & (np.abs(local[..., 1]) <= half_y)
                  & (local[..., 2] >= hand.tip_z_open) & (local[..., 2] <= hand.palm_z))
        hi = np.where(inside, local[..., 1], -np.inf).max(axis=1)
        lo = np.where(inside, local[..., 1], np.inf).min(axis=1)
        out[i : i + 128] = np.where(inside.any(axis=1), hi - lo, 0.0)
    return out


def _check_near_object(gref: np.ndarray, obj: ObjectMesh, hand: HandGeometry) -> None:
    """Refuse grasps that are not at the object: a wrong mesh, or the right one at the wrong scale."""
    lo, hi = obj.mesh.bounds
    margin = hand.max_opening / 2.0 + 0.01
    centre = gref[:, :3, 3]
    near = np.all((centre >= lo - margin) & (centre <= hi + margin), axis=1)
    if near.mean() < NEAR_FRACTION:
        d = np.linalg.norm(np.maximum(np.maximum(lo - centre, centre - hi), 0.0), axis=1)
        raise InputError(
            f"the mesh does not match the grasps: only {int(near.sum())} of {len(gref)} pad midpoints lie within "
            f"{margin * 1000:.0f} mm of '{obj.path}' (extents {', '.join(f'{e * 1000:.1f}' for e in obj.extents)} mm, "
            f"median distance {np.median(d) * 1000:.1f} mm): give the mesh the grasps were made for, check --scale "
            "and --frame"
        )


def poses_to_candidates(gref: np.ndarray, obj: ObjectMesh, hand: HandGeometry, *,
                        mode: GraspMode = "outer") -> list[Candidate]:
    """One candidate per g_ref pose (n, 4, 4, gripper in the object frame), ids ``v00000``… in order."""
    widths = _pad_widths(gref, obj, hand)
    out = []
    for i, t in enumerate(gref):
        gio = Pose.from_matrix(t)
        p = gio.pos
        out.append(Candidate(id=f"v{i:05d}", mode=mode, width=float(widths[i]), object_in_gripper=gio.inverse(),
                             gripper_in_object=gio, sample_point=(float(p[0]), float(p[1]), float(p[2]))))
    return out


def _why(r: CandidateResult, label: bool) -> str:
    s = r.scores[r.worst]
    o = r.outcome
    if o is Outcome.UNSTABLE:
        return f"the simulation went bad ({r.unstable[r.worst] or 'unstable'}): says nothing about the grasp"
    if o is Outcome.FALL:
        return f"the object fell out of the hand (gravity direction {r.worst})"
    if o is Outcome.BAD:
        return (f"held but moved in the hand: {s.tm * 1000:.2f} mm and {s.rm:.2g} (1-q·q'^2) per interval, "
                f"score {s.score:.2f} < threshold")
    if o is Outcome.DISCOVERED:
        return f"held, but slid into another grasp before settling (second-half score {s.second_half:.2f})"
    return f"held without moving (score {s.score:.2f})" + ("" if label else "; the file says it fails")


def agreement_table(results: list[CandidateResult], labels: np.ndarray) -> dict[str, Any]:
    """PBSS's outcomes against a file's success labels (n,) bool, in the results' order.

    ``confusion[outcome]`` counts each PBSS outcome among the file's successes and failures.
    ``agreement``: share of grasps where PBSS's label (good) equals the file's, unstable trials left
    out; ``agreement_held``: the same with discovered counted as held. ``disagreements`` lists each
    differing grasp with PBSS's reason; ``labels``: each grasp's file label by candidate id.
    """
    lab = np.asarray(labels, bool)
    confusion = {o.value: {"file_success": 0, "file_failure": 0} for o in Outcome}
    rows = []
    agree = agree_held = counted = 0
    for r, ok in zip(results, lab, strict=True):
        o = r.outcome
        confusion[o.value]["file_success" if ok else "file_failure"] += 1
        if o is Outcome.UNSTABLE:
            continue
        counted += 1
        pbss_ok = o is Outcome.GOOD
        agree += pbss_ok == ok
        agree_held += o.kept == ok
        if pbss_ok != ok:
            reason = str(getattr(r, "reason", "") or "")  # the outcome's reason (dropped, slid, …) where PBSS has one
            rows.append({"id": r.candidate_id, "file": "success" if ok else "failure", "pbss": o.value,
                         "score": r.score, **({"reason": reason} if reason else {}), "why": _why(r, bool(ok))})
    return {"n": len(results), "compared": counted, "file_successes": int(lab.sum()),
            "agreement": agree / counted if counted else float("nan"),
            "agreement_held": agree_held / counted if counted else float("nan"),
            "confusion": confusion, "disagreements": rows,
            "labels": {r.candidate_id: bool(ok) for r, ok in zip(results, lab, strict=True)}}


def validate_poses(  # noqa: PLR0913 - a public signature (pbss validate, pbss_ros, tests); options keyword-only
    transforms: np.ndarray,
    *,
    object_path: Path,
    gripper: str,
    out: Path,
    frame: str = G_REF,
    cfg: RunConfig | None = None,
    labels: np.ndarray | None = None,
    observer: RunObserver | None = None,
    force: bool = False,
    mode: GraspMode = "outer",
    cache_dir: Path | None = None,
    source: dict[str, Any] | None = None,
    reporter: Reporter | None = None,
    cancel: threading.Event | None = None,
) -> ValidationResult:
    """Run PBSS's trial and metric on exactly these grasps and write a normal run folder at ``out``.

    transforms: (n, 4, 4) float, the gripper's pose in the object frame [m], in ``frame`` (g_ref
    or a conventional frame the gripper declares, e.g. "acronym" for franka_hand). labels: (n,)
    the grasps' own success labels (truthy = success), compared in ``agreement.json``. mode: how
    the hand starts (outer: open, closing on the object). cfg: physics, trial, metric, scale and
    workers (its object, gripper and out are replaced); source: recorded in run.json;
    reporter: told what each stage is doing (:mod:`pbss_engine.progress`; the simulation's task
    carries the outcome counts). cancel: stops after the simulation unit in progress (:class:`~pbss_engine.errors.Cancelled`),
    keeping it.
    """
    base = cfg or RunConfig()
    cfg = replace(base, object=str(Path(object_path).absolute()), gripper=gripper, out=str(out), max_candidates=0)
    if cfg.mode == "interactive":
        cfg = replace(cfg, mode="hmt")
    t = check_transforms(transforms, where="the given grasps")
    lab = None
    if labels is not None:
        values = np.asarray(labels, np.float64).reshape(-1)
        if values.shape != (len(t),) or not np.isfinite(values).all():
            raise InputError(f"labels must be {len(t)} finite values (one per grasp), got shape {values.shape}")
        lab = values > 0.5
    inputs = load_inputs(cfg)
    g, obj = inputs
    gref = to_gref(t, gripper_frames(g).get(frame))
    _check_near_object(gref, obj, g.geometry)
    candidates = poses_to_candidates(gref, obj, g.geometry, mode=mode)
    src = {"kind": "validate", "frame": frame, "grasps": len(candidates), "labels": lab is not None, **(source or {})}
    summary, results = run_stages(cfg, out=Path(out), cache_dir=cache_dir, observer=observer,
                                  force=force, candidates=candidates, source=src, inputs=inputs,
                                  reporter=reporter, cancel=cancel)
    agreement = None
    if lab is not None:
        agreement = agreement_table(results, lab)
        atomic_write_bytes(Path(out) / "agreement.json", json.dumps(agreement, indent=1).encode())
    return ValidationResult(Path(out), results, summary, agreement)


def validate_file(grasps: ExternalGrasps, *, object_path: Path, out: Path, gripper: str | None = None,
                  **kw: Any) -> ValidationResult:
    """:func:`validate_poses` on grasps read with :func:`read_grasps` (already g_ref). gripper: the
    gripper as given (a name, MJCF path or menagerie: reference; default: the one they were read with)."""
    gripper = gripper or grasps.gripper
    if not gripper:
        raise InputError(f"'{grasps.source}' names no gripper: pass --gripper")
    src = {"file": str(Path(grasps.source).absolute()), "format": grasps.format, "file_frame": grasps.frame,
           "object_file": grasps.object_file, "file_scale": grasps.scale}
    return validate_poses(grasps.transforms, object_path=object_path, gripper=gripper, out=out, frame=G_REF,
                          labels=grasps.labels, source=src, **kw)
