"""One orchestration path: a run is a batch of one, every executor gives the same run, executors own
their trial runners (no module-level state), a dead worker fails its unit only, and the old flags
of where trials run still work with a note."""

from __future__ import annotations

import ast
import json
import multiprocessing
import os
import signal
import time
from collections.abc import Callable
from concurrent.futures import Future
from pathlib import Path
from typing import Any, TypeVar

import pytest
import trimesh

from pbss_engine.cli import _plugins, build_parser
from pbss_engine.cli.args import deprecated_where, run_config
from pbss_engine.config import load_config
from pbss_engine.io.trajectories import load_trajectories
from pbss_engine.orchestration import batch
from pbss_engine.orchestration.executors import (
    ProcessExecutor,
    SimScene,
    ThreadExecutor,
    WorkerDied,
    make_executor,
)
from pbss_engine.orchestration.run_folder import load_run
from pbss_engine.orchestration.stages import ObjectRun, drive, run_pipeline, unit_size

ROOT = Path(__file__).resolve().parents[1]
T = TypeVar("T")
SMALL = {"gripper": "franka_hand", "max_candidates": 12, "sampler.num_samples": 50, "trial.batch_size": 8,
         "chunk_size": 3}


@pytest.fixture(scope="module")
def box(tmp_path_factory: pytest.TempPathFactory) -> Path:
    p = tmp_path_factory.mktemp("obj") / "box.obj"
    trimesh.creation.box((0.04, 0.03, 0.05)).export(p)
    return p


