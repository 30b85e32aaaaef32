"""``run.json``: the record of a finished run, written last (a folder with it is a finished run).

:class:`RunRecord` is the file, section by section: the config in force and its digest, versions,
the machine, the object, the gripper, the scene, counts, the confirmation of discovered grasps,
sizes and timings [s]. :func:`write_run_record` and :func:`read_run_record` are the only code that
writes or parses it; the object, gripper and scene sections are also what a prepared run carries
before it simulates (``pipeline.Prepared``). ``to_json`` gives back exactly the dict the file holds
(same keys, same order), so the file's bytes are the same whoever writes it.

Runs written before a key existed read with its default (no ``confirmation``, no
``candidates_by_mode``, no mass method); a file that is not a run record is an InputError.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from pbss_engine.errors import InputError
from pbss_engine.fileio import atomic_write_bytes

if TYPE_CHECKING:
    from pbss_engine.config import RunConfig

RUN_JSON = "run.json"
SCENE_XML = "scene/scene.xml"  # the run's own copy of its scene, relative to the run folder


@dataclass(frozen=True)
class ObjectRecord:
    """run.json's ``object``: the mesh as loaded (path, scale and why, digest of the file, extents
    [m] after scaling) and how its mass properties were obtained (``mesh.MASS_METHODS``)."""

    path: str
    scale: float
    scale_reason: str
    digest: str
    watertight: bool
    extents_m: list[float]
    mass_method: str = ""  # "" in runs from before it was recorded
    mass_method_note: str = ""
    cap_fraction: float | None = None  # how much of the surface was capped (open meshes only)
    mass_given_kg: float | None = None  # --mass, when given

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {"path": self.path, "scale": self.scale, "scale_reason": self.scale_reason,
                               "digest": self.digest, "watertight": self.watertight, "extents_m": list(self.extents_m)}
        if self.mass_method:
            out.update(mass_method=self.mass_method, mass_method_note=self.mass_method_note)
        if self.cap_fraction is not None:
            out["cap_fraction"] = self.cap_fraction
        if self.mass_given_kg is not None:
            out["mass_given_kg"] = self.mass_given_kg
        return out

    @staticmethod
    def from_json(d: dict[str, Any]) -> ObjectRecord:
        return ObjectRecord(path=str(d["path"]), scale=float(d["scale"]), scale_reason=str(d.get("scale_reason", "")),
                            digest=str(d.get("digest", "")), watertight=bool(d.get("watertight", True)),
                            extents_m=[float(x) for x in d.get("extents_m", [])],
                            mass_method=str(d.get("mass_method", "")), mass_method_note=str(d.get("mass_method_note", "")),
                            cap_fraction=None if d.get("cap_fraction") is None else float(d["cap_fraction"]),
                            mass_given_kg=None if d.get("mass_given_kg") is None else float(d["mass_given_kg"]))


@dataclass(frozen=True)
class GripperRecord:
    """run.json's ``gripper``: its name, MJCF file, digest, opening [m] and finger force [N]."""

    name: str
    source: str
    digest: str
    max_opening_m: float
    force_n: float

    def to_json(self) -> dict[str, Any]:
        return {"name": self.name, "source": self.source, "digest": self.digest, "max_opening_m": self.max_opening_m,
                "force_n": self.force_n}

    @staticmethod
    def from_json(d: dict[str, Any]) -> GripperRecord:
        return GripperRecord(name=str(d["name"]), source=str(d.get("source", "")), digest=str(d.get("digest", "")),
                             max_opening_m=float(d.get("max_opening_m", 0.0)), force_n=float(d.get("force_n", 0.0)))


@dataclass(frozen=True)
class SceneRecord:
    """The scene as built: convex hulls, object mass [kg], whether it came from the cache, and the
    convex decomposition's seconds (and whether they were spent now or earlier, for the cache)."""

    hulls: int
    mass_kg: float
    cached: bool
    decomposition_seconds: float
    decomposition_cached: bool

    def to_json(self) -> dict[str, Any]:
        return {"hulls": self.hulls, "mass_kg": self.mass_kg, "cached": self.cached,
                "decomposition_seconds": self.decomposition_seconds, "decomposition_cached": self.decomposition_cached}

    @staticmethod
    def from_json(d: dict[str, Any]) -> SceneRecord:
        return SceneRecord(hulls=int(d.get("hulls", 0)), mass_kg=float(d.get("mass_kg", 0.0)),
                           cached=bool(d.get("cached", False)),
                           decomposition_seconds=float(d.get("decomposition_seconds", 0.0)),
                           decomposition_cached=bool(d.get("decomposition_cached", False)))


@dataclass(frozen=True)
class MachineRecord:
    """Where the run ran: CPUs of the machine (None when unknown), its platform, the workers used."""

    cpus: int | None
    platform: str
    workers: int

    def to_json(self) -> dict[str, Any]:
        return {"cpus": self.cpus, "platform": self.platform, "workers": self.workers}

    @staticmethod
    def from_json(d: dict[str, Any]) -> MachineRecord:
        cpus = d.get("cpus")
        return MachineRecord(None if cpus is None else int(cpus), str(d.get("platform", "")), int(d.get("workers", 1)))


