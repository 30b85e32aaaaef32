"""``pbss eval``: the paper's evaluation of a run (similarity, centring, robustness, time per grasp).

One run folder is one object. For each, :func:`evaluate_run` measures

- **similarity** (Eq. 6, :mod:`pbss_engine.eval.similarity`) of the run's grasps to reference
  grasps: per reference, the most similar grasp of the run; the object's mean;
- **off-centring** (Section 5.3, :mod:`pbss_engine.eval.centring`) of every kept grasp [mm];
- **robustness** (:mod:`pbss_engine.eval.robustness`): the fraction of the good grasps (a seeded
  sample of at most ``robust_max``) that still hold under each perturbation and under all;
- **time per grasp** from ``run.json`` (the paper's Table 1: sampling start to the end of
  validation over the grasps above the threshold; CoACD apart, it is cached).

:func:`pbss_engine.eval.report.write_report` writes ``report.json`` (keys ``similarity``, ``off_centring_mm``,
``robustness``, ``time_per_grasp_s``, each with ``objects`` and ``overall``), ``per_grasp.json``
(off-centring and robustness by grasp id, see :func:`per_grasp_dict`), ``report.md`` and PNG plots.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pbss_engine.errors import InputError
from pbss_engine.eval.centring import CentringResult, off_centring, pad_box
from pbss_engine.eval.robustness import DEFAULT_PERTURBATIONS, Perturbation, RobustnessResult, robustness
from pbss_engine.eval.similarity import (
    SHAPE_KINDS,
    SimilarityConfig,
    SimilarityResult,
    match_references,
    parse_shape,
    reference_set,
)
from pbss_engine.gripper.registry import HandGeometry
from pbss_engine.io.grasps import Grasp, GraspKind, read_grasps_xml
from pbss_engine.io.run_record import is_finished, read_run_record, validation_seconds
from pbss_engine.progress import Reporter

STAGES = ("sampling", "scene", "decomposition", "prefilter", "simulation", "confirmation", "scoring", "export", "total")


@dataclass(frozen=True)
class TimePerGrasp:
    """Timings of a run [s]. per_valid_grasp: (sampling + scene − decomposition + simulation) /
    valid grasps, the paper's Table 1 definition; per_stage: each stage's seconds / valid grasps."""

    valid: int
    stages: dict[str, float]
    per_valid_grasp: float
    coacd_s: float  # CoACD's own time for this object (when it ran; cached afterwards)
    coacd_cached: bool
    workers: int
    cpus: int

    @property
    def per_stage(self) -> dict[str, float]:
        return {k: v / self.valid if self.valid else float("nan") for k, v in self.stages.items()}

    @property
    def pipeline_s(self) -> float:
        return validation_seconds(self.stages)  # confirming discovered grasps is validation too

    @property
    def core_seconds_per_valid_grasp(self) -> float:
        return self.per_valid_grasp * self.workers


def time_per_grasp(run: dict[str, Any]) -> TimePerGrasp:
    """The timings of a run from its ``run.json`` (as a dict)."""
    t = run.get("timings_s", {})
    counts = run.get("counts", {})
    confirmed = run.get("confirmation", {}).get("confirmed")  # runs before confirmation counted every discovered
    valid = int(counts.get("good", 0)) + int(counts.get("discovered", 0) if confirmed is None else confirmed)
    stages = {k: float(t[k]) for k in STAGES if k in t}
    scene = run.get("scene", {})
    tg = TimePerGrasp(valid, stages, float("nan"), float(scene.get("decomposition_seconds", t.get("decomposition", 0.0))),
                      bool(scene.get("cached", False)), int(run.get("machine", {}).get("workers", 1)),
                      int(run.get("machine", {}).get("cpus", 1)))
    per = tg.pipeline_s / valid if valid else float("nan")
    return TimePerGrasp(tg.valid, tg.stages, per, tg.coacd_s, tg.coacd_cached, tg.workers, tg.cpus)


@dataclass(frozen=True)
class ObjectEval:
    """Everything measured on one run (one object)."""

    name: str
    folder: str
    gripper: str
    grasps: tuple[Grasp, ...] = field(repr=False)  # the run's kept grasps (good + discovered)
    timing: TimePerGrasp
    centring: CentringResult
    similarity: SimilarityResult | None = None
    reference: str | None = None  # where the references came from
    references: tuple[Grasp, ...] = field(default=(), repr=False)
    robustness: RobustnessResult | None = None

    @property
    def scores(self) -> np.ndarray:
        return np.array([g.score for g in self.grasps])


def load_reference(spec: str, *, hand: HandGeometry, gripper: str, pad_half_width: float | None = None) -> tuple[list[Grasp], str]:
    """References from a grasps XML path or an analytic shape (``box:…``); returns them and a label."""
    kind = spec.partition(":")[0]
    if kind in SHAPE_KINDS and not Path(spec).exists():
        shape = parse_shape(spec)
        refs = reference_set(shape, hand, gripper=gripper, pad_half_width=pad_half_width).grasps
        return list(refs), f"analytic {shape.label}"
    p = Path(spec)
    if not p.is_file():
        raise InputError(
            f"reference '{spec}' is neither a grasps XML file nor an analytic shape: give a path to a "
            "grasps.xml or box:WxDxH, cylinder:RxH, ring:RinxRoutxH (metres)"
        )
    gs = read_grasps_xml(p).grasps
    if not gs:
        raise InputError(f"reference XML '{p}' holds no <grasp>: give one with at least one grasp")
    return list(gs), str(p)


def evaluate_run(
    folder: Path,
    *,
    reference: str | None = None,
    similarity: SimilarityConfig | None = None,
    robust: bool = True,
    robust_max: int = 100,
    perturbations: Sequence[Perturbation] = DEFAULT_PERTURBATIONS,
    workers: int = 0,
    cache_dir: Path | None = None,
    seed: int = 0,
    name: str | None = None,
    reporter: Reporter | None = None,
) -> ObjectEval:
    """Evaluate a finished run folder. reference: a grasps XML path or an analytic shape spec.

    robust_max: at most this many good grasps and this many confirmed discovered grasps (seeded
    samples, the discovered ones from their confirmation pose) are re-simulated; 0 = all.
    workers: threads for the robustness trials; 0 = the run's own count.
    """
    from pbss_engine.gripper.registry import load_gripper
    from pbss_engine.io.candidates import load_candidates
    from pbss_engine.mesh.load import load_mesh

    f = Path(folder)
    if not is_finished(f) or not (f / "grasps.xml").is_file():
        raise InputError(f"'{f}' is not a finished PBSS run (no run.json or grasps.xml): give the --out folder of `pbss run`")
    run = read_run_record(f)
    cfg = run.run_config()
    gripper = load_gripper(cfg.gripper)
    hand = gripper.geometry
    obj = load_mesh(run.object.path, scale=run.object.scale, bodies=cfg.bodies)
    grasps = tuple(read_grasps_xml(f / "grasps.xml").grasps)

    pads = pad_box(gripper)
    centring = off_centring(obj.mesh, grasps, hand, pads=pads)

    sim = None
    label = None
    refs: list[Grasp] = []
    if reference is not None:
        refs, label = load_reference(reference, hand=hand, gripper=gripper.name, pad_half_width=pads.half_x)
        sim = match_references(refs, grasps, similarity)

    rob = None
    if robust:
        by_id = {c.id: c for c in load_candidates(f / "candidates.json").candidates}
        good = [by_id[g.id] for g in grasps if g.kind is GraspKind.GOOD and g.id in by_id]
        if robust_max and len(good) > robust_max:
            pick = np.sort(np.random.default_rng(seed).choice(len(good), robust_max, replace=False))
            good = [good[i] for i in pick]
        # confirmed discovered grasps too, tried from their settled pose (their confirmation candidate)
        conf = {c.id: c for c in (load_candidates(f / "confirmations.json").candidates
                                  if (f / "confirmations.json").is_file() else ())}
        found = [conf[g.id] for g in grasps if g.kind is GraspKind.DISCOVERED and g.id in conf]
        if robust_max and len(found) > robust_max:
            pick = np.sort(np.random.default_rng(seed + 1).choice(len(found), robust_max, replace=False))
            found = [found[i] for i in pick]
        good = good + found
        nthread = workers or run.machine.workers or (os.cpu_count() or 1)
        rob = robustness(obj, gripper, good, physics=cfg.physics, decomposition=cfg.decomposition, trial=cfg.trial,
                         metric=cfg.metric, perturbations=perturbations, workers=nthread, cache_dir=cache_dir, seed=seed,
                         reporter=reporter, engine=cfg.physics_backend)
    return ObjectEval(
        name=name or Path(run.object.path).stem,
        folder=str(f),
        gripper=gripper.name,
        grasps=grasps,
        timing=time_per_grasp(run.to_json()),
        centring=centring,
        similarity=sim,
        reference=label,
        references=tuple(refs),
        robustness=rob,
    )


# ---------------------------------------------------------------------------------------------
# Numbers


def _f(x: float) -> float | None:
    """JSON-safe float: NaN → null."""
    return None if x is None or not np.isfinite(x) else float(x)


def box_stats(values: np.ndarray) -> dict[str, float | int | None]:
    """Box-plot numbers of finite values: quartiles, 1.5·IQR whiskers, mean, n."""
    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    if not v.size:
        return {"n": 0, "mean": None, "median": None, "q1": None, "q3": None, "whisker_low": None,
                "whisker_high": None, "p90": None, "max": None}
    q1, med, q3, p90 = np.percentile(v, [25, 50, 75, 90])
    iqr = q3 - q1
    return {
        "n": int(v.size),
        "mean": float(v.mean()),
        "median": float(med),
        "q1": float(q1),
        "q3": float(q3),
        "whisker_low": float(v[v >= q1 - 1.5 * iqr].min()),
        "whisker_high": float(v[v <= q3 + 1.5 * iqr].max()),
        "p90": float(p90),
        "max": float(v.max()),
    }


def report_dict(evals: Sequence[ObjectEval], *, similarity: SimilarityConfig | None = None) -> dict[str, Any]:
    """The numbers of ``report.json``."""
    sim_cfg = similarity or SimilarityConfig()
    out: dict[str, Any] = {}

    sim_objs: dict[str, dict[str, Any]] = {}
    for e in evals:
        if e.similarity is not None:
            s = e.similarity
            sim_objs[e.name] = {
                "mean": _f(s.mean),
                "references": len(s.reference_ids),
                "reference": e.reference,
                "unmatched": int((s.match < 0).sum()),
                "per_reference": [round(float(x), 5) for x in s.best],
            }
    means = [v["mean"] for v in sim_objs.values() if v["mean"] is not None]
    pooled = np.concatenate([e.similarity.best for e in evals if e.similarity is not None] or [np.zeros(0)])
    out["similarity"] = {
        "definition": {"max_dist_m": sim_cfg.max_dist, "w_t": sim_cfg.w_t, "w_r": sim_cfg.w_r,
                       "rotation_distance": sim_cfg.rotation_distance, "symmetric": sim_cfg.symmetric,
                       "same_mode": sim_cfg.same_mode},
        "objects": sim_objs,
        "overall": {"mean_of_objects": _f(float(np.mean(means))) if means else None,
                    "mean_of_references": _f(float(pooled.mean())) if pooled.size else None,
                    "objects": len(means)},
    }

    oc_objs: dict[str, dict[str, Any]] = {}
    for e in evals:
        mm = e.centring.off_centring_mm
        oc_objs[e.name] = {**box_stats(mm), "grasps": len(e.grasps), "missing": int((~np.isfinite(mm)).sum()),
                           "values": [round(float(x), 4) for x in mm[np.isfinite(mm)]]}
    all_mm = np.concatenate([e.centring.off_centring_mm for e in evals] or [np.zeros(0)])
    obj_means = [v["mean"] for v in oc_objs.values() if v["mean"] is not None]
    out["off_centring_mm"] = {
        "objects": oc_objs,
        "overall": {**box_stats(all_mm), "mean_of_objects": _f(float(np.mean(obj_means))) if obj_means else None},
    }

    rb_objs: dict[str, dict[str, Any]] = {}
    held_all: list[np.ndarray] = []
    hand_all: list[np.ndarray] = []
    disc_all: list[np.ndarray] = []
    names: tuple[str, ...] = ()
    for e in evals:
        r = e.robustness
        if r is None:
            continue
        names = r.perturbations
        found = {g.id for g in e.grasps if g.kind is GraspKind.DISCOVERED}
        disc = np.array([g in found for g in r.grasp_ids], bool)
        held = r.worst_held
        rb_objs[e.name] = {"grasps": len(r.grasp_ids), "fraction": _f(r.fraction),
                           "discovered_grasps": int(disc.sum()),
                           "fraction_good": _f(float(held[~disc].mean())) if (~disc).any() else None,
                           "fraction_discovered": _f(float(held[disc].mean())) if disc.any() else None,
                           "fraction_in_hand": _f(r.in_hand_fraction),
                           "per_perturbation": {k: _f(v) for k, v in r.per_perturbation().items()},
                           "seconds": r.seconds}
        held_all.append(r.held)
        disc_all.append(disc)
        if r.in_hand is not None:
            hand_all.append(r.in_hand)
    if held_all:
        h = np.concatenate(held_all, axis=1)
        overall_rb: dict[str, Any] = {"grasps": int(h.shape[1]), "fraction": _f(float(h.all(axis=0).mean())) if h.size else None,
                                      "per_perturbation": {n: _f(float(h[i].mean())) if h.shape[1] else None
                                                           for i, n in enumerate(names)}}
        dd, hw = np.concatenate(disc_all), np.asarray(h.all(axis=0), bool)
        overall_rb["discovered_grasps"] = int(dd.sum())
        overall_rb["fraction_good"] = _f(float(hw[~dd].mean())) if (~dd).any() else None
        overall_rb["fraction_discovered"] = _f(float(hw[dd].mean())) if dd.any() else None
        ih = np.concatenate(hand_all, axis=1) if hand_all else np.zeros((0, 0), bool)
        overall_rb["fraction_in_hand"] = _f(float(ih.all(axis=0).mean())) if ih.size else None
    else:
        overall_rb = {"grasps": 0, "fraction": None, "fraction_in_hand": None, "per_perturbation": {}}
    out["robustness"] = {"perturbations": list(names), "objects": rb_objs, "overall": overall_rb}

    tp_objs: dict[str, dict[str, Any]] = {}
    for e in evals:
        t = e.timing
        tp_objs[e.name] = {
            "per_valid_grasp": _f(t.per_valid_grasp),
            "core_seconds_per_valid_grasp": _f(t.core_seconds_per_valid_grasp),
            "valid_grasps": t.valid,
            "stages_s": t.stages,
            "per_stage_per_valid_grasp": {k: _f(v) for k, v in t.per_stage.items()},
            "coacd_s": t.coacd_s,
            "coacd_cached": t.coacd_cached,
            "workers": t.workers,
            "cpus": t.cpus,
        }
    valid = sum(e.timing.valid for e in evals)
    secs = sum(e.timing.pipeline_s for e in evals)
    core = sum(e.timing.pipeline_s * e.timing.workers for e in evals)
    out["time_per_grasp_s"] = {
        "objects": tp_objs,
        "overall": {"per_valid_grasp": _f(secs / valid) if valid else None,
                    "core_seconds_per_valid_grasp": _f(core / valid) if valid else None,
                    "valid_grasps": valid, "pipeline_s": secs,
                    "coacd_s": float(sum(e.timing.coacd_s for e in evals))},
    }
    return out


def per_grasp_dict(evals: Sequence[ObjectEval]) -> dict[str, Any]:
    """The per-grasp numbers of ``per_grasp.json``, by grasp id, for tools that join them with a
    run's trials (``pbss app``): each object's run folder, off-centring [mm] of every kept grasp
    (null when the pads miss the object), and for the re-simulated good grasps, per perturbation,
    whether each still held (labelled good or discovered) and stayed physically in the hand (the
    calibration's survival criterion)."""
    objs: dict[str, Any] = {}
    for e in evals:
        c = e.centring
        entry: dict[str, Any] = {
            "folder": e.folder,
            "off_centring_mm": {gid: _f(float(v)) for gid, v in zip(c.grasp_ids, c.off_centring_mm, strict=True)},
        }
        r = e.robustness
        if r is not None:
            entry["robustness"] = {
                "perturbations": list(r.perturbations),
                "held": {gid: [bool(x) for x in r.held[:, i]] for i, gid in enumerate(r.grasp_ids)},
                "in_hand": None if r.in_hand is None else
                {gid: [bool(x) for x in r.in_hand[:, i]] for i, gid in enumerate(r.grasp_ids)},
            }
        objs[e.name] = entry
    return {"objects": objs}


def summary_lines(data: dict[str, Any]) -> list[str]:
    """A few lines of the overall numbers."""

    def fmt(v: float | None, spec: str) -> str:
        return "n/a" if v is None else format(v, spec)

    s = data["similarity"]["overall"]["mean_of_objects"]
    oc = data["off_centring_mm"]["overall"]
    rb = data["robustness"]["overall"]
    tp = data["time_per_grasp_s"]["overall"]
    return [
        f"similarity      {fmt(s, '.4f')} (mean of {data['similarity']['overall']['objects']} object(s) with references)",
        f"off-centring    mean {fmt(oc['mean'], '.3f')} mm, median {fmt(oc['median'], '.3f')} mm over {oc['n']} grasps",
        f"robustness      {fmt(None if rb['fraction'] is None else 100 * rb['fraction'], '.1f')} % of {rb['grasps']} good grasps hold under every perturbation",
        f"time per grasp  {fmt(tp['per_valid_grasp'], '.4f')} s per valid grasp ({tp['valid_grasps']} valid), "
        f"CoACD {tp['coacd_s']:.2f} s apart",
    ]
