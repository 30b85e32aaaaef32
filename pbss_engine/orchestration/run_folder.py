"""The stages of ``pbss run`` (mesh → candidates → scene → trials → scores → dataset) and the run
folder, with timings and resume; :mod:`pbss_engine.orchestration` runs them, for one object or many.

A run folder holds ``run.json`` (config in force, versions, timings, counts), ``candidates.json``,
``trajectories.npz`` (every trial), ``results.json`` (every candidate's scores and outcome),
``grasps.xml`` and ``grasps.npz``. While a run is going, finished batches are kept under
``parts/``; a run interrupted and started again with the same config and ``--out`` resumes
from them, and a finished one started again is left as it is (:func:`finished_run`).
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
import shutil
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from pbss_engine import __version__
from pbss_engine.config import RunConfig, save_config
from pbss_engine.errors import InputError, MeshError
from pbss_engine.fileio import atomic_write_bytes
from pbss_engine.gripper.registry import Gripper, load_gripper
from pbss_engine.io.candidates import load_candidates, save_candidates
from pbss_engine.io.confirmations import load_confirmations, save_confirmations
from pbss_engine.io.grasps import (
    Grasp,
    GraspKind,
    GraspSet,
    write_grasps_h5,
    write_grasps_npz,
    write_grasps_xml,
)
from pbss_engine.io.results import (
    CONFIRM_SUFFIX,
    CandidateResult,
    Confirmation,
    confirmation_counts,
    count_outcomes,
    read_results,
    write_results,
)
from pbss_engine.io.run_record import (
    GripperRecord,
    MachineRecord,
    ObjectRecord,
    RunRecord,
    SceneRecord,
    read_run_record,
    validation_seconds,
    write_run_record,
)
from pbss_engine.io.trajectories import load_trajectories, save_trajectories
from pbss_engine.mesh.decompose import decomposition_fields
from pbss_engine.mesh.load import ObjectMesh, check_fits_gripper, load_mesh
from pbss_engine.mesh.mass import MASS_METHODS, mass_refusal, mass_trust
from pbss_engine.metric import MetricConfig, Outcome, explain, score_poses, worst
from pbss_engine.metric.protocol import MetricColumn, MetricSet, TrialMetrics
from pbss_engine.metric.registry import resolve_metrics
from pbss_engine.orchestration.executors import simulate
from pbss_engine.progress import Reporter, task
from pbss_engine.sampling import Candidate, sample_candidates
from pbss_engine.sampling.prefilter import object_physics, reason_kind, split
from pbss_engine.transforms import Pose
from pbss_engine.trials.runner import Trajectory
from pbss_engine.trials.scene import PhysicsConfig, Scene, prepare_scene


class RunObserver(Protocol):
    """What a logger sees of a run. The engine does no logging work without one."""

    def on_start(self, scene: Scene, candidates: Sequence[Candidate], cfg: RunConfig) -> None: ...

    def on_trial(self, candidate: Candidate, trajectories: Sequence[Trajectory], result: CandidateResult) -> None: ...

    def on_end(self, summary: RunSummary) -> None: ...


class FanoutObserver:
    """Several run observers as one."""

    def __init__(self, observers: Sequence[RunObserver]) -> None:
        self.observers = list(observers)

    def on_start(self, scene: Scene, candidates: Sequence[Candidate], cfg: RunConfig) -> None:
        for o in self.observers:
            o.on_start(scene, candidates, cfg)

    def on_trial(self, candidate: Candidate, trajectories: Sequence[Trajectory], result: CandidateResult) -> None:
        for o in self.observers:
            o.on_trial(candidate, trajectories, result)

    def on_end(self, summary: RunSummary) -> None:
        for o in self.observers:
            o.on_end(summary)


def score_candidates(
    candidates: Sequence[Candidate], trajectories: Sequence[Trajectory], metric: MetricConfig,
    *, extra: MetricSet | None = None,
) -> list[CandidateResult]:
    """Pure: re-label every candidate from its saved trajectories under ``metric``.

    An unstable trial stays unstable under any thresholds; a candidate without any recorded pose
    (unstable before the release) keeps its candidate pose as ``final_pose``. ``extra``: the
    extra metrics to compute for every trial (:func:`extra_metrics`; they never change a label).
    """
    by_id: dict[str, list[Trajectory]] = {}
    for t in trajectories:
        by_id.setdefault(t.candidate_id, []).append(t)
    out = []
    for c in candidates:
        trajs = sorted(by_id.get(c.id, []), key=lambda t: t.gravity_id)
        if not trajs:
            continue
        scores = tuple(score_poses(t.poses, t.fell, metric, unstable=bool(t.unstable)) for t in trajs)
        w = worst(list(scores))
        last = trajs[w].poses
        out.append(
            CandidateResult(
                candidate_id=c.id,
                mode=c.mode,
                width=c.width,
                object_in_gripper=c.object_in_gripper,
                scores=scores,
                worst=w,
                final_pose=Pose.from_array7(last[-1]) if len(last) else c.object_in_gripper,
                unstable=tuple(t.unstable for t in trajs),
                explanations=tuple(explain(t.poses, t.contacts, s.outcome) for t, s in zip(trajs, scores, strict=True)),
                metrics=() if extra is None else tuple(extra.compute(t) for t in trajs),
            )
        )
    return out


# -- confirmation of discovered grasps -----------------------------------------------------------
#
# A discovered grasp is the pose the object settled into after it moved; it is never trusted as it
# stands. Its settled pose becomes a new candidate, id ``<candidate id>d`` (the id its grasp has in
# the dataset), tried again under the same protocol from a fresh approach (fingers open, object
# pinned at the settled pose). It is written as a grasp only when that confirmation trial is good.
# Confirmations live apart from the sampled candidates (``confirmations.json`` and
# ``confirmations.npz`` in a run folder), so everything that reads candidates.json is unchanged.


def confirmation_candidates(results: Sequence[CandidateResult], candidates: Sequence[Candidate]) -> list[Candidate]:
    """The confirmation candidate of every discovered result: its settled pose, the same mode."""
    points = {c.id: c.sample_point for c in candidates}
    return [
        Candidate(r.candidate_id + CONFIRM_SUFFIX, r.mode, r.width, r.final_pose, r.final_pose.inverse(),
                  points.get(r.candidate_id, (float("nan"),) * 3))
        for r in results
        if r.outcome is Outcome.DISCOVERED
    ]


def _same_pose(a: Pose, b: Pose) -> bool:
    return bool(np.allclose(a.pos, b.pos, rtol=0.0, atol=1e-9) and np.allclose(a.quat, b.quat, rtol=0.0, atol=1e-9))


def confirm(
    results: Sequence[CandidateResult],
    candidates: Sequence[Candidate],
    confirmations: Sequence[Candidate],
    trajectories: Sequence[Trajectory],
    metric: MetricConfig,
    *,
    extra: MetricSet | None = None,
) -> dict[str, Confirmation]:
    """Pure: per discovered candidate id, its confirmation scored under ``metric``.

    confirmations / trajectories: the confirmation candidates simulated so far and their trials; one
    that does not start at the pose a result discovered now (another worst gravity direction under
    new thresholds) does not count, and the confirmation is "not simulated".
    """
    simulated = {c.id: c for c in confirmations}
    wanted = confirmation_candidates(results, candidates)
    have = [c for c in wanted if c.id in simulated and _same_pose(simulated[c.id].object_in_gripper, c.object_in_gripper)]
    scored = {r.candidate_id: r for r in score_candidates(have, trajectories, metric, extra=extra)}
    return {c.id[: -len(CONFIRM_SUFFIX)]: Confirmation(c.id[: -len(CONFIRM_SUFFIX)], scored.get(c.id)) for c in wanted}


def missing_confirmations(results: Sequence[CandidateResult], candidates: Sequence[Candidate],
                          confirmed: dict[str, Confirmation]) -> list[Candidate]:
    """The confirmation candidates of ``results`` whose trials were not simulated."""
    return [c for c in confirmation_candidates(results, candidates)
            if confirmed[c.id[: -len(CONFIRM_SUFFIX)]].result is None]


def grasp_set(results: Sequence[CandidateResult], *, obj: str, scale: float, gripper: str,
              confirmed: dict[str, Confirmation] | None = None) -> GraspSet:
    """The dataset: good grasps, and discovered ones whose confirmation is good (score: the
    confirmation's). Without ``confirmed`` no discovered grasp is written."""
    grasps = []
    for r in results:
        if r.outcome is Outcome.GOOD:
            grasps.append(Grasp(r.candidate_id, GraspKind.GOOD, r.mode, r.score, r.width, r.object_in_gripper))
        elif r.outcome is Outcome.DISCOVERED and confirmed and confirmed[r.candidate_id].confirmed:
            conf = confirmed[r.candidate_id].result
            assert conf is not None
            grasps.append(Grasp(r.candidate_id + CONFIRM_SUFFIX, GraspKind.DISCOVERED, r.mode, conf.score, r.width, r.final_pose))
    return GraspSet(object=obj, scale=scale, gripper=gripper, generator=f"pbss {__version__}", grasps=grasps)


@dataclass
class RunSummary:
    out: Path
    counts: dict[str, int]
    timings: dict[str, float]
    trials: int
    candidates: int
    grasps: int
    resumed_candidates: int = 0
    scene: dict[str, Any] = field(default_factory=dict)
    finished_before: bool = False  # the folder already held this run: nothing was done
    confirmation: dict[str, Any] = field(default_factory=dict)  # discovered, confirmed, unconfirmed (by reason)


def finished_run(out: Path, cfg: RunConfig, inputs: tuple[Gripper, ObjectMesh], *,
                 salt: str = "") -> RunSummary | None:
    """The finished run of ``cfg`` (same config digest, same object and gripper files) in ``out``,
    or None when ``out`` holds no finished run; InputError, naming ``--force``, when it holds a
    finished run of another config or of changed files. ``salt``: as :class:`RunFolder`'s."""
    try:
        run = read_run_record(out)
    except InputError:
        return None
    gripper, obj = inputs
    why = ""
    if run.config_digest != config_digest(cfg, salt=salt):
        why = "another config" if not salt else "another config or other grasps"
    elif run.object.digest != obj.digest:
        why = f"another version of {Path(obj.path).name} (the file changed)"
    elif run.gripper.digest != gripper.digest:
        why = f"another version of the gripper {gripper.name}"
    if why:
        raise InputError(f"'{out}' holds a finished run of {why}: pass --force to overwrite it or choose another --out")
    return RunSummary(Path(out), dict(run.counts), dict(run.timings_s), run.trials, run.candidates, run.grasps,
                      run.resumed_candidates, run.scene_json(), finished_before=True,
                      confirmation=dict(run.confirmation))


def config_digest(cfg: RunConfig, *, salt: str = "") -> str:
    """What decides a run's results, hashed; ``salt`` (a digest of given candidates) joins it."""
    d = cfg.to_json()
    for k in ("out", "workers", "mode", "backend", "chunk_size"):  # do not change results
        d.pop(k, None)
    if d.get("physics_backend") == "mujoco":  # the default: digests from before the key existed hold
        d.pop("physics_backend")
    d.pop("metric", None)  # scoring is re-done from trajectories
    # options at their defaults leave no trace, so digests from before they existed hold
    if not cfg.early_stop:
        d.pop("early_stop", None)
        d.get("trial", {}).pop("stop_when_decided", None)
    if not cfg.prefilter.enabled:
        d.pop("prefilter", None)
    if cfg.metric.extra:  # but extra metrics add to results.json; runs without any keep their digests
        d["metric_extra"] = list(cfg.metric.extra)
    d["decomposition"] = decomposition_fields(cfg.decomposition)  # CoACD: as before V-HACD's fields existed
    digest = hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()[:16]
    return hashlib.sha256(f"{digest}:{salt}".encode()).hexdigest()[:16] if salt else digest


def extra_metrics(cfg: RunConfig, metric: MetricConfig | None = None) -> MetricSet | None:
    """The extra metrics of ``metric.extra`` (default ``cfg.metric``'s) in the context of ``cfg``'s
    trial and physics; None when there are none. An unknown name is a ConfigError listing the valid."""
    return resolve_metrics((metric or cfg.metric).extra, trial=cfg.trial, physics=cfg.physics)


def default_out(cfg: RunConfig) -> Path:
    stem = Path(cfg.object).stem or "object"
    return Path("recordings") / f"{stem}-{Path(cfg.gripper).stem.replace(':', '_')}"


def versions() -> dict[str, str]:
    from importlib.metadata import PackageNotFoundError, version

    import coacd  # noqa: F401
    import mujoco
    import trimesh

    def v(name: str) -> str:
        try:
            return version(name)
        except PackageNotFoundError:
            return "unknown"

    return {
        "pbss": __version__,
        "mujoco": mujoco.__version__,
        "coacd": v("coacd"),
        "trimesh": trimesh.__version__,
        "numpy": np.__version__,
        "python": platform.python_version(),
    }


def prepare_object(cfg: RunConfig, gripper: Gripper) -> ObjectMesh:
    if not cfg.object:
        raise InputError("no object given: pass an OBJ or STL path (or set 'object' in --config)")
    obj = load_mesh(cfg.object, scale=cfg.scale, bodies=cfg.bodies,
                    fit_opening=gripper.geometry.max_opening if cfg.fit_to_gripper else None)
    how, fraction = mass_trust(obj)
    if how == "open" and cfg.physics.mass is None and cfg.physics.density is None:
        raise MeshError(mass_refusal(obj, fraction))
    return obj


def run_candidates(cfg: RunConfig, obj: ObjectMesh, gripper: Gripper, *,
                   reporter: Reporter | None = None) -> list[Candidate]:
    """The candidates a run of ``cfg`` validates: sampled with the run's seed, then, with
    ``max_candidates``, a seeded random subset in sampling order."""
    sampler = replace(cfg.sampler, seed=cfg.seed)
    candidates = sample_candidates(obj.mesh, gripper.geometry, sampler, rng=np.random.default_rng(cfg.seed),
                                   reporter=reporter)
    if cfg.max_candidates and len(candidates) > cfg.max_candidates:
        pick = np.sort(np.random.default_rng(cfg.seed + 1).choice(len(candidates), cfg.max_candidates, replace=False))
        candidates = [candidates[i] for i in pick]
    return candidates


def mass_method(obj: ObjectMesh, physics: PhysicsConfig) -> dict[str, Any]:
    """run.json's record of how the object's mass properties were obtained (mesh.MASS_METHODS)."""
    how, fraction = mass_trust(obj)
    method = "shell" if how == "open" and physics.mass is not None else ("capped" if how == "open" else how)
    out: dict[str, Any] = {"mass_method": method, "mass_method_note": MASS_METHODS[method]}
    if how != "mesh":
        out["cap_fraction"] = fraction
    if physics.mass is not None:
        out["mass_given_kg"] = physics.mass
    return out


def load_inputs(cfg: RunConfig) -> tuple[Gripper, ObjectMesh]:
    """The gripper and the object of ``cfg``: bad input fails here, before anything is written."""
    gripper = load_gripper(cfg.gripper)
    return gripper, prepare_object(cfg, gripper)


@dataclass(frozen=True)
class Prepared:
    """Everything a run needs before simulating. Picklable, so a worker process or another machine
    can make it; ``scene_files`` carries the scene folder's bytes for runs that keep their own copy."""

    cfg: RunConfig
    candidates: tuple[Candidate, ...]
    obj: ObjectRecord  # run.json's "object" section
    gripper: GripperRecord  # run.json's "gripper" section
    scene_xml: str  # the cached scene MJCF, on the machine that prepared it
    scene: SceneRecord  # hulls, mass_kg, cached, decomposition_seconds, decomposition_cached
    scene_files: dict[str, bytes] = field(repr=False)
    timings: dict[str, float] = field(default_factory=dict)  # sampling, scene, decomposition, prefilter
    # sampled candidates the pre-filter set aside (cfg.prefilter), each with its reason: never simulated
    prefiltered: tuple[tuple[Candidate, str], ...] = ()


def prepare(cfg: RunConfig, *, cache_dir: Path | None = None,
            inputs: tuple[Gripper, ObjectMesh] | None = None,
            candidates: Sequence[Candidate] | None = None, reporter: Reporter | None = None) -> Prepared:
    """Sample the candidates (or take ``candidates`` as given) and build the scene (CoACD, cached)
    of one object."""
    return prepare_run(cfg, cache_dir, inputs, given=candidates, reporter=reporter)[0]


def sampled_candidates(cfg: RunConfig, obj: ObjectMesh, gripper: Gripper, *,
                       reporter: Reporter | None = None) -> tuple[list[Candidate], float]:
    """The run's candidates and the seconds sampling took; refuses an object the sampler finds no
    viable grasp on (the only size check: a mug wider than the opening still has a rim, a wall
    and a handle to grasp)."""
    t0 = time.perf_counter()
    candidates = run_candidates(cfg, obj, gripper, reporter=reporter)
    seconds = time.perf_counter() - t0
    if not candidates:
        opening = gripper.geometry.max_opening
        inner = "" if cfg.sampler.grasp_mode in ("both", "inner") else ", or --grasp-mode inner (grasps from inside)"
        ext = ", ".join(f"{e * 1000:.1f}" for e in obj.extents)
        name = Path(obj.path).name
        check_fits_gripper(obj, opening, gripper=gripper.name, more=inner,
                           why="the sampler found no viable grasp in any mode and ")
        raise InputError(
            f"the sampler found no viable grasp for '{name}' with {gripper.name} (object extents {ext} mm, opening "
            f"{opening * 1000:.1f} mm): raise --samples, check --scale, try --fit or another gripper{inner}"
        )
    return candidates, seconds


def prepare_run(cfg: RunConfig, cache_dir: Path | None, inputs: tuple[Gripper, ObjectMesh] | None,
                *, given: Sequence[Candidate] | None = None, reporter: Reporter | None = None,
                sampled: tuple[list[Candidate], float] | None = None) -> tuple[Prepared, Scene]:
    """:func:`prepare`, also returning the scene. ``given``: these candidates instead of sampling;
    ``sampled``: the sampler's answer already at hand (:func:`sampled_candidates`)."""
    gripper, obj = inputs or load_inputs(cfg)
    timings: dict[str, float] = {}
    if given is not None:
        t0 = time.perf_counter()
        candidates = list(given)
        timings["sampling"] = time.perf_counter() - t0
    else:
        candidates, timings["sampling"] = sampled or sampled_candidates(cfg, obj, gripper, reporter=reporter)
    t0 = time.perf_counter()
    scene = prepare_scene(obj, gripper, physics=cfg.physics, decomposition=cfg.decomposition, cache_dir=cache_dir,
                          reporter=reporter)
    timings["scene"] = time.perf_counter() - t0
    timings["decomposition"] = 0.0 if scene.decomposition_cached else scene.decomposition_seconds
    prefiltered: list[tuple[Candidate, str]] = []
    if cfg.prefilter.enabled and given is None:  # given candidates (pbss validate) are all simulated
        t0 = time.perf_counter()
        phys = object_physics(scene.model, friction=cfg.physics.object_friction, torsional=cfg.physics.torsional_friction,
                              force=gripper.force_n, gravity=cfg.trial.gravity, g=cfg.trial.gravity_magnitude)
        candidates, prefiltered = split(candidates, obj.mesh, gripper.geometry, phys, cfg.prefilter, seed=cfg.seed)
        timings["prefilter"] = time.perf_counter() - t0
    folder = Path(scene.xml_path).parent
    files = {p.name: p.read_bytes() for p in sorted(folder.iterdir())
             if p.is_file() and not p.name.startswith(".") and p.suffix != ".lock"}
    prep = Prepared(
        cfg=cfg,
        candidates=tuple(candidates),
        obj=ObjectRecord(path=obj.path, scale=obj.scale, scale_reason=obj.scale_reason, digest=obj.digest,
                         watertight=obj.watertight, extents_m=[float(x) for x in obj.extents],
                         **mass_method(obj, cfg.physics)),
        gripper=GripperRecord(name=gripper.name, source=gripper.source, digest=gripper.digest,
                              max_opening_m=gripper.geometry.max_opening, force_n=gripper.force_n),
        scene_xml=scene.xml_path,
        scene=SceneRecord(hulls=scene.hulls, mass_kg=scene.mass_kg, cached=scene.cached,
                          decomposition_seconds=scene.decomposition_seconds,
                          decomposition_cached=scene.decomposition_cached),
        scene_files=files,
        timings=timings,
        prefiltered=tuple(prefiltered),
    )
    return prep, scene


def finished_digest(out: Path) -> str | None:
    """The config digest of the finished run in ``out``, or None when it holds none."""
    try:
        return read_run_record(out).config_digest
    except InputError:
        return None


class RunFolder:
    """A run's output folder: resumable parts while it runs, the dataset once it ends.

    Every file is written atomically; ``run.json`` is written last, so a folder with it is a
    finished run and one without it resumes from its ``parts/``.
    """

    def __init__(self, out: Path, cfg: RunConfig, *, force: bool = False, salt: str = "",
                 source: dict[str, Any] | None = None) -> None:
        """``salt`` (a digest of given candidates) joins the config digest, so a folder never
        resumes with other candidates; ``source`` is recorded in run.json (where they came from)."""
        self.out = Path(out)
        self.cfg = cfg
        self.digest = config_digest(cfg, salt=salt)
        self.source = source
        self.extra = extra_metrics(cfg)  # an unknown metric fails here, before anything is simulated
        self._parts = _check_out(self.out, self.digest, force)

    def start(self, prep: Prepared) -> list[Trajectory]:
        """Write the candidates and the scene copy; return the trajectories finished earlier."""
        out = self.out
        (out / "parts").mkdir(parents=True, exist_ok=True)
        for stale in [*out.glob(".*.tmp"), *(out / "parts").glob(".*.tmp"), *(out / "scene").glob(".*.tmp")]:
            stale.unlink(missing_ok=True)  # a write cut short by a kill: its file was never replaced
        atomic_write_bytes(out / "parts" / "progress.json", json.dumps({"config_digest": self.digest}).encode())
        save_candidates(out / "candidates.json", list(prep.candidates), object_path=prep.obj.path,
                        gripper_name=prep.gripper.name, scale=prep.obj.scale)
        if prep.prefiltered:  # `pbss validate prefiltered.json` simulates them
            save_candidates(out / "prefiltered.json", [c for c, _ in prep.prefiltered], object_path=prep.obj.path,
                            gripper_name=prep.gripper.name, scale=prep.obj.scale)
        # the run carries its own copy of the scene, so it replays after the cache is cleared or moved
        for name, data in prep.scene_files.items():
            atomic_write_bytes(out / "scene" / name, data)
        done: list[Trajectory] = []
        for p in self._parts:
            done.extend(load_trajectories(p))
        return done

    def save_part(self, trajs: Sequence[Trajectory], name: str | None = None) -> None:
        if not trajs:
            return
        parts = self.out / "parts"
        name = name or f"part_{len(list(parts.glob('part_*.npz'))):05d}"
        save_trajectories(parts / f"{name}.npz", trajs)

    def finish(self, prep: Prepared, trajectories: list[Trajectory], *, simulation_s: float, workers: int,  # noqa: PLR0913 - called by stages, pbss_viz
               resumed: int, t_start: float, reporter: Reporter | None = None,
               simulate_with: Callable[[list[Candidate]], list[Trajectory]] | None = None,
               ) -> tuple[RunSummary, list[CandidateResult]]:
        """Confirm the discovered grasps, score every candidate, write the dataset and, last, ``run.json``.

        simulate_with: runs the confirmation trials (a batch hands them to its executor, so that only
        one place steps physics at a time); default: ``workers`` threads in the run's scene copy.
        """
        with task(reporter, f"writing the dataset to {self.out}"):
            return self._finish(prep, trajectories, simulation_s=simulation_s, workers=workers, resumed=resumed,
                                t_start=t_start, simulate_with=simulate_with)

    def _finish(self, prep: Prepared, trajectories: list[Trajectory], *, simulation_s: float, workers: int,
                resumed: int, t_start: float,
                simulate_with: Callable[[list[Candidate]], list[Trajectory]] | None = None,
                ) -> tuple[RunSummary, list[CandidateResult]]:
        out, cfg = self.out, self.cfg
        timings = dict(prep.timings)
        timings["simulation"] = simulation_s
        t0 = time.perf_counter()
        results = score_candidates(prep.candidates, trajectories, cfg.metric, extra=self.extra)
        timings["scoring"] = time.perf_counter() - t0

        # every discovered pose is tried again from a fresh approach before it may become a grasp
        t0 = time.perf_counter()
        conf_cands = confirmation_candidates(results, prep.candidates)
        if simulate_with is not None:
            conf_trajs = simulate_with(conf_cands) if conf_cands else []
        else:
            conf_trajs = simulate(out / "scene" / "scene.xml", conf_cands, cfg.trial, workers=workers)
        confirmed = confirm(results, prep.candidates, conf_cands, conf_trajs, cfg.metric, extra=self.extra)
        timings["confirmation"] = time.perf_counter() - t0

        t0 = time.perf_counter()
        order = {c.id: i for i, c in enumerate(prep.candidates)}
        trajectories = sorted(trajectories, key=lambda t: (order[t.candidate_id], t.gravity_id))
        save_trajectories(out / "trajectories.npz", trajectories)
        save_confirmations(out, conf_cands, conf_trajs, obj=prep.obj, gripper=prep.gripper.name)
        gs = grasp_set(results, obj=prep.obj.path, scale=prep.obj.scale, gripper=prep.gripper.name,
                       confirmed=confirmed)
        write_grasps_xml(out / "grasps.xml", gs)
        write_grasps_npz(out / "grasps.npz", gs, metrics=row_metrics(self.extra, gs.grasps, results, confirmed))
        rejected, reasons = rejected_attempts(results, confirmed)
        for c, why in prep.prefiltered:  # predicted failures, not simulated ones: their own kind, score 0
            rejected.append(Grasp(c.id, GraspKind.PREFILTERED, c.mode, 0.0, c.width, c.object_in_gripper))
            reasons.append(f"predicted: {why}")
        write_grasps_h5(out / "grasps.h5", gs, rejected=rejected, reasons=reasons,
                        contacts=row_contacts([*gs.grasps, *rejected], results, confirmed),
                        obj=self._h5_object(prep), gripper=self._h5_gripper(prep),
                        metrics=row_metrics(self.extra, [*gs.grasps, *rejected], results, confirmed))
        write_results(out / "results.json", results, cfg.metric, confirmed=confirmed, extra=self.extra)
        timings["export"] = time.perf_counter() - t0
        timings["total"] = time.perf_counter() - t_start
        counts = count_outcomes(results)
        confirmation = confirmation_counts(confirmed)
        valid = counts["good"] + confirmation["confirmed"]
        # the paper's Table 1: from sampling start to the end of validation, per grasp above threshold
        timings["per_valid_grasp"] = validation_seconds(timings) / valid if valid else float("nan")
        record = RunRecord(
            generator=f"pbss {__version__}", config=cfg.to_json(), config_digest=self.digest, versions=versions(),
            machine=MachineRecord(cpus=os.cpu_count(), platform=platform.platform(), workers=workers),
            object=prep.obj, gripper=prep.gripper, scene=prep.scene, scene_cache_xml=prep.scene_xml,
            counts=counts, confirmation=confirmation, candidates=len(prep.candidates),
            candidates_by_mode={m: sum(c.mode == m for c in prep.candidates) for m in ("outer", "inner")},
            prefilter=prefilter_summary(prep), trials=len(trajectories), grasps=len(gs.grasps),
            resumed_candidates=resumed, timings_s=timings, source=self.source,
        )
        atomic_write_bytes(out / "config.json", save_config(cfg).encode())
        write_run_record(out, record)
        shutil.rmtree(out / "parts", ignore_errors=True)
        summary = RunSummary(out, counts, timings, len(trajectories), len(prep.candidates), len(gs.grasps),
                             resumed, record.scene_json(), confirmation=confirmation)
        return summary, results

    def _h5_object(self, prep: Prepared) -> dict[str, object]:
        phys = self.cfg.physics
        return {"file": prep.obj.path, "scale": float(prep.obj.scale), "density": float(phys.object_density),
                "friction": float(phys.object_friction), "mass": float(prep.scene.mass_kg),
                "material": phys.material, "digest": prep.obj.digest}

    def _h5_gripper(self, prep: Prepared) -> dict[str, object]:
        g = prep.gripper
        # ACRONYM's configuration is the open finger joint state; ours is each finger's travel at the start
        return {"type": g.name, "configuration": np.array([g.max_opening_m / 2.0]),
                "max_opening": float(g.max_opening_m), "force": float(g.force_n), "source": g.source}


def prefilter_summary(prep: Prepared) -> dict[str, Any] | None:
    """run.json's ``prefilter``: whether it ran, how many sampled candidates it set aside and why
    (the text of each reason before its numbers); they are in ``prefiltered.json``. None (no key)
    when the pre-filter is off."""
    if not prep.cfg.prefilter.enabled:
        return None
    by: dict[str, int] = {}
    for _, why in prep.prefiltered:
        by[reason_kind(why)] = by.get(reason_kind(why), 0) + 1
    out: dict[str, Any] = {"enabled": prep.cfg.prefilter.enabled, "rejected": len(prep.prefiltered), "by_reason": by}
    if prep.prefiltered:
        out["file"] = "prefiltered.json"
    return out


def rejected_attempts(results: Sequence[CandidateResult],
                      confirmed: dict[str, Confirmation] | None = None) -> tuple[list[Grasp], list[str]]:
    """The attempts that are not in the dataset, at the pose they were tried, and why each is not:
    bad, fall and unstable candidates (their reason: dropped, pivoted, slid, crept, unstable), each
    discovered grasp's starting pose (``unsettled``: it moved before it settled), and each discovered
    pose whose confirmation was not good (``unconfirmed``, at the settled pose; reason: the
    confirmation's outcome and reason, or "not simulated")."""
    out, why = [], []
    for r in results:
        if r.outcome is Outcome.GOOD:
            continue
        kind = GraspKind.UNSETTLED if r.outcome is Outcome.DISCOVERED else GraspKind(r.outcome.value)
        out.append(Grasp(r.candidate_id, kind, r.mode, r.score, r.width, r.object_in_gripper))
        why.append(r.reason)
        if r.outcome is Outcome.DISCOVERED:
            c = (confirmed or {}).get(r.candidate_id, Confirmation(r.candidate_id, None))
            if not c.confirmed:
                score = c.result.score if c.result is not None else 0.0
                out.append(Grasp(r.candidate_id + CONFIRM_SUFFIX, GraspKind.UNCONFIRMED, r.mode, score, r.width, r.final_pose))
                why.append(c.why)
    return out, why


def row_contacts(rows: Sequence[Grasp], results: Sequence[CandidateResult],
                 confirmed: dict[str, Confirmation]) -> list[tuple[int, int, int]]:
    """Per dataset row, the finger contacts at the end of the trial it stands for: the candidate's
    (worst gravity direction), or for a discovered / unconfirmed row its confirmation's."""
    ends: dict[str, tuple[int, int, int]] = {}
    for r in results:
        if r.explanations:
            ends[r.candidate_id] = r.explanations[r.worst].contacts_end
    for cid, c in confirmed.items():
        if c.result is not None and c.result.explanations:
            ends[cid + CONFIRM_SUFFIX] = c.result.explanations[c.result.worst].contacts_end
    return [ends.get(g.id, (0, 0, 0)) for g in rows]


def row_metrics(extra: MetricSet | None, rows: Sequence[Grasp], results: Sequence[CandidateResult],
                confirmed: dict[str, Confirmation]) -> list[MetricColumn]:
    """Per dataset row, the extra metrics of the trial it stands for (as :func:`row_contacts`
    picks it), one column per field; [] without extra metrics."""
    if extra is None:
        return []
    values: dict[str, TrialMetrics] = {}
    for r in results:
        if r.metrics:
            values[r.candidate_id] = r.metrics[r.worst]
    for cid, c in confirmed.items():
        if c.result is not None and c.result.metrics:
            values[cid + CONFIRM_SUFFIX] = c.result.metrics[c.result.worst]
    return extra.columns([values.get(g.id) for g in rows])


def _check_out(out: Path, digest: str, force: bool) -> list[Path]:
    """Existing resumable parts of this config; refuses to mix runs or to touch foreign folders."""
    progress = out / "parts" / "progress.json"
    is_run = (out / "run.json").exists() or progress.exists()
    if out.exists() and not is_run and (not out.is_dir() or any(out.iterdir())):
        raise InputError(f"--out '{out}' exists and is not a PBSS run folder: choose another --out")
    if force and is_run:
        shutil.rmtree(out)
    if progress.exists():
        prev = json.loads(progress.read_text())
        if prev.get("config_digest") != digest:
            raise InputError(
                f"'{out}' holds an unfinished run with another config: pass --force to discard it or choose another --out"
            )
        return sorted((out / "parts").glob("*.npz"))
    if (out / "run.json").exists():
        raise InputError(f"'{out}' already holds a finished run: pass --force to overwrite it or choose another --out")
    return []


@dataclass(frozen=True)
class LoadedRun:
    folder: Path
    run: RunRecord
    candidates: list[Candidate]
    trajectories: list[Trajectory]
    confirmations: list[Candidate] = field(default_factory=list)  # discovered poses tried again
    confirmation_trajectories: list[Trajectory] = field(default_factory=list)

    @property
    def scene_xml(self) -> Path:
        """The run's own copy of its scene MJCF (absolute path)."""
        p = Path(self.run.scene_xml)
        p = p if p.is_absolute() else self.folder / p
        if not p.is_file():
            raise InputError(f"the scene of run '{self.folder}' is missing ({p}): re-run it with --force")
        return p.resolve()

    @property
    def config(self) -> RunConfig:
        return self.run.run_config()


def load_run(folder: Path, *, with_qpos: bool = False) -> LoadedRun:
    f = Path(folder)
    run = read_run_record(f)
    cands = list(load_candidates(f / "candidates.json").candidates)
    trajs = load_trajectories(f / "trajectories.npz", with_qpos=with_qpos)
    conf, conf_trajs = load_confirmations(f, with_qpos=with_qpos)  # older runs have none
    return LoadedRun(f, run, cands, trajs, conf, conf_trajs)


def undecided_trials(run: LoadedRun, metric: MetricConfig) -> list[str]:
    """The candidates with a trial that the run stopped once decided under its own thresholds
    (``early_stop``) and that ``metric`` does not decide from what it recorded: re-scored under
    ``metric``, their labels are approximate until those trials are finished
    (:func:`rescore_run`'s ``finish``). Candidate order; none for a run of whole trials."""
    trial = replace(run.config.trial, stop_when_decided=metric)
    open_ids = {t.candidate_id for t in run.trajectories
                if not t.fell and t.steps < trial.nstep and not trial.decided(t.poses[None])[0]}
    return [c.id for c in run.candidates if c.id in open_ids]


def _finish_trials(run: LoadedRun, ids: Sequence[str], workers: int) -> LoadedRun:
    """``run`` with every trial of the candidates ``ids`` simulated to the end (whole trials, in
    the run's scene and engine), saved into its ``trajectories.npz``: a stopped trial is bit for bit
    the prefix of the whole one, so the file then holds what a run without early stop holds there."""
    by_id = {c.id: c for c in run.candidates}
    whole = replace(run.config.trial, stop_when_decided=None)
    new = simulate(run.scene_xml, [by_id[i] for i in ids], whole, workers=workers, physics=run.config.physics_backend)
    done = {(t.candidate_id, t.gravity_id): t for t in new}
    path = Path(run.folder) / "trajectories.npz"
    saved = [done.get((t.candidate_id, t.gravity_id), t) for t in load_trajectories(path, with_qpos=True)]
    save_trajectories(path, saved)
    return replace(run, trajectories=[done.get((t.candidate_id, t.gravity_id), t) for t in run.trajectories])


def rescore_run(  # noqa: PLR0913 - keyword-only options of one call (rescore's flags)
    folder: Path | LoadedRun, metric: MetricConfig, *, write: bool = True, simulate_missing: bool = False,
    workers: int = 0, finish: bool = False,
) -> tuple[list[CandidateResult], dict[str, int], float]:
    """Re-label a saved run (a folder, or one already loaded) under new thresholds, without simulating.

    Returns the new results, the number of candidates per (old → new) change, and seconds taken.
    With ``write``, saves ``rescored/results.json`` and ``rescored/grasps.xml``. A discovered grasp
    whose confirmation was never simulated (new thresholds discover new poses) is not written, and
    :func:`rescore_confirmations` says how many; ``simulate_missing`` simulates those confirmations
    (in the run's own scene, ``workers`` threads, 0 = every core) and adds them to the run folder's
    ``confirmations.*``, where every later rescore finds them. ``finish``: the trials of a run made
    with early stop that ``metric`` does not decide (:func:`undecided_trials`) are simulated to the
    end first and saved in its ``trajectories.npz``, so their labels are exact.
    """
    run = folder if isinstance(folder, LoadedRun) else load_run(folder)
    folder = run.folder
    old_out = read_results(Path(folder) / "results.json").outcomes
    t0 = time.perf_counter()
    if finish and (undecided := undecided_trials(run, metric)):
        run = _finish_trials(run, undecided, workers)
    extra = extra_metrics(run.config, metric)
    results = score_candidates(run.candidates, run.trajectories, metric, extra=extra)
    confirmed = confirm(results, run.candidates, run.confirmations, run.confirmation_trajectories, metric,
                        extra=extra)
    missing = missing_confirmations(results, run.candidates, confirmed)
    if simulate_missing and missing:
        new = simulate(run.scene_xml, missing, run.config.trial, workers=workers,  # 0: every core
                       physics=run.config.physics_backend)  # the engine the run's own trials used
        ids = {c.id for c in missing}
        # the file is rewritten whole: its earlier trials with their replay states (a run loaded
        # without them could not be written beside the new ones, which have them)
        kept, kept_trajs = load_confirmations(Path(folder), with_qpos=True)
        conf = [c for c in kept if c.id not in ids] + missing
        conf_trajs = [t for t in kept_trajs if t.candidate_id not in ids] + new
        save_confirmations(Path(folder), conf, conf_trajs, obj=run.run.object, gripper=run.run.gripper.name)
        run = replace(run, confirmations=conf, confirmation_trajectories=conf_trajs)
        confirmed = confirm(results, run.candidates, conf, conf_trajs, metric, extra=extra)
    seconds = time.perf_counter() - t0
    changes: dict[str, int] = {}
    for r in results:
        a, b = old_out.get(r.candidate_id, "?"), r.outcome.value
        if a != b:
            changes[f"{a}->{b}"] = changes.get(f"{a}->{b}", 0) + 1
    if write:
        d = Path(folder) / "rescored"
        d.mkdir(exist_ok=True)
        write_results(d / "results.json", results, metric, confirmed=confirmed, extra=extra)
        gs = grasp_set(results, obj=run.run.object.path, scale=run.run.object.scale, gripper=run.run.gripper.name,
                       confirmed=confirmed)
        write_grasps_xml(d / "grasps.xml", gs)
    return results, changes, seconds


def rescore_confirmations(folder: Path | LoadedRun, metric: MetricConfig) -> dict[str, Any]:
    """A saved run's confirmation counts under ``metric`` (pure), with ``missing``: how many
    discovered poses under these thresholds were never tried again (``pbss rescore --confirm``)."""
    run = folder if isinstance(folder, LoadedRun) else load_run(folder)
    results = score_candidates(run.candidates, run.trajectories, metric)
    confirmed = confirm(results, run.candidates, run.confirmations, run.confirmation_trajectories, metric)
    return {**confirmation_counts(confirmed), "missing": len(missing_confirmations(results, run.candidates, confirmed))}
