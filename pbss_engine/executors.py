"""Where ``pbss batch`` runs its work units: this machine (``local``) or a Ray cluster (``ray``).

Two kinds of unit: *prepare* one object (load, sample candidates, CoACD + scene, cached) and
*simulate* one chunk of its candidates. Both executors hand back ``concurrent.futures.Future``s,
so the batch driver streams results the same way from either; results never depend on where a
unit ran (a trial's outcome is independent of its batch and thread — tested).

- ``LocalExecutor``: object preparation in spawned worker processes (CoACD is single-threaded and
  slow), simulation in this process with mujoco.rollout's native threads on every core. The two
  overlap: while one object decomposes, the others simulate.
- ``RayExecutor``: the same units as Ray tasks of one CPU each, on a local Ray started on demand
  or an existing cluster (``address``). The mesh travels as bytes and the scene folder comes
  back as bytes, so workers need no shared filesystem, only PBSS installed.
"""

from __future__ import annotations

import hashlib
import logging
import os
import signal
import socket
import tempfile
import time
from collections.abc import Sequence
from concurrent.futures import Future, ProcessPoolExecutor, ThreadPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import replace
from multiprocessing import get_context
from pathlib import Path
from typing import Any, Protocol, get_args

from pbss_engine.config import ExecutorName, RunConfig
from pbss_engine.errors import InputError, MissingDependencyError, PbssError
from pbss_engine.pipeline import Prepared, prepare
from pbss_engine.sampling import Candidate
from pbss_engine.trial import RunnerCache, Trajectory, TrialConfig, run_in_worker

log = logging.getLogger("pbss.batch")

ChunkResult = tuple[list[Trajectory], float]  # trajectories, seconds spent simulating them


class Executor(Protocol):
    name: ExecutorName
    cpus: int
    prepare_slots: int  # object preparations kept in flight
    chunk_slots: int  # simulation chunks kept in flight

    def submit_prepare(self, cfg: RunConfig, cache_dir: Path | None) -> Future[Prepared]: ...

    def submit_chunk(self, prep: Prepared, candidates: Sequence[Candidate]) -> Future[ChunkResult]: ...

    def release(self, prep: Prepared) -> None: ...

    def crashed(self, error: BaseException) -> bool: ...

    def recover(self) -> None: ...

    def close(self, *, wait: bool = True) -> None: ...


def _quiet_worker() -> None:
    # Ctrl-C reaches the whole process group: the driver handles it, its workers just stop with it
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    from pbss_engine.mujoco_log import route_mujoco_log

    route_mujoco_log()  # $PBSS_MUJOCO_LOG, as the driver chose: not MUJOCO_LOG.TXT in the working folder


def _prepare_job(cfg: RunConfig, cache_dir: Path | None) -> Prepared:
    return prepare(cfg, cache_dir=cache_dir)


class LocalExecutor:
    """Every core of this machine: preparation processes beside simulation threads."""

    name: ExecutorName = "local"

    def __init__(self, *, workers: int = 0, prepare_workers: int = 0) -> None:
        self.cpus = workers or os.cpu_count() or 1
        self.prepare_slots = prepare_workers or self.cpus
        self.chunk_slots = 2  # one simulating, one queued behind it: the cores never wait for the driver
        self._runners = RunnerCache()
        self._sim = ThreadPoolExecutor(1, thread_name_prefix="pbss-sim")
        self._prep = self._new_pool()

    def _new_pool(self) -> ProcessPoolExecutor:
        # spawn: forking a process that runs native simulation threads is not safe
        return ProcessPoolExecutor(self.prepare_slots, mp_context=get_context("spawn"), initializer=_quiet_worker)

    def submit_prepare(self, cfg: RunConfig, cache_dir: Path | None) -> Future[Prepared]:
        return self._prep.submit(_prepare_job, cfg, cache_dir)

    def submit_chunk(self, prep: Prepared, candidates: Sequence[Candidate]) -> Future[ChunkResult]:
        return self._sim.submit(self._simulate, prep, list(candidates))

    def _simulate(self, prep: Prepared, candidates: list[Candidate]) -> ChunkResult:
        runner = self._runners.get(prep.scene_xml, prep.cfg.trial, nthread=self.cpus,
                                   backend=prep.cfg.physics_backend)
        t0 = time.perf_counter()
        trajs = runner.run(candidates)
        return trajs, time.perf_counter() - t0

    def release(self, prep: Prepared) -> None:
        self._runners.drop(prep.scene_xml)

    def crashed(self, error: BaseException) -> bool:
        return isinstance(error, BrokenProcessPool)

    def recover(self) -> None:
        self._prep.shutdown(wait=False, cancel_futures=True)
        self._prep = self._new_pool()

    def close(self, *, wait: bool = True) -> None:
        self._prep.shutdown(wait=wait, cancel_futures=True)
        self._sim.shutdown(wait=wait, cancel_futures=True)


