"""``pbss batch``: many objects, one dataset, on every core of a machine or on a Ray cluster.

Each object gets the folder a ``pbss run`` would write (``<out>/<name>/``: grasps.xml, grasps.h5,
grasps.npz, results.json, trajectories.npz, run.json, scene/), and the batch writes a dataset
index (``dataset.json``) and one flat table of every grasp (``grasps.csv`` or ``.parquet``).

Work units are object preparations and chunks of ``chunk_size`` candidates (config); the driver writes
every result itself, atomically, as it arrives (a chunk becomes ``parts/chunk_<k>.npz``). A batch
killed at any moment and started again with the same command skips finished objects (``run.json``
with the same config digest) and finished chunks, and simulates the rest: no trial is lost or
done twice. An object that fails (unreadable mesh, CoACD failure, no candidate, no grasp that
holds) is reported and skipped; the batch goes on and reports the failures at the end.
"""

from __future__ import annotations

import enum
import hashlib
import json
import logging
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from pbss_engine import __version__
from pbss_engine.config import ExecutorName, RunConfig
from pbss_engine.errors import InputError
from pbss_engine.fileio import atomic_write_bytes
from pbss_engine.io.grasps import read_grasps_h5, table_rows, write_table
from pbss_engine.io.run_record import read_run_record
from pbss_engine.mesh.load import MESH_SUFFIXES
from pbss_engine.orchestration.executors import Executor
from pbss_engine.orchestration.run_folder import config_digest, finished_digest
from pbss_engine.orchestration.stages import ObjectRun, drive
from pbss_engine.progress import Reporter, task
from pbss_engine.trials.runner import Trajectory

log = logging.getLogger("pbss.batch")

INDEX = "dataset.json"
# dataset.json has recorded the threads executor (the default) as "local" since before it was named
# so: kept, so that a dataset's files do not change with the name
RECORDED_EXECUTOR = {"threads": "local"}


@dataclass(frozen=True)
class BatchItem:
    name: str  # the object's folder under --out
    path: str  # absolute


def _mesh_files(folder: Path) -> list[Path]:
    return sorted(p for p in folder.rglob("*") if p.is_file() and p.suffix.lower() in MESH_SUFFIXES)


def collect_objects(objects: Sequence[str | Path], *, list_file: Path | None = None) -> list[BatchItem]:
    """The batch's objects: files, folders (every OBJ/STL below them) and a ``--list`` file (one
    path a line, relative to the list's folder, ``#`` comments). Names are file stems, made unique
    with a short hash of the path where two files share a stem; the order is sorted by path."""
    paths: list[Path] = []
    if list_file is not None:
        lf = Path(list_file)
        if not lf.is_file():
            raise InputError(f"--list file '{lf}' does not exist: give a text file with one mesh path per line")
        for raw in lf.read_text().splitlines():
            line = raw.split("#", 1)[0].strip()
            if line:
                p = Path(line)
                paths.append(p if p.is_absolute() else lf.parent / p)
    for o in objects:
        p = Path(o)
        if p.is_dir():
            found = _mesh_files(p)
            if not found:
                raise InputError(f"folder '{p}' holds no OBJ or STL files: give mesh files or a folder of them")
            paths.extend(found)
        else:
            paths.append(p)  # a missing file is that object's failure, reported with the others
    if not paths:
        raise InputError("no objects given: pass mesh files, a folder of meshes, or --list FILE")
    unique = sorted({str(p.resolve()) for p in paths})
    stems: dict[str, int] = {}
    for u in unique:
        stems[Path(u).stem] = stems.get(Path(u).stem, 0) + 1
    items = []
    for u in unique:
        stem = Path(u).stem or "object"
        name = stem if stems[stem] == 1 else f"{stem}-{hashlib.sha256(u.encode()).hexdigest()[:6]}"
        items.append(BatchItem(name, u))
    return items


class ObjectState(enum.Enum):
    """Where an object of a batch ended: finished with grasps, or failed (and why, in ``error``)."""

    DONE = "done"
    FAILED = "failed"


@dataclass
class ObjectStatus:
    name: str
    path: str
    status: ObjectState
    error: str = ""
    counts: dict[str, int] = field(default_factory=dict)
    candidates: int = 0
    trials: int = 0
    grasps: int = 0
    resumed: bool = False  # finished by an earlier batch

    def to_json(self) -> dict[str, Any]:
        return {"name": self.name, "path": self.path, "status": self.status.value, "error": self.error,
                "folder": self.name, "counts": self.counts, "candidates": self.candidates,
                "trials": self.trials, "grasps": self.grasps}


