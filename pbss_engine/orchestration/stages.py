"""One object through the stages, on any executor: prepare → sample → simulate → score → write.

``pbss run`` (:func:`run_stages`) is a batch of one: it prepares its object in this process (its
progress shown stage by stage) and hands the object to :func:`drive`, the same loop that
``pbss batch`` (:func:`pbss_engine.orchestration.batch.run_batch`) runs its objects through. An object's trials
are simulated in *units* of at most ``chunk_size`` candidates (and at most one simulation batch,
``trial.batch_size`` trials): each unit is a work unit of the executor, a resumable part of the run
folder (``parts/part_<k>.npz``, saved as it comes in, in candidate order), and a step of progress
and of cancelling. When every unit is in, :meth:`ObjectRun.finish` confirms the discovered grasps
(through the same executor), scores every candidate and writes the run folder.
"""

from __future__ import annotations

import hashlib
import json
import tempfile
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, wait
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from pbss_engine.config import RunConfig
from pbss_engine.errors import Cancelled, PbssError
from pbss_engine.gripper.registry import Gripper
from pbss_engine.mesh.load import ObjectMesh
from pbss_engine.orchestration.executors import Executor, SimScene, describe, executor_for, unwrap
from pbss_engine.orchestration.run_folder import (
    CandidateResult,
    Prepared,
    RunFolder,
    RunObserver,
    RunSummary,
    count_outcomes,
    default_out,
    finished_run,
    load_inputs,
    load_run,
    prepare,
    prepare_run,
    sampled_candidates,
    score_candidates,
)
from pbss_engine.progress import Reporter, task
from pbss_engine.sampling import Candidate
from pbss_engine.trials.runner import Trajectory


@dataclass(frozen=True)
class Unit:
    """A work unit: candidates of one object still to simulate, the ``index``-th unit to do, saved as
    ``parts/<part>.npz`` (``part_<k>``: the k-th ``unit_size`` candidates of the object)."""

    index: int
    part: str
    candidates: list[Candidate]


