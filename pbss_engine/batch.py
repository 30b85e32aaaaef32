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
from collections import deque
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, wait
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from pbss_engine import __version__
from pbss_engine.config import ExecutorName, RunConfig
from pbss_engine.errors import InputError, PbssError
from pbss_engine.executors import Executor, describe, unwrap
from pbss_engine.fileio import atomic_write_bytes
from pbss_engine.io.grasps import read_grasps_h5, table_rows, write_table
from pbss_engine.io.run_record import read_run_record
from pbss_engine.mesh import MESH_SUFFIXES
from pbss_engine.pipeline import Prepared, RunFolder, config_digest, finished_digest
from pbss_engine.trial import Trajectory

log = logging.getLogger("pbss.batch")

INDEX = "dataset.json"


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


@dataclass(frozen=True)
class BatchProgress:
    objects_done: int
    objects_total: int
    trials: int
    trials_per_s: float
    eta_s: float  # nan until an object finished
    failures: dict[str, str]


@dataclass
class _Job:
    item: BatchItem
    cfg: RunConfig
    folder: RunFolder | None = None
    prep: Prepared | None = None
    trajectories: list[Trajectory] = field(default_factory=list)
    outstanding: int = 0
    resumed: int = 0
    sim_s: float = 0.0
    t_start: float = 0.0
    attempts: int = 0
    failed: bool = False


