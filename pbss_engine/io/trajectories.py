"""``trajectories.npz`` (and ``confirmations.npz``, and a running run's ``parts/*.npz``): every
trial of a run, one compressed ``.npz`` of ragged arrays, written atomically and read here.

The file's bytes depend only on the trajectories (:func:`pbss_engine.cache.npz_bytes`: no zip
timestamps), so the same run gives the same file. Format 2 adds ``unstable`` (why a trial's
simulation went bad, "" for none); format-1 files load with every trial stable.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from pbss_engine.cache import npz_bytes
from pbss_engine.errors import InputError
from pbss_engine.fileio import atomic_write_bytes
from pbss_engine.io.candidates import parse_mode
from pbss_engine.sampling import GRASP_MODES
from pbss_engine.trials.runner import Trajectory

FORMAT_VERSION = 2
TRAJECTORY_KEYS = ("candidate_id", "gravity_id", "mode", "fell", "steps", "unstable", "rec_offsets", "times", "poses",
                   "contacts", "forces", "q_offsets", "qpos", "qpos_times")  # every array but the version


def _ragged(parts: Sequence[np.ndarray], width: int, dtype: type) -> tuple[np.ndarray, np.ndarray]:
    offsets = np.zeros(len(parts) + 1, np.int64)
    offsets[1:] = np.cumsum([len(p) for p in parts])
    if not parts:
        return np.zeros((0, width) if width else 0, dtype), offsets
    flat: np.ndarray = np.concatenate(parts).astype(dtype)
    return flat.reshape(-1, width) if width else flat, offsets


def save_trajectories(path: Path, trajs: Sequence[Trajectory]) -> None:
    poses, rec = _ragged([t.poses for t in trajs], 7, np.float64)
    nq = trajs[0].qpos.shape[1] if trajs else 0
    qpos, qoff = _ragged([t.qpos for t in trajs], nq, np.float32)
    arrays = {
        "version": np.array(FORMAT_VERSION),
        "candidate_id": np.array([t.candidate_id for t in trajs], dtype=str),
        "gravity_id": np.array([t.gravity_id for t in trajs], np.int32),
        "mode": np.array([t.mode for t in trajs], dtype=str),
        "fell": np.array([t.fell for t in trajs], bool),
        "steps": np.array([t.steps for t in trajs], np.int32),
        "unstable": np.array([t.unstable for t in trajs], dtype=str),
        "rec_offsets": rec,
        "times": _ragged([t.times for t in trajs], 0, np.float64)[0],
        "poses": poses,
        "contacts": _ragged([t.contacts for t in trajs], 3, np.int16)[0],
        "forces": _ragged([t.forces for t in trajs], 3, np.float32)[0],
        "q_offsets": qoff,
        "qpos": qpos,
        "qpos_times": _ragged([t.qpos_times for t in trajs], 0, np.float64)[0],
    }
    atomic_write_bytes(Path(path), npz_bytes(arrays))


def load_trajectories(path: Path, *, with_qpos: bool = True) -> list[Trajectory]:
    p = Path(path)
    if not p.is_file():
        raise InputError(f"no trajectories at '{p}': is this a PBSS run folder?")
    with np.load(p) as z:
        keys = [k for k in z.files if with_qpos or k not in ("qpos", "qpos_times")]
    a = trajectory_arrays(p, keys)
    return [trajectory_at(a, i, where=str(p)) for i in range(len(a["candidate_id"]))]


def trajectory_arrays(path: Path, keys: Sequence[str] = TRAJECTORY_KEYS, *,
                      optional: Sequence[str] = ()) -> dict[str, np.ndarray]:
    """The arrays ``keys`` of a trajectories file, for a reader that needs a few of a large file's
    arrays (the app); :func:`trajectory_at` decodes a trial from them. ``unstable``, when asked
    for, is "" per trial in format-1 files; a missing key is a KeyError unless ``optional``."""
    with np.load(Path(path)) as z:
        out = {k: z[k] for k in keys if k in z.files or (k not in optional and k != "unstable")}
        if "unstable" in keys and "unstable" not in z.files:
            out["unstable"] = np.full(len(z["candidate_id"]), "")
    return out


def trajectory_at(arrays: Mapping[str, np.ndarray], i: int, *, where: str = "") -> Trajectory:
    """The ``i``-th trial of a trajectories file's ``arrays`` (all of them, or all but ``qpos`` and
    ``qpos_times``: then the trial has no replay states)."""
    a = arrays
    r0, r1 = a["rec_offsets"][i], a["rec_offsets"][i + 1]
    cid, gid, mode = str(a["candidate_id"][i]), int(a["gravity_id"][i]), str(a["mode"][i])
    if mode not in GRASP_MODES:
        parse_mode(mode, where=f"trial {cid}/g{gid}" + (f" in '{where}'" if where else ""))
    with_qpos = "qpos" in a
    q0, q1 = (a["q_offsets"][i], a["q_offsets"][i + 1]) if with_qpos else (0, 0)
    return Trajectory(
        candidate_id=cid,
        gravity_id=gid,
        mode=mode,  # type: ignore[arg-type]  # checked above
        times=a["times"][r0:r1],
        poses=a["poses"][r0:r1],
        contacts=a["contacts"][r0:r1],
        forces=a["forces"][r0:r1].astype(float),
        qpos=a["qpos"][q0:q1] if with_qpos else np.zeros((0, 0), np.float32),
        qpos_times=a["qpos_times"][q0:q1] if with_qpos else np.zeros(0),
        fell=bool(a["fell"][i]),
        steps=int(a["steps"][i]),
        unstable=str(a["unstable"][i]) if "unstable" in a else "",
    )
