"""Where work units run: this process's threads, worker processes, or a Ray cluster.

Two kinds of unit: *prepare* one object (load, sample candidates, CoACD + scene, cached) and
*simulate* one chunk of its candidates. Every executor hands back ``concurrent.futures.Future``s,
so :mod:`~pbss_engine.orchestration.stages` streams results the same way from each; results never
depend on where a unit ran (a trial's outcome is independent of its batch, thread and machine —
tested). An executor owns the trial runners it keeps (building one settles the fingers and, for
Warp, uploads the model): in its own :class:`~pbss_engine.trials.runner.RunnerCache` for threads, inside
each worker process or Ray actor it started otherwise. There is no module-level state.

- :class:`ThreadExecutor` (``threads``, the default): simulation in this process with
  mujoco.rollout's native threads on every core; object preparation (batches) in spawned worker
  processes, so CoACD (single-threaded, slow) overlaps simulation.
- :class:`ProcessExecutor` (``processes``): simulation in worker processes of one thread each, each
  keeping its own runners; preparation as for threads.
- :class:`RayExecutor` (``ray``): Ray actors of one CPU each, on a local Ray started on demand or an
  existing cluster (``address``); each actor keeps its runners and prepares objects too. The mesh
  travels as bytes (:attr:`ships_files`) and the scene folder as bytes, so workers need no shared
  filesystem, only PBSS installed.
"""

from __future__ import annotations

import logging
import os
import queue
import signal
import socket
import tempfile
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ProcessPoolExecutor, ThreadPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field, replace
from multiprocessing import get_context
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any, Protocol, TypeVar, get_args

from pbss_engine.config import Backend, ExecutorName, RunConfig
from pbss_engine.errors import InputError, MissingDependencyError, PbssError
from pbss_engine.sampling import Candidate
from pbss_engine.sim.interface import PhysicsBackend
from pbss_engine.trials.runner import RunnerCache, Trajectory, TrialConfig

log = logging.getLogger("pbss.batch")

T = TypeVar("T")
ChunkResult = tuple[list[Trajectory], float]  # trajectories, seconds spent simulating them


@dataclass(frozen=True)
class SimScene:
    """What simulating an object's trials needs wherever they run: the scene MJCF on this machine
    (also the key its runners are cached by), the trial protocol, the physics backend, and the
    scene folder's files (name → bytes) for workers that do not share this filesystem."""

    xml: str
    trial: TrialConfig
    physics: PhysicsBackend | str = PhysicsBackend.MUJOCO
    files: dict[str, bytes] = field(default_factory=dict, repr=False, compare=False)


class Executor(Protocol):
    """Where a run's or a batch's units run (``pbss run/batch --executor``)."""

    name: ExecutorName
    cpus: int
    prepare_slots: int  # object preparations kept in flight
    chunk_slots: int  # simulation chunks kept in flight
    ships_files: bool  # units run where this machine's files may not be: send a mesh as bytes
    own_cache: bool  # its workers keep their own CoACD cache (a cluster's machines): pass none

    def describe(self) -> str:
        """Where trials run, for a progress line: "4 threads", "2 processes", "8 Ray CPUs"."""

    def submit_prepare(self, fn: Callable[..., T], *args: Any) -> Future[T]:
        """``fn(*args)`` on a preparation slot; ``fn`` must be importable by name (it is pickled)."""

    def submit_chunk(self, scene: SimScene, candidates: Sequence[Candidate]) -> Future[ChunkResult]:
        """Every trial of ``candidates`` in ``scene``, candidate-major."""

    def release(self, scene: SimScene) -> None:
        """The object of ``scene`` is finished: forget what is kept for it."""

    def crashed(self, error: BaseException) -> bool:
        """``error`` (of a preparation) means its worker died, with the others in flight."""

    def recover(self) -> None:
        """Start over after :meth:`crashed`; the preparations in flight are to be submitted again."""

    def close(self, *, wait: bool = True) -> None:
        """Stop; units not started are cancelled. ``wait``: for the running ones to end."""


def _quiet_worker() -> None:
    # Ctrl-C reaches the whole process group: the driver handles it, its workers just stop with it
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    from pbss_engine.sim.mujoco_log import route_mujoco_log

    route_mujoco_log()  # $PBSS_MUJOCO_LOG, as the driver chose: not MUJOCO_LOG.TXT in the working folder