def validation_seconds(timings: dict[str, float]) -> float:
    """The paper's Table 1 time of a run [s], from its ``timings_s``: sampling start to the end of
    validation (sampling + scene − decomposition + simulation + confirmation + pre-filter);
    divided by the valid grasps it is ``timings_s.per_valid_grasp``."""
    t = timings
    return (t.get("sampling", 0.0) + t.get("scene", 0.0) - t.get("decomposition", 0.0) + t.get("simulation", 0.0)
            + t.get("confirmation", 0.0) + t.get("prefilter", 0.0))


@dataclass(frozen=True)
class RunRecord:
    """What ``run.json`` holds. ``config`` is the config in force as JSON (:meth:`run_config`
    parses it); ``counts`` per outcome; ``confirmation`` as ``io.results.confirmation_counts`` gives
    it; ``timings_s`` per stage [s]; ``source``: where given candidates came from (``pbss validate``)."""

    generator: str
    config: dict[str, Any]
    config_digest: str
    versions: dict[str, str]
    machine: MachineRecord
    object: ObjectRecord
    gripper: GripperRecord
    scene: SceneRecord
    counts: dict[str, int]
    candidates: int
    trials: int
    grasps: int
    scene_xml: str = SCENE_XML  # the run's scene copy, relative to the run folder (or absolute)
    scene_cache_xml: str = ""  # the cache entry it was copied from, on the machine that ran it
    confirmation: dict[str, Any] = field(default_factory=dict)  # discovered, confirmed, unconfirmed(_by_reason)
    candidates_by_mode: dict[str, int] = field(default_factory=dict)
    prefilter: dict[str, Any] | None = None  # the pre-filter's record (pipeline.prefilter_summary), when on
    resumed_candidates: int = 0
    timings_s: dict[str, float] = field(default_factory=dict)
    source: dict[str, Any] | None = None

    def scene_json(self) -> dict[str, Any]:
        """run.json's ``scene``: the copy's path, the cache entry's, then :class:`SceneRecord`."""
        return {"xml": self.scene_xml, "cache_xml": self.scene_cache_xml, **self.scene.to_json()}

    def run_config(self) -> RunConfig:
        """The config in force, parsed (ConfigError when this PBSS cannot read it)."""
        from pbss_engine.config import RunConfig, from_dict

        return from_dict(RunConfig, self.config)  # type: ignore[no-any-return]

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "generator": self.generator,
            "config": self.config,
            "config_digest": self.config_digest,
            "versions": self.versions,
            "machine": self.machine.to_json(),
            "object": self.object.to_json(),
            "gripper": self.gripper.to_json(),
            "scene": self.scene_json(),
            "counts": self.counts,
            "confirmation": self.confirmation,
            "candidates": self.candidates,
            "candidates_by_mode": self.candidates_by_mode,
            **({"prefilter": self.prefilter} if self.prefilter is not None else {}),
            "trials": self.trials,
            "grasps": self.grasps,
            "resumed_candidates": self.resumed_candidates,
            "timings_s": self.timings_s,
        }
        if self.source is not None:
            out["source"] = self.source
        return out

    @staticmethod
    def from_json(d: dict[str, Any]) -> RunRecord:
        scene = dict(d.get("scene", {}))
        return RunRecord(
            generator=str(d.get("generator", "pbss")),
            config=dict(d["config"]),
            config_digest=str(d["config_digest"]),
            versions={str(k): str(v) for k, v in d.get("versions", {}).items()},
            machine=MachineRecord.from_json(d.get("machine", {})),
            object=ObjectRecord.from_json(d["object"]),
            gripper=GripperRecord.from_json(d["gripper"]),
            scene=SceneRecord.from_json(scene),
            counts={str(k): int(v) for k, v in d["counts"].items()},
            candidates=int(d["candidates"]),
            trials=int(d["trials"]),
            grasps=int(d["grasps"]),
            scene_xml=str(scene.get("xml", SCENE_XML)),
            scene_cache_xml=str(scene.get("cache_xml", "")),
            confirmation=dict(d.get("confirmation", {})),
            candidates_by_mode={str(k): int(v) for k, v in d.get("candidates_by_mode", {}).items()},
            prefilter=None if d.get("prefilter") is None else dict(d["prefilter"]),
            resumed_candidates=int(d.get("resumed_candidates", 0)),
            timings_s={str(k): float(v) for k, v in d.get("timings_s", {}).items()},
            source=None if d.get("source") is None else dict(d["source"]),
        )


def run_json_path(folder: Path) -> Path:
    return Path(folder) / RUN_JSON


def is_finished(folder: Path) -> bool:
    """Whether ``folder`` holds a finished run (its run.json exists)."""
    return run_json_path(folder).is_file()


def write_run_record(folder: Path, record: RunRecord) -> Path:
    """Write ``<folder>/run.json`` atomically (indent 2); returns its path."""
    p = run_json_path(folder)
    atomic_write_bytes(p, json.dumps(record.to_json(), indent=2).encode())
    return p


def read_run_record(folder: Path) -> RunRecord:
    """The run record of the run folder ``folder``: InputError when there is none (not a finished
    run) or when it cannot be read (naming the folder and what is wrong)."""
    p = run_json_path(folder)
    if not p.is_file():
        raise InputError(f"'{Path(folder)}' is not a finished PBSS run (no run.json): give the --out folder of `pbss run`")
    try:
        return RunRecord.from_json(json.loads(p.read_text()))
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as e:
        raise InputError(f"'{p}' cannot be read as a run record ({type(e).__name__}: {e}): re-run it with --force") from None
