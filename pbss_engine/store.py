"""Saved trajectories: one compressed ``.npz`` of ragged arrays, written atomically.

The file's bytes depend only on the trajectories (:func:`pbss_engine.cache.npz_bytes`: no zip
timestamps), so the same run gives the same file. Format 2 adds ``unstable`` (why a trial's
simulation went bad, "" for none); format-1 files load with every trial stable.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from pbss_engine.cache import npz_bytes
from pbss_engine.errors import InputError
from pbss_engine.export import parse_mode
from pbss_engine.fileio import atomic_write_bytes
from pbss_engine.trial import Trajectory

FORMAT_VERSION = 2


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
        a = {k: z[k] for k in z.files if with_qpos or k not in ("qpos", "qpos_times")}
    rec, qoff = a["rec_offsets"], a["q_offsets"]
    unstable = a.get("unstable", np.full(len(a["candidate_id"]), ""))
    out = []
    for i, cid in enumerate(a["candidate_id"]):
        r0, r1 = rec[i], rec[i + 1]
        q0, q1 = qoff[i], qoff[i + 1]
        out.append(
            Trajectory(
                candidate_id=str(cid),
                gravity_id=int(a["gravity_id"][i]),
                mode=parse_mode(str(a["mode"][i]), where=f"trial {cid}/{int(a['gravity_id'][i])} in '{p}'"),
                times=a["times"][r0:r1],
                poses=a["poses"][r0:r1],
                contacts=a["contacts"][r0:r1],
                forces=a["forces"][r0:r1].astype(float),
                qpos=a["qpos"][q0:q1] if with_qpos else np.zeros((0, 0), np.float32),
                qpos_times=a["qpos_times"][q0:q1] if with_qpos else np.zeros(0),
                fell=bool(a["fell"][i]),
                steps=int(a["steps"][i]),
                unstable=str(unstable[i]),
            )
        )
    return out
