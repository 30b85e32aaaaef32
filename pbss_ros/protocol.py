"""The ``pbss.ros/1`` payload: JSON requests and replies of the PBSS node, without ROS.

Requests are checked here, at the boundary, so a bad one is answered in one line before anything
is queued; what the engine itself refuses (an unreadable mesh, a broken MJCF) comes back the same
way from the worker. See docs/ros.md for every field.
"""

from __future__ import annotations

import base64
import hashlib
import json
import math
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from pbss_engine.errors import InputError

VERSION = 1
UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001, "in": 0.0254}
JOB_KINDS = ("generate_grasps", "validate_grasps")
JobKind = Literal["generate_grasps", "validate_grasps"]
# run options a request may set, as RunConfig keys (dotted: nested sections)
OPTION_KEYS = {
    "samples": "sampler.num_samples",
    "orientations": "sampler.num_orientations",
    "max_candidates": "max_candidates",
    "seed": "seed",
    "gravity": "trial.gravity",
    "material": "physics.material",
    "bodies": "bodies",
    "workers": "workers",
}


class RequestError(InputError):
    """A request the node cannot take: the reply's ``error`` says why and how to fix it."""


@dataclass(frozen=True)
class Job:
    """A checked request."""

    kind: JobKind
    goal_id: str  # 32 hex digits (the goal's UUID)
    object_path: Path
    gripper: str | dict[str, float]
    overrides: dict[str, Any] = field(default_factory=dict)  # RunConfig keys
    transforms: np.ndarray | None = None  # validate: (n, 4, 4) gripper pose in the object frame [m]
    mode: str = "outer"  # validate: how the hand starts, "outer" (open) or "inner" (closed)
    frame: str = "g_ref"  # validate: the frame the poses are of (g_ref or one the gripper declares)
    max_grasps: int = 0  # generate: how many grasps the reply lists (0 = all)
    force: bool = False  # run again even when a finished run of the same request exists


def new_goal_id() -> str:
    return uuid.uuid4().hex


def dumps(d: dict[str, Any]) -> str:
    return json.dumps({"version": VERSION, **d}, separators=(",", ":"))