def _simulate(runners: RunnerCache, scene: SimScene, candidates: Sequence[Candidate], *, nthread: int) -> ChunkResult:
    runner = runners.get(scene.xml, scene.trial, nthread=nthread, backend=scene.physics)
    t0 = time.perf_counter()
    trajs = runner.run(list(candidates))
    return trajs, time.perf_counter() - t0


def _plural(n: int, word: str, many: str) -> str:
    return f"{n} {word if n == 1 else many}"


class _LocalPreparation:
    """Object preparation in spawned processes (forking a process that runs native simulation
    threads is not safe), started on the first preparation: a single run prepares in-process."""

    prepare_slots: int
    _prep: ProcessPoolExecutor | None = None

    def _pool(self) -> ProcessPoolExecutor:
        if self._prep is None:
            self._prep = ProcessPoolExecutor(self.prepare_slots, mp_context=get_context("spawn"),
                                             initializer=_quiet_worker)
        return self._prep

    def submit_prepare(self, fn: Callable[..., T], *args: Any) -> Future[T]:
        return self._pool().submit(fn, *args)

    def crashed(self, error: BaseException) -> bool:
        return isinstance(error, BrokenProcessPool)

    def recover(self) -> None:
        if self._prep is not None:
            self._prep.shutdown(wait=False, cancel_futures=True)
        self._prep = None

    def _close_preparation(self, wait: bool) -> None:
        if self._prep is not None:
            self._prep.shutdown(wait=wait, cancel_futures=True)


class ThreadExecutor(_LocalPreparation):
    """Trials in this process on ``workers`` native threads (mujoco.rollout), one chunk at a time."""

    name: ExecutorName = "threads"
    ships_files = False
    own_cache = False

    def __init__(self, *, workers: int = 0, prepare_workers: int = 0) -> None:
        self.cpus = workers or os.cpu_count() or 1
        self.prepare_slots = prepare_workers or self.cpus
        self.chunk_slots = 2  # one simulating, one queued behind it: the cores never wait for the driver
        self._runners = RunnerCache()
        self._sim = ThreadPoolExecutor(1, thread_name_prefix="pbss-sim")

    def describe(self) -> str:
        return _plural(self.cpus, "thread", "threads")

    def submit_chunk(self, scene: SimScene, candidates: Sequence[Candidate]) -> Future[ChunkResult]:
        return self._sim.submit(_simulate, self._runners, scene, list(candidates), nthread=self.cpus)

    def release(self, scene: SimScene) -> None:
        self._runners.drop(scene.xml)

    def close(self, *, wait: bool = True) -> None:
        self._close_preparation(wait)
        self._sim.shutdown(wait=wait, cancel_futures=True)


LocalExecutor = ThreadExecutor  # its name before processes and Ray ran single runs too


def simulate(scene_xml: str | Path, candidates: Sequence[Candidate], trial: TrialConfig, *, workers: int = 0,
             physics: PhysicsBackend | str = PhysicsBackend.MUJOCO) -> list[Trajectory]:
    """Every trial of ``candidates`` in the scene ``scene_xml`` (``Scene.xml_path``), on ``workers``
    threads (0: every core), in candidate order: the one-call form of a :class:`ThreadExecutor`
    unit, for scripts and benchmarks."""
    if not candidates:
        return []
    executor = ThreadExecutor(workers=workers)
    try:
        return executor.submit_chunk(SimScene(str(scene_xml), trial, physics), candidates).result()[0]
    finally:
        executor.close()


class WorkerDied(PbssError):
    """A simulation worker process ended while it ran a unit (killed, out of memory, a crash)."""


def _serve(conn: Connection) -> None:
    """A simulation worker process: runs the chunks it is sent, its runners in a cache of its own."""
    _quiet_worker()
    runners = RunnerCache()
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            return
        if msg is None:
            return
        scene, candidates = msg
        try:
            reply: tuple[bool, Any] = (True, _simulate(runners, scene, candidates, nthread=1))
        except Exception as e:
            reply = (False, e)
        try:
            conn.send(reply)
        except Exception as e:  # an exception that does not pickle: its text still gets back
            conn.send((False, RuntimeError(f"{type(e).__name__}: {e}")))