# -- Ray ----------------------------------------------------------------------------------------

def _ray_worker() -> None:
    """What a pool worker's initializer does (:func:`_quiet_worker`), at the start of every Ray task
    (a Ray worker runs no initializer of ours, in the driver's working folder): MuJoCo's log goes to
    $PBSS_MUJOCO_LOG (a local Ray's workers inherit the driver's) or the worker's temporary folder."""
    from pbss_engine.mujoco_log import route_mujoco_log

    route_mujoco_log()


def _ray_prepare(cfg: RunConfig, file_name: str, data: bytes, cache_dir: str | None) -> Prepared:
    """Prepare on a worker from the mesh's bytes; the result names the driver's path."""
    _ray_worker()
    with tempfile.TemporaryDirectory(prefix="pbss-mesh-") as tmp:
        local = Path(tmp) / file_name
        local.write_bytes(data)
        try:
            prep = prepare(replace(cfg, object=str(local)), cache_dir=Path(cache_dir) if cache_dir else None)
        except PbssError as e:  # name the user's file, not this worker's copy of it
            e.args = tuple(str(a).replace(str(local), cfg.object) for a in e.args)
            raise
    return replace(prep, cfg=cfg, obj=replace(prep.obj, path=cfg.object))


def _ray_simulate(scene: tuple[str, dict[str, bytes], TrialConfig, str], candidates: list[Candidate]) -> ChunkResult:
    """One chunk on a Ray worker: the scene's files are written once per worker (by content hash)
    and its runner is kept in the worker process's runner cache (:func:`run_in_worker`)."""
    _ray_worker()
    key, files, trial, physics = scene
    folder = Path(tempfile.gettempdir()) / "pbss-ray-scenes" / key
    folder.mkdir(parents=True, exist_ok=True)
    for name, blob in files.items():
        if not (folder / name).exists():
            from pbss_engine.fileio import atomic_write_bytes

            atomic_write_bytes(folder / name, blob)
    t0 = time.perf_counter()
    trajs = run_in_worker(str(folder / "scene.xml"), trial, physics, candidates)
    return trajs, time.perf_counter() - t0