def _finite(v: Any, what: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise RequestError(f"{what} must be a finite number, got {v!r}")
    return float(v)


def _object(req: dict[str, Any], inbox: Path) -> Path:
    """The mesh file of a request: a path on the node's machine, or bytes stored by content."""
    obj = req.get("object")
    if isinstance(obj, str):
        obj = {"path": obj}
    if not isinstance(obj, dict) or not ({"path", "data"} & set(obj)):
        raise RequestError("'object' is missing: give {\"path\": \"/abs/part.stl\"} or "
                           "{\"data\": \"<base64 mesh>\", \"format\": \"stl\"}")
    if "path" in obj:
        p = Path(str(obj["path"])).expanduser()
        if not p.is_absolute():
            raise RequestError(f"object path '{p}' is relative: give an absolute path on the node's machine")
        if not p.is_file():
            raise RequestError(f"object mesh '{p}' does not exist on the node's machine: check the path, "
                               "or send the mesh itself as object.data (base64)")
        return p
    fmt = str(obj.get("format", "")).lower().lstrip(".")
    if fmt not in ("stl", "obj"):
        raise RequestError(f"object.format must be 'stl' or 'obj' with object.data, got {obj.get('format')!r}")
    try:
        data = base64.b64decode(str(obj["data"]), validate=True)
    except ValueError:
        raise RequestError("object.data is not valid base64: encode the mesh file's bytes") from None
    if not data:
        raise RequestError("object.data is empty: send the mesh file's bytes (base64)")
    name = "".join(c for c in str(obj.get("name", "object")) if c.isalnum() or c in "-_")[:40] or "object"
    path = inbox / f"{name}-{hashlib.sha256(data).hexdigest()[:16]}.{fmt}"
    if not path.is_file():
        from pbss_engine.fileio import atomic_write_bytes

        atomic_write_bytes(path, data)
    return path


def _gripper(req: dict[str, Any]) -> str | dict[str, float]:
    from pbss_engine.gripper.registry import _unknown_gripper, gripper_names, is_mjcf_path

    g = req.get("gripper", "franka_hand")
    if isinstance(g, dict):
        keys = {"finger_height", "finger_width", "finger_depth", "opening", "force_n"}
        unknown = set(g) - keys
        if unknown or not {"finger_height", "finger_width", "finger_depth", "opening"} <= set(g):
            raise RequestError(f"gripper dimensions need finger_height, finger_width, finger_depth and opening "
                               f"[m] (force_n optional [N]); got {', '.join(sorted(g)) or 'none'}")
        dims = {k: _finite(v, f"gripper.{k}") for k, v in g.items()}
        from pbss_engine.gripper.parallel_jaw import JawDimensions

        JawDimensions(**dims)  # checks the ranges
        return dims
    if not isinstance(g, str) or not g:
        raise RequestError(f"gripper must be a name, an MJCF path or finger dimensions, got {g!r}")
    if g in gripper_names() or g.startswith("menagerie:"):
        return g
    if is_mjcf_path(g):
        p = Path(g).expanduser()
        if not p.is_absolute() or not p.is_file():
            raise RequestError(f"gripper MJCF '{g}' is not a file on the node's machine: give an absolute path")
        return str(p)
    raise RequestError(str(_unknown_gripper(g)))


def _poses(req: dict[str, Any]) -> tuple[np.ndarray, str]:
    """validate_grasps: (n, 4, 4) gripper poses in the object frame from ``poses`` or ``transforms``."""
    mode = req.get("grasp_mode", "outer")
    if req.get("poses") is not None:
        poses = req["poses"]
        if not isinstance(poses, list) or not poses:
            raise RequestError("'poses' must be a non-empty list of {\"pos\": [x, y, z], \"quat\": [w, x, y, z]}")
        from pbss_engine.transforms import Pose

        mats = []
        for i, p in enumerate(poses):
            if not isinstance(p, dict) or "pos" not in p or "quat" not in p:
                raise RequestError(f"poses[{i}] must be {{\"pos\": [x, y, z], \"quat\": [w, x, y, z]}}")
            if not isinstance(p["pos"], list) or not isinstance(p["quat"], list):
                raise RequestError(f"poses[{i}] needs lists: \"pos\": [x, y, z] [m], \"quat\": [w, x, y, z]")
            pos = [_finite(v, f"poses[{i}].pos") for v in p["pos"]]
            quat = [_finite(v, f"poses[{i}].quat") for v in p["quat"]]
            if len(pos) != 3 or len(quat) != 4 or np.linalg.norm(quat) < 1e-6:
                raise RequestError(f"poses[{i}] needs 3 position values [m] and a non-zero quaternion wxyz")
            mats.append(Pose.from_arrays(pos, quat).as_matrix())
        t = np.array(mats)
    elif req.get("transforms") is not None:
        try:
            t = np.asarray(req["transforms"], dtype=float)
        except (TypeError, ValueError):
            raise RequestError("'transforms' must be a list of 4x4 matrices of numbers") from None
        if t.ndim != 3 or t.shape[1:] != (4, 4) or len(t) == 0:
            raise RequestError(f"'transforms' must be a list of 4x4 matrices, got shape {t.shape}")
    else:
        raise RequestError("validate_grasps needs 'poses' (pos + quat wxyz) or 'transforms' (4x4), "
                           "the gripper's g_ref in the object frame [m]")
    bad = np.flatnonzero(~np.isfinite(t).all(axis=(1, 2)))
    if len(bad):
        raise RequestError(f"pose {int(bad[0])} is not finite (NaN or inf): send finite poses")
    r = t[:, :3, :3]
    off = np.abs(np.einsum("nij,nkj->nik", r, r) - np.eye(3)).max(axis=(1, 2))
    if (off > 1e-4).any() or (np.linalg.det(r) < 0).any():
        raise RequestError(f"pose {int(np.argmax(off))} has no rotation matrix (not orthonormal): send unit quaternions")
    if mode not in ("outer", "inner"):
        raise RequestError(f"grasp_mode must be 'outer' (the hand starts open) or 'inner' for validate_grasps, got {mode!r}")
    return t, str(mode)


def parse_request(kind: JobKind, text: str, *, inbox: Path) -> Job:
    """Check a request; raises :class:`RequestError` with the one line the reply carries."""
    try:
        req = json.loads(text)
    except ValueError as e:
        raise RequestError(f"the request is not JSON ({e}): send a JSON object (payload pbss.ros/{VERSION})") from None
    if not isinstance(req, dict):
        raise RequestError("the request must be a JSON object")
    if req.get("version", VERSION) != VERSION:
        raise RequestError(f"payload version {req.get('version')!r} is not supported: this node speaks {VERSION}")
    goal_id = str(req.get("goal_id") or new_goal_id())
    try:
        uuid.UUID(hex=goal_id)
    except ValueError:
        raise RequestError(f"goal_id '{goal_id}' is not a UUID (32 hex digits)") from None
    known = {"version", "goal_id", "object", "scale", "units", "fit", "gripper", "grasp_mode", "options",
             "max_grasps", "force", "poses", "transforms", "frame"}
    if set(req) - known:
        raise RequestError(f"unknown request field(s) {', '.join(sorted(set(req) - known))}: "
                           f"the fields are {', '.join(sorted(known))}")
    over: dict[str, Any] = {}
    if req.get("scale") is not None:
        over["scale"] = _finite(req["scale"], "scale")
    elif req.get("units") is not None:
        if not isinstance(req["units"], str) or req["units"] not in UNITS:
            raise RequestError(f"units must be one of {', '.join(UNITS)}, got {req['units']!r}")
        over["scale"] = UNITS[req["units"]]
    if req.get("fit") is not None:
        over["fit_to_gripper"] = bool(req["fit"])
    opts = req.get("options") or {}
    if not isinstance(opts, dict):
        raise RequestError("'options' must be an object, e.g. {\"max_candidates\": 200, \"seed\": 0}")
    for k, v in opts.items():
        if k == "config":  # any RunConfig key, dotted: {"trial.hold_steps": 300}
            if not isinstance(v, dict):
                raise RequestError("options.config must be an object of run config keys, e.g. {\"trial.hold_steps\": 300}")
            over.update(v)
        elif k in OPTION_KEYS:
            over[OPTION_KEYS[k]] = v
        else:
            raise RequestError(f"unknown option '{k}': the options are {', '.join([*OPTION_KEYS, 'config'])}")
    if over.get("mode") == "interactive" or "out" in over or "object" in over or "gripper" in over:
        raise RequestError("options.config may not set mode 'interactive', out, object or gripper: the request's own "
                           "fields say what to run and the node chooses the run folder")
    transforms, mode = None, "outer"
    if kind == "generate_grasps":
        if req.get("grasp_mode") is not None:
            over["sampler.grasp_mode"] = req["grasp_mode"]
    else:
        transforms, mode = _poses(req)
    gripper = _gripper(req)
    path = _object(req, inbox)
    max_grasps = req.get("max_grasps", 0)
    if isinstance(max_grasps, bool) or not isinstance(max_grasps, int) or max_grasps < 0:
        raise RequestError(f"max_grasps must be an integer ≥ 0 (0 = all), got {max_grasps!r}")
    from pbss_engine.config import load_config

    load_config(None, {"object": str(path), "gripper": "franka_hand", **over})  # bad option values fail here
    frame = str(req.get("frame", "g_ref"))
    return Job(kind, goal_id, path, gripper, over, transforms, mode, frame, max_grasps, bool(req.get("force", False)))


def pose_json(m: np.ndarray) -> dict[str, list[float]]:
    from pbss_engine.transforms import Pose

    return Pose.from_matrix(m).to_json()