class _WorkerPool:
    """``n`` spawned processes that keep state between units, fed from one queue by one thread each,
    each started on its first unit. A unit whose process died fails with :class:`WorkerDied` and
    the next unit starts a new process."""

    def __init__(self, n: int) -> None:
        self._ctx = get_context("spawn")
        self._queue: queue.SimpleQueue[tuple[Future[Any], tuple[Any, ...]] | None] = queue.SimpleQueue()
        self._procs: dict[int, Any] = {}
        self._threads = [threading.Thread(target=self._feed, args=(i,), daemon=True, name=f"pbss-worker-{i}")
                         for i in range(n)]
        for t in self._threads:
            t.start()

    def submit(self, *msg: Any) -> Future[Any]:
        f: Future[Any] = Future()
        self._queue.put((f, msg))
        return f

    def _feed(self, i: int) -> None:
        conn: Connection | None = None
        while (item := self._queue.get()) is not None:
            fut, msg = item
            if not fut.set_running_or_notify_cancel():
                continue
            if conn is None:
                conn, child = self._ctx.Pipe()
                proc = self._ctx.Process(target=_serve, args=(child,), daemon=True, name=f"pbss-worker-{i}")
                proc.start()
                child.close()
                self._procs[i] = proc
            try:
                conn.send(msg)
                ok, value = conn.recv()
            except (EOFError, OSError):
                proc = self._procs.pop(i)
                proc.join(timeout=5)
                fut.set_exception(WorkerDied(f"a simulation worker process ended (exit code {proc.exitcode}) "
                                             "while it ran a chunk"))
                conn = None
                continue
            if ok:
                fut.set_result(value)
            else:
                fut.set_exception(value)
        if conn is not None:
            try:
                conn.send(None)
            except OSError:
                pass
            conn.close()
            self._procs.pop(i).join(timeout=10)

    def shutdown(self, *, wait: bool) -> None:
        """Cancel the units not started and stop every process (``wait``: after its unit ends)."""
        while True:
            try:
                item = self._queue.get_nowait()
            except queue.Empty:
                break
            if item is not None:
                item[0].cancel()
        for _ in self._threads:
            self._queue.put(None)
        if wait:
            for t in self._threads:
                t.join()
        else:
            for proc in list(self._procs.values()):
                proc.terminate()


class ProcessExecutor(_LocalPreparation):
    """Trials in ``workers`` worker processes of one thread each, each keeping its own runners."""

    name: ExecutorName = "processes"
    ships_files = False
    own_cache = False

    def __init__(self, *, workers: int = 0, prepare_workers: int = 0) -> None:
        self.cpus = workers or os.cpu_count() or 1
        self.prepare_slots = prepare_workers or self.cpus
        self.chunk_slots = 2 * self.cpus
        self._pool_sim = _WorkerPool(self.cpus)

    def describe(self) -> str:
        return _plural(self.cpus, "process", "processes")

    def submit_chunk(self, scene: SimScene, candidates: Sequence[Candidate]) -> Future[ChunkResult]:
        return self._pool_sim.submit(replace(scene, files={}), list(candidates))  # same machine: the path will do

    def release(self, scene: SimScene) -> None:
        return  # each worker's cache forgets the least recently used scenes itself

    def close(self, *, wait: bool = True) -> None:
        self._close_preparation(wait)
        self._pool_sim.shutdown(wait=wait)


# -- Ray ----------------------------------------------------------------------------------------

class _RayWorker:
    """One Ray actor of one CPU: prepares objects and simulates chunks, keeping its runners and the
    scenes it was sent (written once, by content hash, under the worker's temporary folder)."""

    def __init__(self) -> None:
        _quiet_worker()
        self.runners = RunnerCache()
        self.root = Path(tempfile.gettempdir()) / "pbss-ray-scenes"

    def prepare(self, fn: Callable[..., Any], args: tuple[Any, ...]) -> Any:
        return fn(*args)

    def simulate(self, scene: tuple[str, SimScene], candidates: list[Candidate]) -> ChunkResult:
        from pbss_engine.fileio import atomic_write_bytes

        key, sim = scene
        folder = self.root / key
        for name, blob in sim.files.items():
            if not (folder / name).exists():
                atomic_write_bytes(folder / name, blob)
        return _simulate(self.runners, replace(sim, xml=str(folder / "scene.xml"), files={}), candidates, nthread=1)