@dataclass
class BatchSummary:
    out: Path
    executor: ExecutorName
    objects: list[ObjectStatus]
    trials: int  # simulated by this invocation
    seconds: float
    table: Path | None = None

    @property
    def failures(self) -> list[ObjectStatus]:
        return [o for o in self.objects if o.status is ObjectState.FAILED]


def progress_info(trials: int, seconds: float, failures: dict[str, str]) -> str:
    """The batch's status line: trials simulated, trials/s, the failed objects."""
    fails = f", failures {len(failures)}: {', '.join(sorted(failures))}" if failures else ""
    return f"{trials} trials, {trials / seconds if seconds > 0 else 0.0:.1f}/s{fails}"


class _Statuses:
    """The batch's objects as they end (finished before, done, failed), the failures by name and
    the trials this invocation simulated: what :func:`drive` tells :func:`run_batch`."""

    def __init__(self, items: Sequence[BatchItem], executor: Executor) -> None:
        self.executor = executor
        self.paths = {item.name: item.path for item in items}
        self.by_name: dict[str, ObjectStatus] = {}
        self.failures: dict[str, str] = {}
        self.trials = 0

    def to_do(self, base: RunConfig, items: Sequence[BatchItem], out: Path, *, force: bool) -> list[ObjectRun]:
        """The objects still to do; those an earlier batch finished with this config are ended already."""
        runs: list[ObjectRun] = []
        for item in items:
            cfg = replace(base, object=item.path, out=str(out / item.name))
            folder = out / item.name
            digest = finished_digest(folder)
            if digest is not None and digest == config_digest(cfg) and not force:
                self.by_name[item.name] = _finished_status(item, folder, resumed=True)
                continue
            runs.append(ObjectRun(item.name, cfg, folder, force=force))
        self.failures = {o.name: o.error for o in self.by_name.values() if o.status is ObjectState.FAILED}
        return runs

    def on_failed(self, run: ObjectRun, message: str) -> None:
        self.by_name[run.name] = ObjectStatus(run.name, self.paths[run.name], ObjectState.FAILED, error=message)
        self.failures[run.name] = message
        log.warning("%s: %s", run.name, message)

    def on_unit(self, run: ObjectRun, trajs: list[Trajectory], _: object) -> None:
        self.trials += len(trajs)

    def on_done(self, run: ObjectRun) -> None:
        summary, _ = run.finish(self.executor)
        run.drop(self.executor)
        st = _finished_status(BatchItem(run.name, self.paths[run.name]), summary.out, resumed=False)
        self.by_name[run.name] = st
        if st.status is ObjectState.FAILED:
            self.failures[run.name] = st.error


def _open_dataset(out: Path) -> None:
    """``out`` as a dataset folder: new, empty or a batch's (InputError otherwise), marked as a batch's."""
    if out.exists() and not out.is_dir():
        raise InputError(f"--out '{out}' is a file: give a folder for the dataset")
    if out.exists() and any(out.iterdir()) and not (out / INDEX).exists() and not (out / ".pbss-batch").exists():
        raise InputError(f"--out '{out}' exists and is not a PBSS dataset folder: choose another --out")
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(out / ".pbss-batch", f"pbss {__version__}\n".encode())


def run_batch(  # noqa: PLR0913 - a public signature (pbss batch, benchmarks, tests); options keyword-only
    base: RunConfig,
    items: Sequence[BatchItem],
    *,
    out: Path,
    executor: Executor,
    cache_dir: Path | None = None,
    force: bool = False,
    table_format: str = "csv",
    reporter: Reporter | None = None,
) -> BatchSummary:
    """Every object of ``items`` through the whole pipeline with ``base``'s settings: each is an
    :class:`~pbss_engine.orchestration.stages.ObjectRun`, and :func:`~pbss_engine.orchestration.stages.drive`
    runs them all on ``executor`` (closed at the end). reporter: one task, objects done of all
    (:func:`progress_info` beside it)."""
    t0 = time.perf_counter()
    out = Path(out)
    _open_dataset(out)
    statuses = _Statuses(items, executor)
    runs = statuses.to_do(base, items, out, force=force)
    clean = False
    with task(reporter, f"batch of {len(items)} objects ({executor.name})", total=len(items), unit="objects") as shown:

        def on_round() -> None:
            info = progress_info(statuses.trials, time.perf_counter() - t0, statuses.failures)
            shown.update(len(statuses.by_name), info=info)

        try:
            drive(runs, executor, cache_dir=cache_dir, keep_going=True, on_unit=statuses.on_unit,
                  on_done=statuses.on_done, on_failed=statuses.on_failed, on_round=on_round)
            clean = True
        finally:
            executor.close(wait=clean)  # interrupted: do not wait for a decomposition to end

    ordered = [statuses.by_name[i.name] for i in items if i.name in statuses.by_name]
    table = write_index(out, base, ordered, executor=executor.name, table_format=table_format)
    return BatchSummary(out, executor.name, ordered, statuses.trials, time.perf_counter() - t0, table)