class RayExecutor:
    """Ray tasks of one CPU: a local Ray started here (127.0.0.1, no dashboard) or ``address``."""

    name: ExecutorName = "ray"

    def __init__(self, *, address: str | None = None, cpus: int = 0) -> None:
        try:
            import ray
        except ImportError:
            raise MissingDependencyError("ray", "--executor ray", "ray") from None
        self._ray = ray
        self._owns = False
        self._remote_cache = bool(address)
        if not ray.is_initialized():
            kwargs: dict[str, Any] = {"log_to_driver": False, "logging_level": logging.ERROR}
            if address:
                _check_reachable(address)
                try:
                    ray.init(address=address, **kwargs)
                except (ConnectionError, RuntimeError, ValueError) as e:
                    raise InputError(f"cannot reach the Ray cluster at '{address}' ({e}): check --address "
                                     "(e.g. ray://head:10001 or head:6379) and that `ray status` works there") from None
            else:
                ray.init(num_cpus=cpus or os.cpu_count() or 1, include_dashboard=False,
                         _node_ip_address="127.0.0.1", **kwargs)
            self._owns = True
        self.cpus = max(1, int(ray.cluster_resources().get("CPU", 1)))
        self.prepare_slots = self.cpus
        self.chunk_slots = 2 * self.cpus
        self._prepare = ray.remote(num_cpus=1, max_retries=1)(_ray_prepare)
        self._simulate = ray.remote(num_cpus=1, max_retries=2)(_ray_simulate)
        self._scenes: dict[str, Any] = {}

    def submit_prepare(self, cfg: RunConfig, cache_dir: Path | None) -> Future[Prepared]:
        try:
            data = Path(cfg.object).read_bytes()
        except OSError as e:
            f: Future[Prepared] = Future()
            f.set_exception(InputError(f"cannot read object '{cfg.object}' ({e.strerror}): check the path"))
            return f
        # a cluster's workers keep their own cache ($PBSS_CACHE or ~/.cache/pbss there)
        cache = None if self._remote_cache or cache_dir is None else str(cache_dir)
        ref = self._prepare.remote(cfg, Path(cfg.object).name, data, cache)
        return ref.future()  # type: ignore[no-any-return]

    def submit_chunk(self, prep: Prepared, candidates: Sequence[Candidate]) -> Future[ChunkResult]:
        ref = self._scenes.get(prep.scene_xml)
        if ref is None:
            h = hashlib.sha256()
            for name in sorted(prep.scene_files):
                h.update(name.encode())
                h.update(prep.scene_files[name])
            h.update(repr(prep.cfg.trial).encode())
            ref = self._ray.put((h.hexdigest()[:20], prep.scene_files, prep.cfg.trial, prep.cfg.physics_backend))
            self._scenes[prep.scene_xml] = ref
        return self._simulate.remote(ref, list(candidates)).future()  # type: ignore[no-any-return]

    def release(self, prep: Prepared) -> None:
        self._scenes.pop(prep.scene_xml, None)

    def crashed(self, error: BaseException) -> bool:
        return False  # Ray retries a task whose worker died (max_retries)

    def recover(self) -> None:
        pass

    def close(self, *, wait: bool = True) -> None:
        if self._owns:
            self._ray.shutdown()


def _check_reachable(address: str, timeout: float = 5.0) -> None:
    """Fail fast on a cluster address nothing answers at (``ray.init`` would retry for minutes)."""
    if address == "auto":
        return
    hostport = address.split("://", 1)[-1].rsplit("/", 1)[0]
    host, sep, port = hostport.rpartition(":")
    if not sep or not port.isdigit():
        raise InputError(f"--address '{address}' is not host:port: use e.g. head:6379 (or ray://head:10001)")
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout):
            pass
    except OSError as e:
        raise InputError(f"nothing answers at the Ray address '{address}' ({e.strerror or e}): start the cluster "
                         "with `ray start --head`, or check --address") from None


def unwrap(error: BaseException) -> BaseException:
    """The user's error inside a Ray task error (which also carries the remote traceback)."""
    cause = getattr(error, "cause", None)
    return cause if isinstance(cause, BaseException) else error


def describe(error: BaseException) -> str:
    e = unwrap(error)
    if isinstance(e, PbssError):
        return str(e)
    return f"{type(e).__name__}: {e}"


def make_executor(name: ExecutorName | str, *, address: str | None = None, workers: int = 0,
                  prepare_workers: int = 0) -> Executor:
    if name == "local":
        if address:
            raise InputError("--address is for --executor ray: drop it, or add --executor ray")
        return LocalExecutor(workers=workers, prepare_workers=prepare_workers)
    if name == "ray":
        return RayExecutor(address=address, cpus=workers)
    raise InputError(f"unknown executor '{name}': use {' or '.join(get_args(ExecutorName))}")