class RayExecutor:
    """Ray actors of one CPU, one per CPU of the cluster: a local Ray started here (127.0.0.1, no
    dashboard) or ``address``. Each unit goes to the actor with the fewest units in flight."""

    name: ExecutorName = "ray"
    ships_files = True

    def __init__(self, *, address: str | None = None, cpus: int = 0) -> None:
        try:
            import ray
        except ImportError:
            raise MissingDependencyError("ray", "--executor ray", "ray") from None
        self._ray = ray
        self._owns = False
        self.own_cache = bool(address)  # a cluster's workers keep their own CoACD cache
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
        actor = ray.remote(num_cpus=1, max_restarts=2, max_task_retries=2)(_RayWorker)
        self._actors: list[Any] = [actor.remote() for _ in range(self.cpus)]
        self._load = [0] * self.cpus
        self._lock = threading.Lock()
        self._scenes: dict[str, Any] = {}

    def describe(self) -> str:
        return _plural(self.cpus, "Ray CPU", "Ray CPUs")

    def _call(self, method: str, *args: Any) -> Future[Any]:
        with self._lock:
            k = min(range(len(self._actors)), key=self._load.__getitem__)
            self._load[k] += 1
        fut: Future[Any] = getattr(self._actors[k], method).remote(*args).future()

        def done(_: Future[Any]) -> None:
            with self._lock:
                self._load[k] -= 1

        fut.add_done_callback(done)
        return fut

    def submit_prepare(self, fn: Callable[..., T], *args: Any) -> Future[T]:
        return self._call("prepare", fn, args)

    def submit_chunk(self, scene: SimScene, candidates: Sequence[Candidate]) -> Future[ChunkResult]:
        ref = self._scenes.get(scene.xml)
        if ref is None:
            import hashlib

            h = hashlib.sha256()
            for name in sorted(scene.files):
                h.update(name.encode())
                h.update(scene.files[name])
            h.update(repr(scene.trial).encode())
            ref = self._ray.put((h.hexdigest()[:20], scene))
            self._scenes[scene.xml] = ref
        return self._call("simulate", ref, list(candidates))

    def release(self, scene: SimScene) -> None:
        self._scenes.pop(scene.xml, None)

    def crashed(self, error: BaseException) -> bool:
        return False  # Ray restarts a dead actor and retries its units (max_restarts, max_task_retries)

    def recover(self) -> None:
        return

    def close(self, *, wait: bool = True) -> None:
        for a in self._actors:
            self._ray.kill(a)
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


DEPRECATED_EXECUTORS = {"local": "threads"}  # old name → the executor it means


def make_executor(name: ExecutorName | str, *, address: str | None = None, workers: int = 0,
                  prepare_workers: int = 0) -> Executor:
    """The executor ``name`` (threads | processes | ray; ``local`` is the old name of threads).
    workers: threads, processes or Ray CPUs to start (0 = every core; a cluster's own count)."""
    name = DEPRECATED_EXECUTORS.get(name, name)
    if name != "ray" and address:
        raise InputError("--address is for --executor ray: drop it, or add --executor ray")
    if name == "threads":
        return ThreadExecutor(workers=workers, prepare_workers=prepare_workers)
    if name == "processes":
        return ProcessExecutor(workers=workers, prepare_workers=prepare_workers)
    if name == "ray":
        return RayExecutor(address=address, cpus=workers)
    raise InputError(f"unknown executor '{name}': use {', '.join(get_args(Backend))}")


def executor_for(cfg: RunConfig, *, address: str | None = None) -> Executor:
    """Where a single run's trials run: ``cfg.backend`` on ``cfg.workers`` (mode ``hst``: one
    thread; processes with one worker: this process's thread, which is what a pool of one does)."""
    workers = 1 if cfg.mode == "hst" else (cfg.workers or os.cpu_count() or 1)
    name = "threads" if cfg.backend == "processes" and workers == 1 else cfg.backend
    return make_executor(name, address=address, workers=0 if name == "ray" and address else workers)


__all__ = ["ChunkResult", "Executor", "LocalExecutor", "ProcessExecutor", "RayExecutor", "SimScene", "ThreadExecutor",
           "WorkerDied", "describe", "executor_for", "make_executor", "unwrap"]