def _finished_status(item: BatchItem, folder: Path, *, resumed: bool) -> ObjectStatus:
    run = read_run_record(folder)
    counts = run.counts
    st = ObjectStatus(item.name, item.path, ObjectState.DONE, counts=counts, candidates=run.candidates,
                      trials=run.trials, grasps=run.grasps, resumed=resumed)
    if run.grasps == 0:
        st.status = ObjectState.FAILED
        st.error = (f"no candidate held ({run.candidates} tried: "
                    + ", ".join(f"{k} {v}" for k, v in counts.items() if v) + ")")
    return st


def write_index(out: Path, base: RunConfig, objects: Sequence[ObjectStatus], *, executor: ExecutorName,
                table_format: str) -> Path:
    """``dataset.json`` and the flat table, from the objects' own finished folders."""
    rows: list[tuple[object, ...]] = []
    for o in objects:
        h5 = out / o.name / "grasps.h5"
        if o.status is ObjectState.DONE or h5.exists():
            rows.extend(table_rows(o.name, read_grasps_h5(h5)))
    table = out / f"grasps.{table_format}"
    write_table(table, rows, fmt=table_format)
    cfg = base.to_json()
    cfg.pop("object", None)
    cfg.pop("out", None)
    index = {
        "generator": f"pbss {__version__}",
        "gripper": base.gripper,
        "config": cfg,
        "executor": RECORDED_EXECUTOR.get(executor, executor),
        "table": table.name,
        "objects": [o.to_json() for o in objects],
        "totals": {
            "objects": len(objects),
            "done": sum(o.status is ObjectState.DONE for o in objects),
            "failed": sum(o.status is ObjectState.FAILED for o in objects),
            "grasps": sum(o.grasps for o in objects),
            "trials": sum(o.trials for o in objects),
        },
    }
    atomic_write_bytes(out / INDEX, json.dumps(index, indent=2).encode())
    return table


def check_folders(base: RunConfig, items: Sequence[BatchItem], out: Path, *, force: bool) -> list[BatchItem]:
    """The objects still to do in ``out``; InputError, naming ``--force``, when an object's folder
    holds a run (finished or not) of another config. Nothing is written."""
    todo, other = [], []
    for item in items:
        cfg = replace(base, object=item.path, out=str(out / item.name))
        folder = out / item.name
        digest = config_digest(cfg)
        done = finished_digest(folder)
        if done is None:
            try:
                started = json.loads((folder / "parts" / "progress.json").read_text()).get("config_digest")
            except (OSError, ValueError, AttributeError):
                started = None
            if started is not None and started != digest:
                other.append(item.name)
            todo.append(item)
        elif done != digest:
            other.append(item.name)
            todo.append(item)
        elif force:
            todo.append(item)
    if other and not force:
        names = ", ".join(other[:5]) + (f" and {len(other) - 5} more" if len(other) > 5 else "")
        raise InputError(f"'{out}' holds runs of another config ({names}): pass --force to redo them "
                         "or choose another --out")
    return todo


def unit_decisions(out: Path, names: Sequence[str], *, show: int = 4) -> list[str]:
    """How each finished object's units were read (from its run.json), grouped: "2 read as
    millimetres (a, b)", "1 with --scale 0.01 (c)"; with --fit, the factor is in the final scale."""
    groups: dict[str, list[str]] = {}
    for name in names:
        try:
            reason = read_run_record(out / name).object.scale_reason
        except InputError:
            continue
        head = reason.split(";", maxsplit=1)[0]
        kind = head.split(": ")[-1] if ": " in head else f"with {head}"
        if "fitted" in reason:
            kind += ", then fitted to the gripper"
        groups.setdefault(kind, []).append(name)
    out_lines = []
    for kind, members in groups.items():
        listed = ", ".join(members[:show]) + (f" and {len(members) - show} more" if len(members) > show else "")
        out_lines.append(f"{len(members)} {kind} ({listed})")
    return out_lines