def unit_size(cfg: RunConfig) -> int:
    """Candidates per unit: ``chunk_size``, and no more than one simulation batch holds."""
    per_batch = max(1, cfg.trial.batch_size // max(1, len(cfg.trial.gravity)))
    return min(cfg.chunk_size, per_batch)


def sim_scene(prep: Prepared) -> SimScene:
    """What an executor needs to simulate ``prep``'s trials."""
    return SimScene(prep.scene_xml, prep.cfg.trial, prep.cfg.physics_backend, prep.scene_files)


def prepare_unit(cfg: RunConfig, cache_dir: str | None, mesh: tuple[str, bytes] | None = None) -> Prepared:
    """An object's preparation as a work unit (in a worker process or on another machine).
    mesh: the file's name and bytes, for a worker that cannot read this machine's files; the
    result and its errors name the driver's path."""
    cache = Path(cache_dir) if cache_dir else None
    if mesh is None:
        return prepare(cfg, cache_dir=cache)
    with tempfile.TemporaryDirectory(prefix="pbss-mesh-") as tmp:
        local = Path(tmp) / mesh[0]
        local.write_bytes(mesh[1])
        try:
            prep = prepare(replace(cfg, object=str(local)), cache_dir=cache)
        except PbssError as e:  # name the user's file, not this worker's copy of it
            e.args = tuple(str(a).replace(str(local), cfg.object) for a in e.args)
            raise
    return replace(prep, cfg=cfg, obj=replace(prep.obj, path=cfg.object))


class ObjectRun:
    """One object of a run or a batch: its run folder, its preparation, the trials done so far.

    Units come back in any order; :meth:`add` saves them and hands them on in candidate order, so
    a run folder's parts always hold the first units (what a kill leaves resumes from them).
    """

    def __init__(self, name: str, cfg: RunConfig, out: Path, *, force: bool = False, salt: str = "",
                 source: dict[str, Any] | None = None, score: bool = False) -> None:
        """score: score each unit as it comes in (counts and results for progress and observers)."""
        self.name, self.cfg, self.out = name, cfg, Path(out)
        self._force, self._salt, self._source, self._score = force, salt, source, score
        self.folder: RunFolder | None = None
        self.prep: Prepared | None = None
        self.trajectories: list[Trajectory] = []
        self.counts: dict[str, int] = {}
        self.resumed = 0
        self.sim_s = 0.0
        self.t_start = time.perf_counter()
        self.attempts = 0
        self.failed = False
        self.outstanding = 0
        self.planned: list[Unit] = []  # the units :meth:`start` found to do, until a driver takes them
        self.by_id: dict[str, Candidate] = {}
        self._waiting: dict[int, tuple[Unit, list[Trajectory]]] = {}
        self._next = 0

    def claim(self) -> RunFolder:
        """The run folder (PbssError when it holds another run, before anything is written)."""
        if self.folder is None:
            self.folder = RunFolder(self.out, self.cfg, force=self._force, salt=self._salt, source=self._source)
        return self.folder

    @property
    def scene(self) -> SimScene:
        assert self.prep is not None
        return sim_scene(self.prep)

    @property
    def total(self) -> int:
        """Trials of the whole object."""
        return 0 if self.prep is None else len(self.prep.candidates) * len(self.cfg.trial.gravity)

    def start(self, prep: Prepared) -> list[Unit]:
        """Write the candidates and the scene copy, read the trials saved earlier; the units to do."""
        self.prep = prep
        self.trajectories = self.claim().start(prep)
        done = {t.candidate_id for t in self.trajectories}
        self.resumed = len(done)
        cands = list(prep.candidates)
        self.by_id = {c.id: c for c in cands}
        if self._score:
            self.counts = count_outcomes(score_candidates(cands, self.trajectories, self.cfg.metric))
        size = unit_size(self.cfg)
        units: list[Unit] = []
        for k in range(0, len(cands), size):
            todo = [c for c in cands[k : k + size] if c.id not in done]
            if todo:
                units.append(Unit(len(units), f"part_{k // size:05d}", todo))
        self.outstanding = len(units)
        self.planned = units
        return units

    def add(self, unit: Unit, trajs: list[Trajectory], seconds: float) -> list[tuple[list[Trajectory], list[CandidateResult]]]:
        """A finished unit; returns the units now next in candidate order (each saved as a part)
        with their candidates' results (empty unless scoring)."""
        assert self.folder is not None
        self.sim_s += seconds
        self._waiting[unit.index] = (unit, trajs)
        out = []
        while self._next in self._waiting:
            done, ready = self._waiting.pop(self._next)
            self._next += 1
            self.outstanding -= 1
            self.folder.save_part(ready, self._free(done.part))
            self.trajectories.extend(ready)
            results: list[CandidateResult] = []
            if self._score:
                ids = list(dict.fromkeys(t.candidate_id for t in ready))
                results = score_candidates([self.by_id[i] for i in ids], ready, self.cfg.metric)
                for r in results:
                    self.counts[r.outcome.value] += 1
            out.append((ready, results))
        return out

    def _free(self, part: str) -> str:
        """``part``, or ``part_<n>`` where a part of that name exists already: it holds other
        trials (a run resumed with another chunk_size), which are never overwritten."""
        name, n = part, 0
        while (self.out / "parts" / f"{name}.npz").exists():
            n += 1
            name = f"{part}_{n}"
        return name

    def finish(self, executor: Executor, *, reporter: Reporter | None = None) -> tuple[RunSummary, list[CandidateResult]]:
        """Confirm the discovered grasps on ``executor``, score every candidate, write the folder."""
        assert self.folder is not None and self.prep is not None
        scene = self.scene
        return self.folder.finish(self.prep, self.trajectories, simulation_s=self.sim_s, workers=executor.cpus,
                                  resumed=self.resumed, t_start=self.t_start, reporter=reporter,
                                  simulate_with=lambda cands: list(executor.submit_chunk(scene, cands).result()[0]))

    def drop(self, executor: Executor) -> None:
        """Forget the object's preparation and trials (it finished or failed)."""
        if self.prep is not None:
            executor.release(self.scene)
        self.prep, self.trajectories = None, []


OnUnit = Callable[[ObjectRun, list[Trajectory], list[CandidateResult]], None]


@dataclass(frozen=True)
class _Hooks:
    """What :func:`drive` tells its caller (and ``check``, which may stop it); see there."""

    on_unit: OnUnit | None
    on_done: Callable[[ObjectRun], None] | None
    on_failed: Callable[[ObjectRun, str], None] | None
    on_round: Callable[[], None] | None
    check: Callable[[], None] | None


class _Driver:
    """:func:`drive`'s loop and its state: the futures in flight (with their object, and their unit,
    None for a preparation), the units queued for simulation, the objects still to prepare and the
    objects prepared and not yet finished or failed."""

    def __init__(self, executor: Executor, hooks: _Hooks, *, cache_dir: Path | None, keep_going: bool) -> None:
        self.executor, self.hooks = executor, hooks
        self.cache_dir, self.keep_going = cache_dir, keep_going
        self.inflight: dict[Future[Any], tuple[ObjectRun, Unit | None]] = {}
        self.units: deque[tuple[ObjectRun, Unit]] = deque()
        self.to_prepare: deque[ObjectRun] = deque()
        self.waiting: set[int] = set()  # objects prepared and not yet finished or failed
        # preparations that died with their pool beside others: it is not known which one killed it,
        # so each is tried again alone (nothing else prepares meanwhile), where a death is its own
        self.retry: deque[ObjectRun] = deque()
        self.suspects: set[int] = set()  # in ``retry`` or being tried alone
        self.order: dict[int, int] = {}

    def run(self, runs: Sequence[ObjectRun]) -> None:
        """Every unit of ``runs``, round by round of finished futures."""
        self.to_prepare = deque(r for r in runs if r.prep is None)
        self.order = {id(r): i for i, r in enumerate(runs)}
        self._check()
        for run in runs:
            if run.prep is not None:  # started by the caller
                self._start(run)
        while self.to_prepare or self.retry or self.units or self.inflight:
            self._submit_units()
            self._submit_prepares()
            if not self.inflight:
                continue
            finished, _ = wait(list(self.inflight), return_when=FIRST_COMPLETED)
            for fut in finished:
                if fut not in self.inflight:
                    continue  # a preparation submitted again after its pool crashed
                run, unit = self.inflight.pop(fut)
                self._collect(fut, run, unit)
            if self.hooks.on_round is not None:
                self.hooks.on_round()

    def _check(self) -> None:
        if self.hooks.check is not None:
            self.hooks.check()

    def _done(self, run: ObjectRun) -> None:
        self.waiting.discard(id(run))
        if self.hooks.on_done is not None:
            self.hooks.on_done(run)

    def _fail(self, run: ObjectRun, message: str) -> None:
        run.failed = True
        self.suspects.discard(id(run))
        self.waiting.discard(id(run))
        run.drop(self.executor)
        if self.hooks.on_failed is not None:
            self.hooks.on_failed(run, message)

    def _start(self, run: ObjectRun, prep: Prepared | None = None) -> None:
        """Its units into the queue (``prep``: start the object first)."""
        if prep is not None:
            run.start(prep)
        self.waiting.add(id(run))
        self.units.extend((run, u) for u in run.planned)
        run.planned = []
        if run.outstanding == 0:
            self._done(run)

    def _slots(self, *, prepares: bool) -> int:
        """Slots of the executor in use by preparations (or by simulation units)."""
        return sum(1 for _, u in self.inflight.values() if (u is None) == prepares)

    def _submit_units(self) -> None:
        """Queued units onto the free chunk slots (those of a failed object are dropped)."""
        while self.units and self._slots(prepares=False) < self.executor.chunk_slots:
            run, unit = self.units.popleft()
            if not run.failed:
                self.inflight[self.executor.submit_chunk(run.scene, unit.candidates)] = (run, unit)

    def _submit_prepares(self) -> None:
        """Objects to prepare onto the free preparation slots, while few prepared objects wait."""
        ex = self.executor
        if self.suspects:  # one at a time, nothing beside it
            if self.retry and self._slots(prepares=True) == 0:
                self._submit_prepare(self.retry.popleft())
            return
        while (self.to_prepare and self._slots(prepares=True) < ex.prepare_slots
               and len(self.waiting) <= ex.prepare_slots + 1):
            run = self.to_prepare.popleft()
            try:
                run.claim()
            except PbssError as e:
                if not self.keep_going:
                    raise
                self._fail(run, str(e))
                continue
            self._submit_prepare(run)

    def _submit_prepare(self, run: ObjectRun) -> None:
        run.attempts += 1
        run.t_start = time.perf_counter()
        mesh = None
        if self.executor.ships_files:
            try:
                mesh = (Path(run.cfg.object).name, Path(run.cfg.object).read_bytes())
            except OSError as e:
                self._fail(run, f"cannot read object '{run.cfg.object}' ({e.strerror}): check the path")
                return
        # a cluster's workers keep their own cache ($PBSS_CACHE or ~/.cache/pbss there)
        cache = None if self.executor.own_cache or self.cache_dir is None else str(self.cache_dir)
        self.inflight[self.executor.submit_prepare(prepare_unit, run.cfg, cache, mesh)] = (run, None)

    def _collect(self, fut: Future[Any], run: ObjectRun, unit: Unit | None) -> None:
        """One finished future of ``run``: its preparation (``unit`` None) or one of its units."""
        error = fut.exception()
        if unit is None:
            self.suspects.discard(id(run))
        if error is not None and unit is None and self.executor.crashed(error):
            self._pool_died(run, error)
        elif error is not None:
            self._error(run, unit, error)
        elif run.failed:
            pass  # a unit of an object that failed in the meantime: dropped
        elif unit is None:
            self._prepared(run, fut.result())
        else:
            trajs, seconds = fut.result()
            self._simulated(run, unit, trajs, seconds)

    def _pool_died(self, run: ObjectRun, error: BaseException) -> None:
        """``run``'s preparation died with its worker pool, and with it every other preparation in
        flight: a new pool, always. Alone in the pool, the death was ``run``'s own: one more try,
        then its error. Beside others, nobody is charged: each is tried again alone."""
        self.executor.recover()
        others = []
        for fut, (other, unit) in list(self.inflight.items()):
            if unit is None:
                self.inflight.pop(fut)
                others.append(other)
        if others:
            for r in sorted([run, *others], key=lambda r: self.order.get(id(r), 0)):
                r.attempts -= 1  # this try does not count
                self.retry.append(r)
                self.suspects.add(id(r))
        elif run.attempts < 2:
            self.retry.append(run)
            self.suspects.add(id(run))
        else:
            self._error(run, None, error)

    def _error(self, run: ObjectRun, unit: Unit | None, error: BaseException) -> None:
        """A preparation or unit that raised: the run fails (keep_going), else the error is raised."""
        cause = unwrap(error)
        if not self.keep_going or not isinstance(cause, Exception):
            raise cause
        if not run.failed:
            msg = describe(error)
            self._fail(run, msg if unit is None else f"simulation failed: {msg}")

    def _prepared(self, run: ObjectRun, prep: Prepared) -> None:
        try:
            self._start(run, prep)
        except PbssError as e:
            if not self.keep_going:
                raise
            self._fail(run, str(e))

    def _simulated(self, run: ObjectRun, unit: Unit, trajs: list[Trajectory], seconds: float) -> None:
        """A finished unit: saved, and every unit now next in candidate order handed on."""
        for ready, results in run.add(unit, trajs, seconds):
            if self.hooks.on_unit is not None:
                self.hooks.on_unit(run, ready, results)
            self._check()
        if run.outstanding == 0:
            self._done(run)


def drive(  # noqa: PLR0913 - a public signature (batch, run, tests); every option is keyword-only
    runs: Sequence[ObjectRun],
    executor: Executor,
    *,
    cache_dir: Path | None = None,
    keep_going: bool = False,
    on_unit: OnUnit | None = None,
    on_done: Callable[[ObjectRun], None] | None = None,
    on_failed: Callable[[ObjectRun, str], None] | None = None,
    on_round: Callable[[], None] | None = None,
    check: Callable[[], None] | None = None,
) -> None:
    """Every unit of ``runs`` through ``executor``.

    Objects the caller started (:meth:`ObjectRun.start`) go straight to simulation; objects not yet prepared are prepared on its preparation slots (CoACD overlaps simulation; at
    most ``prepare_slots + 1`` prepared objects wait for simulation, so memory stays bounded and
    objects finish in order), their units simulated on its chunk slots. ``on_unit`` gets every
    unit in candidate order, after it is saved; ``on_done`` an object whose last unit is in;
    ``on_round`` is called after every round of results; ``check`` (which may raise, e.g.
    :class:`Cancelled`) after every unit and before the first. keep_going: an object that fails
    is marked failed (``on_failed`` with the reason) and the others go on; otherwise its error
    is raised.
    """
    hooks = _Hooks(on_unit=on_unit, on_done=on_done, on_failed=on_failed, on_round=on_round, check=check)
    _Driver(executor, hooks, cache_dir=cache_dir, keep_going=keep_going).run(runs)


def candidates_digest(candidates: Sequence[Candidate]) -> str:
    doc = json.dumps([c.to_json() for c in candidates], sort_keys=True)
    return hashlib.sha256(doc.encode()).hexdigest()[:16]


def counts_text(counts: dict[str, int]) -> str:
    order = ("good", "discovered", "bad", "fall", "unstable")
    return " ".join(f"{k} {counts[k]}" for k in order if k in counts and (counts[k] or k in ("good", "bad")))


def run_pipeline(  # noqa: PLR0913 - a public signature; every option is keyword-only
    cfg: RunConfig,
    *,
    out: Path | None = None,
    cache_dir: Path | None = None,
    observer: RunObserver | None = None,
    force: bool = False,
    reporter: Reporter | None = None,
    inputs: tuple[Gripper, ObjectMesh] | None = None,
    cancel: threading.Event | None = None,
    executor: Executor | None = None,
) -> RunSummary:
    """The whole job. Returns counts and timings; everything else is in the run folder.

    A folder that already holds the finished run of ``cfg`` (same config, same object and gripper
    files) is left as it is: the summary read back from it has ``finished_before``. A finished
    run of anything else there is an InputError unless ``force``.
    reporter: told what each stage is doing (:mod:`pbss_engine.progress`); the simulation's task
    (unit "trials") is updated after every unit with the outcome counts so far.
    inputs: the gripper and object of ``cfg`` when the caller loaded them already (load_inputs).
    cancel: when set (from any thread), stops the run after the simulation unit in progress
    with :class:`Cancelled`; the finished units are saved first, so the same run resumes.
    executor: where the trials run (default: ``cfg.backend`` on ``cfg.workers``, closed at the end).
    """
    return run_stages(cfg, out=out, cache_dir=cache_dir, observer=observer, force=force, reporter=reporter,
                      inputs=inputs, cancel=cancel, executor=executor)[0]


def run_stages(  # noqa: PLR0913 - a public signature; every option is keyword-only
    cfg: RunConfig,
    *,
    out: Path | None = None,
    cache_dir: Path | None = None,
    observer: RunObserver | None = None,
    force: bool = False,
    candidates: Sequence[Candidate] | None = None,
    source: dict[str, Any] | None = None,
    inputs: tuple[Gripper, ObjectMesh] | None = None,
    reporter: Reporter | None = None,
    cancel: threading.Event | None = None,
    executor: Executor | None = None,
) -> tuple[RunSummary, list[CandidateResult]]:
    """:func:`run_pipeline`, also returning every candidate's result (in candidate order).

    ``candidates``: validate these instead of sampling (``pbss validate``); their digest joins the
    run's, and ``source`` (where they came from) goes into run.json. ``inputs``: the gripper and
    object already loaded from ``cfg``. ``cancel``, ``executor``: as for :func:`run_pipeline`.
    """
    t_start = time.perf_counter()
    out = Path(out or cfg.out or default_out(cfg))
    inputs = inputs or load_inputs(cfg)  # bad input fails here, before --force touches anything
    salt = "" if candidates is None else candidates_digest(candidates)
    if not force:
        done_before = finished_run(out, cfg, inputs, salt=salt)
        if done_before is not None:
            done = load_run(out)
            return done_before, score_candidates(done.candidates, done.trajectories, cfg.metric)
    # so does an object with nothing to grasp, before --force touches anything
    sampled = None if candidates is not None else sampled_candidates(cfg, inputs[1], inputs[0], reporter=reporter)
    run = ObjectRun(out.name, cfg, out, force=force, salt=salt, source=source, score=True)
    run.t_start = t_start
    run.claim()
    prep, scene = prepare_run(cfg, cache_dir, inputs, given=candidates, reporter=reporter, sampled=sampled)
    own = executor is None
    executor = executor or executor_for(cfg)
    clean = False
    try:
        run.start(prep)
        if observer is not None:
            observer.on_start(scene, list(prep.candidates), cfg)
        total = run.total

        def check() -> None:
            if cancel is not None and cancel.is_set():
                raise Cancelled(f"run cancelled after {len(run.trajectories)} of {total} trials; the finished ones "
                                f"are kept in '{out}': start the same run again to resume")

        t_sim = time.perf_counter()
        with task(reporter, f"simulating trials on {executor.describe()}", total=total, unit="trials") as sim:
            sim.update(len(run.trajectories), info=counts_text(run.counts), counts=dict(run.counts))

            def on_unit(_: ObjectRun, trajs: list[Trajectory], results: list[CandidateResult]) -> None:
                if observer is not None:
                    for r in results:
                        observer.on_trial(run.by_id[r.candidate_id],
                                          [t for t in trajs if t.candidate_id == r.candidate_id], r)
                sim.update(len(run.trajectories), info=counts_text(run.counts), counts=dict(run.counts))

            drive([run], executor, on_unit=on_unit, check=check)
        run.sim_s = time.perf_counter() - t_sim
        summary, results = run.finish(executor, reporter=reporter)
        clean = True
    finally:
        if own:
            executor.close(wait=clean)
    if observer is not None:
        observer.on_end(summary)
    return summary, results
