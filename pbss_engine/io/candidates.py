"""``candidates.json``: a run's grasp candidates (and ``pbss sample``'s output), written and read here.

The document holds the object's path, the gripper's name, the scale, the count per grasp mode, the
candidates in order (:meth:`~pbss_engine.sampling.Candidate.to_json`) and, when given, the sampler
config that made them. It is written atomically, indented by one space.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pbss_engine.errors import InputError
from pbss_engine.fileio import atomic_write_bytes
from pbss_engine.sampling import GRASP_MODES, Candidate, GraspMode, SamplerConfig


def parse_mode(value: str, *, where: str) -> GraspMode:
    """A grasp mode as a file holds it; InputError naming ``where`` and the valid modes."""
    if value not in GRASP_MODES:
        raise InputError(f"{where} has mode '{value}': expected one of {', '.join(GRASP_MODES)}")
    return value  # type: ignore[return-value]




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


def candidate_records(path: str | os.PathLike[str]) -> list[dict[str, Any]]:
    """The candidates of a candidates file as parsed JSON, no :class:`Candidate` built (fast for a
    large file: the app reads them this way), each checked for a str ``id``, a grasp mode and a
    numeric ``width``. OSError, ValueError, KeyError or TypeError when the file is not one."""
    raw = json.loads(Path(path).read_text())["candidates"]
    for r in raw:
        if r["mode"] not in GRASP_MODES or not isinstance(r["id"], str):
            raise ValueError(f"candidate {r.get('id')!r} has mode {r.get('mode')!r}")
        float(r["width"])
    return list(raw)