@pytest.fixture(scope="module")
def threads_run(box: Path, cache_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("runs") / "box"
    run_pipeline(load_config(None, {**SMALL, "object": str(box), "workers": 2}), out=out, cache_dir=cache_dir)
    return out


def _same_run(a: Path, b: Path) -> None:
    for name in ("grasps.xml", "grasps.npz", "grasps.h5", "results.json", "candidates.json", "confirmations.json"):
        assert (a / name).read_bytes() == (b / name).read_bytes(), name
    ta, tb = load_trajectories(a / "trajectories.npz"), load_trajectories(b / "trajectories.npz")
    assert [(t.candidate_id, t.gravity_id, t.poses.tobytes()) for t in ta] == \
           [(t.candidate_id, t.gravity_id, t.poses.tobytes()) for t in tb]


def test_a_run_is_a_batch_of_one(threads_run: Path, box: Path, cache_dir: Path, tmp_path: Path) -> None:
    """``pbss batch`` on one object writes the folder ``pbss run`` writes, byte for byte."""
    items = batch.collect_objects([box])
    summary = batch.run_batch(load_config(None, SMALL), items, out=tmp_path / "ds",
                              executor=make_executor("threads", workers=2), cache_dir=cache_dir)
    assert [o.name for o in summary.objects] == ["box"] and not summary.failures
    _same_run(threads_run, tmp_path / "ds" / "box")
    assert json.loads((tmp_path / "ds" / "dataset.json").read_text())["executor"] == "local"  # as datasets record it


def test_processes_run_equals_threads_and_its_units_are_parts(threads_run: Path, box: Path, cache_dir: Path,
                                                               tmp_path: Path) -> None:
    cfg = load_config(None, {**SMALL, "object": str(box), "backend": "processes", "workers": 2})
    assert unit_size(cfg) == 3  # chunk_size, under a simulation batch of 8 trials
    run_pipeline(cfg, out=tmp_path / "proc", cache_dir=cache_dir)
    _same_run(threads_run, tmp_path / "proc")
    assert load_run(tmp_path / "proc").run.machine.workers == 2


def test_a_single_run_on_ray_equals_threads(threads_run: Path, box: Path, cache_dir: Path, tmp_path: Path) -> None:
    pytest.importorskip("ray")
    cfg = load_config(None, {**SMALL, "object": str(box), "backend": "ray", "workers": 2})
    run_pipeline(cfg, out=tmp_path / "ray", cache_dir=cache_dir)
    _same_run(threads_run, tmp_path / "ray")


def test_no_module_holds_runners_or_pools() -> None:
    """Runner caches, runners and worker pools belong to an executor instance, never to a module."""
    owned = {"RunnerCache", "TrialRunner", "ProcessPoolExecutor", "ThreadPoolExecutor", "_WorkerPool"}
    found = []
    for path in sorted((ROOT / "pbss_engine").rglob("*.py")):
        for node in ast.parse(path.read_text()).body:
            if isinstance(node, ast.Assign | ast.AnnAssign) and isinstance(node.value, ast.Call):
                f = node.value.func
                name = f.id if isinstance(f, ast.Name) else f.attr if isinstance(f, ast.Attribute) else ""
                if name in owned:
                    found.append(f"{path.relative_to(ROOT)}:{node.lineno} {name}()")
    assert not found, "module-level state: " + ", ".join(found)


def test_a_dead_worker_fails_its_unit_and_the_next_unit_runs(threads_run: Path) -> None:
    run = load_run(threads_run)
    scene = SimScene(str(run.scene_xml), run.config.trial)
    ex = ProcessExecutor(workers=1)
    try:
        first = ex.submit_chunk(scene, run.candidates[:1]).result(timeout=300)[0]
        assert len(first) == 1
        (worker,) = [p for p in multiprocessing.active_children() if p.name == "pbss-worker-0"]
        slow = ex.submit_chunk(scene, run.candidates * 20)
        time.sleep(1.0)
        assert worker.pid is not None
        os.kill(worker.pid, signal.SIGKILL)
        with pytest.raises(WorkerDied, match="ended"):
            slow.result(timeout=300)
        again = ex.submit_chunk(scene, run.candidates[:1]).result(timeout=300)[0]
        assert again[0].poses.tobytes() == first[0].poses.tobytes()
    finally:
        ex.close()


@pytest.mark.parametrize(("argv", "backend", "mode", "note"), [
    (["--executor", "processes"], "processes", "hmt", None),
    (["--backend", "processes"], "processes", "hmt", "--backend is deprecated: use --executor processes"),
    (["--mode", "hst"], "threads", "hst", "--mode hst is deprecated: use --workers 1"),
    ([], "threads", "hmt", None),
])
def test_old_flags_of_where_trials_run_still_work(argv: list[str], backend: str, mode: str, note: str | None,
                                                   box: Path) -> None:
    args = build_parser(_plugins()).parse_args(["run", str(box), *argv])
    notes = deprecated_where(args)
    cfg = run_config(args)
    assert (cfg.backend, cfg.mode) == (backend, mode)
    assert notes == ([note] if note else [])


def test_batch_executor_local_is_threads(box: Path) -> None:
    args = build_parser(_plugins()).parse_args(["batch", str(box), "--out", "x", "--executor", "local"])
    assert deprecated_where(args) == ["--executor local is deprecated: use --executor threads (the same)"]
    assert args.executor == "threads"
    assert run_config(args).backend == "threads"  # a batch's own flag: the objects' configs keep their default


def _dies_preparing(marker: str, dies: tuple[str, ...], fn: Any, cfg: Any, *args: Any) -> Any:
    """``fn`` in a preparation worker, which dies (as a CoACD crash or an OOM kill would) the first
    time it prepares an object named in ``dies``, and every time for one named ``always``; the
    other objects start only once those have died (so they die with them, in flight)."""
    name = Path(cfg.object).stem
    flag = Path(marker) / name
    if name == "always" or (name in dies and not flag.exists()):
        flag.touch()
        os._exit(1)
    t_end = time.monotonic() + 120
    while not all((Path(marker) / d).exists() for d in dies) and time.monotonic() < t_end:
        time.sleep(0.05)
    return fn(cfg, *args)


class _DyingPreparations(ThreadExecutor):
    """Threads, whose spawned preparation workers die on the objects named."""

    def __init__(self, marker: Path, dies: tuple[str, ...], *, slots: int) -> None:
        super().__init__(workers=2, prepare_workers=slots)
        self._marker, self._dies = str(marker), dies

    def submit_prepare(self, fn: Callable[..., T], *args: Any) -> Future[T]:
        return super().submit_prepare(_dies_preparing, self._marker, self._dies, fn, *args)


def _drive_dying(objects: list[Path], dies: tuple[str, ...], cache_dir: Path, tmp_path: Path, *, slots: int,
                 ) -> tuple[list[ObjectRun], list[tuple[str, str]]]:
    marker = tmp_path / "died"
    marker.mkdir()
    runs = [ObjectRun(p.stem, load_config(None, {**SMALL, "object": str(p), "workers": 2}), tmp_path / "ds" / p.stem)
            for p in objects]
    events: list[tuple[str, str]] = []
    ex = _DyingPreparations(marker, dies, slots=slots)

    def on_done(run: ObjectRun) -> None:
        run.finish(ex)
        run.drop(ex)
        events.append((run.name, "done"))

    try:
        drive(runs, ex, cache_dir=cache_dir, keep_going=True, on_done=on_done,
              on_failed=lambda run, message: events.append((run.name, message)))
    finally:
        ex.close()
    return runs, events


def test_preparations_killed_with_their_pool_are_prepared_again(threads_run: Path, box: Path, cache_dir: Path,
                                                                 tmp_path: Path) -> None:
    """A preparation worker that dies takes the pool and every preparation in flight with it: a new
    pool prepares them all again, each alone (which one killed it is not known, so no try counts),
    and the runs are those of an undisturbed run, byte for byte."""
    other = tmp_path / "obj" / "tall.obj"
    other.parent.mkdir()
    trimesh.creation.box((0.03, 0.03, 0.06)).export(other)
    runs, events = _drive_dying([box, other], ("box",), cache_dir, tmp_path, slots=2)
    assert sorted(events) == [("box", "done"), ("tall", "done")]
    # tall is never charged; box is when its death came alone (tall already prepared by then)
    assert not any(r.failed for r in runs) and runs[0].attempts in (1, 2) and runs[1].attempts == 1
    _same_run(threads_run, tmp_path / "ds" / "box")


def test_a_preparation_that_kills_its_pool_twice_fails_its_object(cache_dir: Path, tmp_path: Path) -> None:
    """It is prepared once more on a new pool, then fails with the pool's error."""
    always = tmp_path / "obj" / "always.obj"
    always.parent.mkdir()
    trimesh.creation.box((0.03, 0.03, 0.06)).export(always)
    runs, events = _drive_dying([always], (), cache_dir, tmp_path, slots=1)
    assert events == [("always", "BrokenProcessPool: A process in the process pool was terminated abruptly "
                                 "while the future was running or pending.")]
    assert [(r.failed, r.attempts) for r in runs] == [(True, 2)]


def test_the_object_after_one_that_kills_its_pool_twice_is_prepared(box: Path, cache_dir: Path,
                                                                     tmp_path: Path) -> None:
    """The pool that the failed object's last try killed is replaced too: the next object prepares."""
    always = tmp_path / "obj" / "always.obj"
    always.parent.mkdir()
    trimesh.creation.box((0.03, 0.03, 0.06)).export(always)
    _, events = _drive_dying([always, box], (), cache_dir, tmp_path, slots=1)
    assert [e[0] for e in events] == ["always", "box"] and events[1][1] == "done"


def test_an_object_prepared_beside_one_that_always_kills_the_pool_is_not_blamed(box: Path, cache_dir: Path,
                                                                                 tmp_path: Path) -> None:
    """Both die with the pool; tried again alone, the killer dies on its own twice and fails, and
    the other, never charged for those deaths, is prepared."""
    always = tmp_path / "obj" / "always.obj"
    always.parent.mkdir()
    trimesh.creation.box((0.03, 0.03, 0.06)).export(always)
    runs, events = _drive_dying([always, box], ("always",), cache_dir, tmp_path, slots=2)
    assert sorted(e[0] for e in events) == ["always", "box"]
    assert dict(events)["box"] == "done" and dict(events)["always"].startswith("BrokenProcessPool")
    assert [(r.failed, r.attempts) for r in runs] == [(True, 2), (False, 1)]
