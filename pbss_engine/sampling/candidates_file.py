"""candidates.json: written by :func:`save_candidates`, read by :func:`load_candidates`."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pbss_engine.errors import InputError
from pbss_engine.fileio import atomic_write_bytes
from pbss_engine.sampling.config import GRASP_MODES, SamplerConfig
from pbss_engine.sampling.records import Candidate


def save_candidates(
    path: str | os.PathLike[str],
    candidates: list[Candidate] | tuple[Candidate, ...],
    *,
    object_path: str,
    gripper_name: str,
    scale: float,
    config: SamplerConfig | None = None,
) -> Path:
    """Write candidates.json atomically (:func:`pbss_engine.fileio.atomic_write_bytes`); returns the path."""
    p = Path(path)
    doc: dict[str, Any] = {
        "object": str(object_path),
        "gripper": gripper_name,
        "scale": float(scale),
        "counts": {m: sum(1 for c in candidates if c.mode == m) for m in GRASP_MODES},
        "candidates": [c.to_json() for c in candidates],
    }
    if config is not None:
        doc["config"] = config.to_json()
    atomic_write_bytes(p, json.dumps(doc, indent=1).encode())
    return p


@dataclass(frozen=True)
class CandidateFile:
    """What candidates.json holds."""

    object: str
    gripper: str
    scale: float
    candidates: tuple[Candidate, ...]
    config: SamplerConfig | None


def load_candidates(path: str | os.PathLike[str]) -> CandidateFile:
    p = Path(path)
    if not p.is_file():
        raise InputError(f"candidates file '{p}' does not exist: run  pbss sample OBJECT --out {p}  first")
    try:
        doc = json.loads(p.read_text())
        cands = tuple(Candidate.from_json(c) for c in doc["candidates"])
        return CandidateFile(
            object=str(doc["object"]),
            gripper=str(doc["gripper"]),
            scale=float(doc["scale"]),
            candidates=cands,
            config=SamplerConfig.from_json(doc["config"]) if "config" in doc else None,
        )
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as e:
        raise InputError(f"'{p}' is not a candidates file ({type(e).__name__}: {e})") from None