def run_batch(
    base: RunConfig,
    items: Sequence[BatchItem],
    *,
    out: Path,
    executor: Executor,
    cache_dir: Path | None = None,
    force: bool = False,
    table_format: str = "csv",
    progress: Callable[[BatchProgress], None] | None = None,
) -> BatchSummary:
    """Every object of ``items`` through the whole pipeline with ``base``'s settings."""
    t0 = time.perf_counter()
    out = Path(out)
    chunk_size = base.chunk_size
    if out.exists() and not out.is_dir():
        raise InputError(f"--out '{out}' is a file: give a folder for the dataset")
    if out.exists() and any(out.iterdir()) and not (out / INDEX).exists() and not (out / ".pbss-batch").exists():
        raise InputError(f"--out '{out}' exists and is not a PBSS dataset folder: choose another --out")
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(out / ".pbss-batch", f"pbss {__version__}\n".encode())

    statuses: dict[str, ObjectStatus] = {}
    prep_queue: deque[_Job] = deque()
    for item in items:
        cfg = replace(base, object=item.path, out=str(out / item.name))
        folder = out / item.name
        digest = finished_digest(folder)
        if digest is not None and digest == config_digest(cfg) and not force:
            statuses[item.name] = _finished_status(item, folder, resumed=True)
            continue
        prep_queue.append(_Job(item, cfg))

    inflight: dict[Future[Any], tuple[str, _Job, str]] = {}
    chunk_queue: deque[tuple[_Job, str, list[Any]]] = deque()
    trials = 0
    failures: dict[str, str] = {o.name: o.error for o in statuses.values() if o.status is ObjectState.FAILED}

    prepared: set[str] = set()  # objects prepared and not yet finished or failed

    def fail(job: _Job, message: str) -> None:
        job.failed = True
        statuses[job.item.name] = ObjectStatus(job.item.name, job.item.path, ObjectState.FAILED, error=message)
        failures[job.item.name] = message
        log.warning("%s: %s", job.item.name, message)
        if job.prep is not None:
            executor.release(job.prep)
            job.prep, job.trajectories = None, []
        prepared.discard(job.item.name)

    def report() -> None:
        if progress is None:
            return
        elapsed = time.perf_counter() - t0
        done = len(statuses)
        fresh = sum(1 for s in statuses.values() if not s.resumed)
        left = len(items) - done
        eta = elapsed / fresh * left if fresh else float("nan")
        progress(BatchProgress(done, len(items), trials, trials / elapsed if elapsed > 0 else 0.0,
                               0.0 if left == 0 else eta, dict(failures)))

    def finalize(job: _Job) -> None:
        assert job.folder is not None and job.prep is not None
        prep = job.prep
        summary, _ = job.folder.finish(job.prep, job.trajectories, simulation_s=job.sim_s, workers=executor.cpus,
                                       resumed=job.resumed, t_start=job.t_start,
                                       simulate_with=lambda cands: list(executor.submit_chunk(prep, cands).result()[0]))
        executor.release(job.prep)
        st = _finished_status(job.item, summary.out, resumed=False)
        statuses[job.item.name] = st
        if st.status is ObjectState.FAILED:
            failures[job.item.name] = st.error
        job.prep, job.trajectories = None, []
        prepared.discard(job.item.name)

    def on_prepared(job: _Job, prep: Prepared) -> None:
        assert job.folder is not None
        job.prep = prep
        prepared.add(job.item.name)
        job.trajectories = job.folder.start(prep)
        done_ids = {t.candidate_id for t in job.trajectories}
        job.resumed = len(done_ids)
        cands = list(prep.candidates)
        for k in range(0, len(cands), chunk_size):
            todo = [c for c in cands[k : k + chunk_size] if c.id not in done_ids]
            if todo:
                chunk_queue.append((job, f"chunk_{k // chunk_size:05d}", todo))
                job.outstanding += 1
        if job.outstanding == 0:
            finalize(job)

    def submit_prepare(job: _Job) -> None:
        job.attempts += 1
        job.t_start = time.perf_counter()
        inflight[executor.submit_prepare(job.cfg, cache_dir)] = ("prepare", job, "")

    clean = False
    try:
        while prep_queue or chunk_queue or inflight:
            while chunk_queue and sum(1 for k, _, _ in inflight.values() if k == "chunk") < executor.chunk_slots:
                job, name, cands = chunk_queue.popleft()
                if job.failed:
                    continue
                assert job.prep is not None
                inflight[executor.submit_chunk(job.prep, cands)] = ("chunk", job, name)
            # keep every preparation slot busy (CoACD overlaps simulation), but hold at most a few
            # prepared objects waiting for simulation: memory stays bounded, objects finish in order
            while (prep_queue and sum(1 for k, _, _ in inflight.values() if k == "prepare") < executor.prepare_slots
                   and len(prepared) <= executor.prepare_slots + 1):
                job = prep_queue.popleft()
                try:
                    job.folder = RunFolder(out / job.item.name, job.cfg, force=force)
                except PbssError as e:
                    fail(job, str(e))
                    continue
                submit_prepare(job)
            if not inflight:
                continue
            finished, _ = wait(list(inflight), return_when=FIRST_COMPLETED)
            for fut in finished:
                kind, job, name = inflight.pop(fut)
                error = fut.exception()
                if error is not None and kind == "prepare" and executor.crashed(error) and job.attempts < 2:
                    executor.recover()  # the other preparations in flight died with the pool: again
                    for f2, (k2, j2, _) in list(inflight.items()):
                        if k2 == "prepare":
                            inflight.pop(f2)
                            j2.attempts -= 1
                            submit_prepare(j2)
                    submit_prepare(job)
                    continue
                if error is not None:
                    if not job.failed:
                        msg = describe(error)
                        fail(job, msg if kind == "prepare" else f"simulation failed: {msg}")
                    if not isinstance(unwrap(error), Exception):
                        raise unwrap(error)
                    continue
                if job.failed:
                    continue
                if kind == "prepare":
                    try:
                        on_prepared(job, fut.result())
                    except PbssError as e:
                        fail(job, str(e))
                    continue
                trajs, seconds = fut.result()
                assert job.folder is not None
                job.folder.save_part(trajs, name)
                job.trajectories.extend(trajs)
                job.sim_s += seconds
                job.outstanding -= 1
                trials += len(trajs)
                if job.outstanding == 0:
                    finalize(job)
            report()
        clean = True
    finally:
        executor.close(wait=clean)  # interrupted: do not wait for a decomposition to end

    ordered = [statuses[i.name] for i in items if i.name in statuses]
    table = write_index(out, base, ordered, executor=executor.name, table_format=table_format)
    return BatchSummary(out, executor.name, ordered, trials, time.perf_counter() - t0, table)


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
        "executor": executor,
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
