"""What ``pbss app`` serves: the runs under a folder, a run's trials as a table, re-labelling under
new thresholds, and one trial's replay (body poses, contacts, plots), all from the run folders.

Nothing is re-simulated. A finished run is indexed once (and again when its ``run.json`` changes):
per trial, the movement terms the metric averages — ``tm``/``rm`` over the whole recording and over
its second half (:func:`pbss_engine.metric.movement`, the function :func:`score_poses` calls) — so a
re-label is a few vectorised numpy operations per trial (:meth:`RunIndex.relabel`), bit-identical to
:func:`pbss_engine.orchestration.run_folder.score_candidates` (tested), and the page can do the same arithmetic in
JavaScript on the arrays it already has.

A run still being written (``parts/progress.json``, no ``run.json``) is listed with its progress
and provisional counts (its saved parts scored with the default thresholds: the run's config is
written only when it ends). A folder that looks like a run but cannot be read is listed as damaged
with the reason, and the API answers its trials with that reason.
"""

from __future__ import annotations

import json
import os
import threading
import time
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from pbss_engine.errors import InputError, PbssError
from pbss_engine.io.candidates import candidate_records
from pbss_engine.io.results import ResultsFile, read_results
from pbss_engine.io.run_record import RunRecord, read_run_record
from pbss_engine.io.trajectories import TRAJECTORY_KEYS, trajectory_arrays
from pbss_engine.metric import HELD_M, HELD_RAD, OUTCOME_RANK, MetricConfig, Outcome, explain
from pbss_engine.metric.protocol import MetricColumn, columns_from_json

OUTCOMES: tuple[str, ...] = tuple(o.value for o in Outcome)
_RANK = np.array([OUTCOME_RANK[o] for o in Outcome], np.int64)  # by outcome code (the order of OUTCOMES)
_CODE = {o.value: i for i, o in enumerate(Outcome)}
SKIP_DIRS = {"parts", "scene", "viz", "rescored", "app", "eval", "__pycache__", ".git"}
MAX_DEPTH = 6
METRIC_KEYS = ("pos_th", "rot_th", "threshold", "discovered_threshold", "w_t")


class NotFound(PbssError):
    """An unknown run, trial or file (HTTP 404)."""


class BadRequest(PbssError):
    """A malformed request: a bad threshold value or parameter (HTTP 400)."""


# -- the served folders --------------------------------------------------------------------------


@dataclass(frozen=True)
class Roots:
    """The served folders; a run is named by its path relative to its root (the first root's runs
    plainly, the others' as ``<root name>/...`` when several are served)."""

    folders: tuple[Path, ...]

    @classmethod
    def of(cls, folders: Sequence[Path | str]) -> Roots:
        out = []
        for f in folders:
            p = Path(f)
            if not p.is_dir():
                raise InputError(f"'{p}' is not a folder: give a recordings folder (default recordings/)")
            out.append(p.resolve())
        return cls(tuple(out))

    def name_of(self, path: Path) -> str:
        for i, root in enumerate(self.folders):
            try:
                rel = path.relative_to(root).as_posix()
            except ValueError:
                continue
            prefix = "" if i == 0 else root.name + "/"
            return prefix + (rel if rel != "." else "")
        raise NotFound(f"'{path}' is outside the served folders")

    def resolve(self, name: str) -> Path:
        """The folder of run ``name``; refuses anything that leaves the served folders (``..``,
        absolute paths, symlinks pointing outside) with :class:`NotFound`."""
        if not name or "\x00" in name or "\\" in name or name.startswith("/"):
            raise NotFound(f"no run '{name}' here: GET /api/runs lists the runs")
        parts = name.split("/")
        if any(p in ("", ".", "..") for p in parts):
            raise NotFound(f"no run '{name}' here: GET /api/runs lists the runs")
        candidates = [(self.folders[0], parts)]
        for root in self.folders[1:]:
            if parts[0] == root.name:
                candidates.insert(0, (root, parts[1:]))
        for root, rest in candidates:
            p = root.joinpath(*rest)
            try:
                real = p.resolve(strict=True)
            except (OSError, RuntimeError):
                continue
            if (real == root or root in real.parents) and real.is_dir():
                return real
        raise NotFound(f"no run '{name}' here: GET /api/runs lists the runs")


def _is_run(d: Path) -> bool:
    return (d / "run.json").is_file() or (d / "parts" / "progress.json").is_file()


def find_runs(roots: Roots) -> tuple[list[Path], list[Path]]:
    """(run folders, batch dataset folders) under the roots, depth-first, sorted by path.
    Symlinks are not followed."""
    runs: list[Path] = []
    datasets: list[Path] = []
    for root in roots.folders:
        for dirpath, dirnames, _ in os.walk(root, followlinks=False):
            d = Path(dirpath)
            depth = len(d.relative_to(root).parts)
            if (d / "dataset.json").is_file():
                datasets.append(d)
            if _is_run(d):
                runs.append(d)
                dirnames[:] = []
                continue
            dirnames[:] = sorted(n for n in dirnames if n not in SKIP_DIRS and not n.startswith(".")
                                 and depth < MAX_DEPTH and not (d / n).is_symlink())
    return sorted(runs), sorted(datasets)


def _mtime(p: Path) -> float:
    try:
        return p.stat().st_mtime_ns / 1e9
    except OSError:
        return 0.0


def _partial_summary(d: Path, parts: dict[Path, tuple[float, list[Any]]] | None = None) -> dict[str, Any]:
    """A run being written: trials in its parts, candidates, provisional counts (default metric).
    ``parts`` caches each part's trajectories by modification time, so a poll reads only new parts."""
    from pbss_engine.io.candidates import load_candidates
    from pbss_engine.io.results import count_outcomes
    from pbss_engine.io.trajectories import load_trajectories
    from pbss_engine.orchestration.run_folder import score_candidates

    info: dict[str, Any] = {"status": "running"}
    try:
        cf = load_candidates(d / "candidates.json")
        info.update(object=Path(cf.object).name, gripper=cf.gripper, candidates=len(cf.candidates))
        trajs = []
        for p in sorted((d / "parts").glob("*.npz")):
            stamp = _mtime(p)
            hit = parts.get(p) if parts is not None else None
            if hit is not None and hit[0] == stamp:
                trajs.extend(hit[1])
                continue
            try:
                got = load_trajectories(p, with_qpos=False)
            except (OSError, ValueError, KeyError, EOFError, PbssError):
                continue  # a part being replaced: the next poll reads it
            if parts is not None:
                parts[p] = (stamp, got)
            trajs.extend(got)
        results = score_candidates(list(cf.candidates), trajs, MetricConfig())
        info.update(trials=len(trajs), candidates_done=len(results), counts=count_outcomes(results),
                    counts_provisional=True)
    except (OSError, ValueError, KeyError, PbssError) as e:
        info.update(trials=0, candidates_done=0, note=f"starting ({type(e).__name__})")
    info["date"] = _mtime(d / "parts")
    return info


def _finished_summary(d: Path) -> dict[str, Any]:
    run = read_run_record(d)
    return {
        "status": "done",
        "object": Path(run.object.path).name,
        "gripper": run.gripper.name,
        "counts": run.counts,
        "candidates": run.candidates,
        "trials": run.trials,
        "gravity": len(run.config.get("trial", {}).get("gravity", [[0, 0, -1]])),
        "seconds": run.timings_s.get("total"),
        "date": _mtime(d / "run.json"),
        "config_digest": run.config_digest,
        "evaluated": (d / "eval" / "report.json").is_file() or (d / "eval" / "per_grasp.json").is_file(),
        "metric": run.config.get("metric", {}),
        "validated": _validated_summary(d, run),
    }


def _validated_summary(d: Path, run: RunRecord) -> dict[str, Any] | None:
    """A ``pbss validate`` run: the file's format and frame, and (when it carried labels) the saved
    agreement at the run's thresholds; None for a run of PBSS's own candidates."""
    src = run.source or {}
    if src.get("kind") != "validate":
        return None
    out: dict[str, Any] = {"format": src.get("format"), "frame": src.get("file_frame") or src.get("frame"),
                           "labels": bool(src.get("labels")), "agreement": None, "compared": None}
    try:
        a = json.loads((d / "agreement.json").read_text())
        out.update(agreement=a.get("agreement"), compared=a.get("compared"))
    except (OSError, ValueError, AttributeError):
        pass
    return out


class RunList:
    """``GET /api/runs``: every run and batch dataset, summaries cached by file modification time."""

    def __init__(self, roots: Roots) -> None:
        self.roots = roots
        self._cache: dict[Path, tuple[float, dict[str, Any]]] = {}
        self._parts: dict[Path, tuple[float, list[Any]]] = {}
        self._lock = threading.Lock()
        self._compute = threading.Lock()

    def summary(self, d: Path) -> dict[str, Any]:
        done = (d / "run.json").is_file()
        stamp = _mtime(d / "run.json") if done else _mtime(d / "parts") + sum(
            _mtime(p) for p in (d / "parts").glob("*.npz"))
        with self._lock:
            hit = self._cache.get(d)
        if hit and hit[0] == stamp:
            return hit[1]
        try:
            with self._compute:  # one poll at a time reads and caches parts
                info = _finished_summary(d) if done else _partial_summary(d, self._parts)
                if done:  # the run ended: its parts are gone
                    for p in [p for p in self._parts if p.parent.parent == d]:
                        self._parts.pop(p, None)
        except (OSError, ValueError, KeyError, TypeError, AttributeError, PbssError) as e:
            info = {"status": "damaged", "error": f"run.json cannot be read ({type(e).__name__}: {e})"}
        info["run"] = self.roots.name_of(d)
        with self._lock:
            self._cache[d] = (stamp, info)
        return info

    def listing(self) -> dict[str, Any]:
        runs, datasets = find_runs(self.roots)
        out_runs = [self.summary(d) for d in runs]
        ds = []
        for d in datasets:
            try:
                doc = json.loads((d / "dataset.json").read_text())
                objs = doc.get("objects", [])
                ds.append({"dataset": self.roots.name_of(d), "objects": len(objs),
                           "done": sum(o.get("status") == "done" for o in objs),
                           "failed": [{"name": o.get("name"), "error": o.get("error")} for o in objs
                                      if o.get("status") == "failed"]})
            except (OSError, ValueError, AttributeError) as e:
                ds.append({"dataset": self.roots.name_of(d), "error": f"dataset.json cannot be read ({e})"})
        names = {x["dataset"] for x in ds}
        for r in out_runs:
            parent = r["run"].rsplit("/", 1)[0] if "/" in r["run"] else ""
            r["dataset"] = parent if parent in names else None
        return {"roots": [str(r) for r in self.roots.folders], "runs": out_runs, "datasets": ds,
                "message": None if out_runs else "no runs here yet: make one with  pbss run OBJECT --out "
                f"{self.roots.folders[0]}/<name>"}


# -- one finished run, indexed -------------------------------------------------------------------


def metric_from_query(base: MetricConfig, query: dict[str, str]) -> MetricConfig:
    """``base`` with the query's thresholds (``pos_th``, ``rot_th``, ``threshold``,
    ``discovered_threshold``, ``w_t``; ``w_r`` follows as 1 − ``w_t``). Bad values: :class:`BadRequest`."""
    unknown = sorted(set(query) - set(METRIC_KEYS))
    if unknown:
        raise BadRequest(f"unknown parameter '{unknown[0]}': use {', '.join(METRIC_KEYS)}")
    kw: dict[str, Any] = {}  # floats (MetricConfig also holds a non-float field, extra)
    for k, v in query.items():
        try:
            kw[k] = float(v)
        except ValueError:
            raise BadRequest(f"{k}={v!r} is not a number: give e.g. {k}={getattr(base, k)}") from None
    if "w_t" in kw:
        kw["w_r"] = 1.0 - kw["w_t"]
    if "threshold" in kw and "discovered_threshold" not in kw:
        kw["discovered_threshold"] = max(kw["threshold"], base.discovered_threshold)
    try:
        return replace(base, **kw)
    except PbssError as e:
        raise BadRequest(str(e)) from None


@dataclass
class RunIndex:
    """A finished run's trials as columns, in candidate-major, gravity order.

    tm, rm: (n,) movement terms of the whole recording; tm2, rm2: of its second half; half_ok: the
    half has at least two poses (else its score is 0); cand: (n,) candidate index; first: (c + 1,)
    offsets of each candidate's trials.
    """

    folder: Path
    run: RunRecord = field(repr=False)
    metric: MetricConfig
    ids: list[str] = field(repr=False)
    modes: list[str] = field(repr=False)
    widths: np.ndarray = field(repr=False)
    cand: np.ndarray = field(repr=False)
    gravity: np.ndarray = field(repr=False)
    fell: np.ndarray = field(repr=False)
    unstable: list[str] = field(repr=False)
    tm: np.ndarray = field(repr=False)
    rm: np.ndarray = field(repr=False)
    tm2: np.ndarray = field(repr=False)
    rm2: np.ndarray = field(repr=False)
    half_ok: np.ndarray = field(repr=False)
    forces: np.ndarray = field(repr=False)  # (n, 3) mean normal force on left, right finger and palm [N]
    records: np.ndarray = field(repr=False)
    saved: list[str] = field(repr=False)  # each candidate's outcome in results.json ("" when absent)
    # per trial, what metric.explain reads: translation [m] and rotation [rad] release → last record,
    # and the left/right/palm contacts of the last record (None: an old run saved no contacts)
    translation: np.ndarray | None = field(default=None, repr=False)
    rotation: np.ndarray | None = field(default=None, repr=False)
    contacts_end: np.ndarray | None = field(default=None, repr=False)
    confirmation: dict[str, dict[str, Any]] = field(default_factory=dict, repr=False)  # results.json's, by candidate id
    eval_report: dict[str, Any] | None = field(default=None, repr=False)
    off_centring_mm: np.ndarray | None = field(default=None, repr=False)  # (c,) per candidate, NaN: not evaluated
    survived: np.ndarray | None = field(default=None, repr=False)  # (c,) int8: 1/0 survived `pbss eval`'s perturbations, -1 not tried
    file_labels: np.ndarray | None = field(default=None, repr=False)  # (c,) int8: a validated file's own label 1/0, -1 unknown
    # per trial, the run's extra metrics (metric.extra), one column per field, as results.json has them
    extra: list[MetricColumn] = field(default_factory=list, repr=False)
    nrecord: int = 0  # records of a whole trial (the run's protocol); fewer, not fallen: stopped once decided

    @property
    def stopped_early(self) -> int:
        """Trials the run stopped once decided under its own thresholds (``early_stop``): under other
        thresholds the page labels them from what they recorded (``pbss rescore --finish``)."""
        return int(np.sum(~self.fell & (self.records < self.nrecord))) if self.nrecord else 0

    @property
    def trial_count(self) -> int:
        return len(self.tm)

    def relabel(self, metric: MetricConfig) -> dict[str, Any]:
        """Per trial score/st/sr/second half/outcome code and per candidate its worst trial, as
        :func:`pbss_engine.orchestration.run_folder.score_candidates` computes them (same float operations)."""
        st = np.maximum(0.0, 1.0 - self.tm / metric.pos_th)
        sr = np.maximum(0.0, 1.0 - self.rm / metric.rot_th)
        s = metric.w_t * st + metric.w_r * sr
        st2 = np.maximum(0.0, 1.0 - self.tm2 / metric.pos_th)
        sr2 = np.maximum(0.0, 1.0 - self.rm2 / metric.rot_th)
        s2 = np.where(self.half_ok, metric.w_t * st2 + metric.w_r * sr2, 0.0)
        code = np.where(s >= metric.threshold, _CODE["good"],
                        np.where(s2 >= metric.discovered_threshold, _CODE["discovered"], _CODE["bad"]))
        bad_sim = np.array([bool(u) for u in self.unstable], bool) if self.unstable else np.zeros(0, bool)
        code = np.where(self.fell, _CODE["fall"], code)
        code = np.where(bad_sim, _CODE["unstable"], code)
        zero = self.fell | bad_sim
        s, st, sr, s2 = (np.where(zero, 0.0, a) for a in (s, st, sr, s2))
        # the worst trial of each candidate: lowest outcome rank, then score, then gravity id
        order = np.lexsort((self.gravity, s, _RANK[code], self.cand))
        worst = order[self.first[:-1]] if len(order) else np.zeros(0, np.int64)
        return {"score": s, "st": st, "sr": sr, "second_half": s2, "code": code, "worst": worst}

    def reasons(self, code: np.ndarray) -> list[str | None]:
        """Per trial why it is not good under outcome ``code`` ("" when good): the same decisions as
        :func:`pbss_engine.metric.explain` (pure, so it follows the thresholds); None without contacts."""
        if self.translation is None or self.rotation is None or self.contacts_end is None:
            return [None] * len(code)
        outs = [OUTCOMES[int(k)] for k in code]
        held = (self.contacts_end[:, 0] > 0) & (self.contacts_end[:, 1] > 0)
        out: list[str | None] = []
        for o, h, t, r in zip(outs, held, self.translation, self.rotation, strict=True):
            out.append("" if o == "good" else "unstable" if o == "unstable" else "dropped" if o == "fall" and not h
                       else "pivoted" if r > HELD_RAD else "slid" if t > HELD_M or o == "fall" else "crept")
        return out

    def confirmed(self, c: int, outcome: str) -> dict[str, Any]:
        """A discovered candidate's ``confirmed`` (the saved link, at the run's thresholds; None: its
        confirmation was not simulated) and ``why_not``; nothing for other candidates."""
        if outcome != "discovered":
            return {}
        link = self.confirmation.get(self.ids[c])
        return {"confirmed": None if link is None else bool(link.get("confirmed")),
                "why_not": "not simulated" if link is None else str(link.get("why_not", ""))}

    @property
    def first(self) -> np.ndarray:
        counts = np.bincount(self.cand, minlength=len(self.ids))
        f = np.zeros(len(self.ids) + 1, np.int64)
        f[1:] = np.cumsum(counts)
        return f

    def candidate_outcomes(self, lab: dict[str, Any]) -> list[str]:
        return [OUTCOMES[int(c)] for c in lab["code"][lab["worst"]]]

    def relabel_summary(self, metric: MetricConfig) -> dict[str, Any]:
        """``GET /api/runs/<run>/relabel``: counts per outcome (candidates, as results.json counts
        them) and the candidates whose outcome differs from the run's saved labels."""
        t0 = time.perf_counter()
        lab = self.relabel(metric)
        outs = self.candidate_outcomes(lab)
        counts = {o: 0 for o in OUTCOMES}
        for o in outs:
            counts[o] += 1
        flipped = [{"id": self.ids[i], "from": self.saved[i], "to": o}
                   for i, o in enumerate(outs) if self.saved[i] and self.saved[i] != o]
        trial_counts = {o: int((lab["code"] == k).sum()) for k, o in enumerate(OUTCOMES)}
        return {"metric": _metric_json(metric), "counts": counts, "trial_counts": trial_counts,
                "flipped": flipped, "flipped_ids": [f["id"] for f in flipped], "candidates": len(outs),
                "precision": self.precision(outs), "agreement": self.agreement(outs),
                "seconds": time.perf_counter() - t0}

    def agreement(self, outcomes: Sequence[str]) -> dict[str, Any] | None:
        """PBSS's candidate outcomes against a validated file's own labels, as ``agreement.json``
        counts them (:func:`pbss_engine.orchestration.validate.agreement_table`): the confusion table per outcome,
        the agreement (good = success, unstable left out), the same with discovered as held, and the
        ids that disagree. None when the run's grasps carried no labels."""
        if self.file_labels is None:
            return None
        confusion = {o: {"file_success": 0, "file_failure": 0} for o in OUTCOMES}
        agree = agree_held = counted = 0
        differ = []
        for cid, o, lab in zip(self.ids, outcomes, self.file_labels, strict=True):
            if lab < 0:
                continue
            ok = bool(lab)
            confusion[o]["file_success" if ok else "file_failure"] += 1
            if o == "unstable":
                continue
            counted += 1
            agree += (o == "good") == ok
            agree_held += (o in ("good", "discovered")) == ok
            if (o == "good") != ok:
                differ.append(cid)
        return {"compared": counted, "labelled": int((self.file_labels >= 0).sum()),
                "agreement": agree / counted if counted else None,
                "agreement_held": agree_held / counted if counted else None,
                "confusion": confusion, "disagree_ids": differ}

    def precision(self, outcomes: Sequence[str]) -> dict[str, Any] | None:
        """Of the candidates labelled good that ``pbss eval`` re-simulated under its perturbations,
        how many stayed in the hand (the calibration's criterion); None when not evaluated."""
        if self.survived is None:
            return None
        good = np.array([o == "good" for o in outcomes], bool)
        tried = good & (self.survived >= 0)
        n, k = int(tried.sum()), int((tried & (self.survived == 1)).sum())
        return {"evaluated_good": n, "survivors": k, "value": k / n if n else None}

    def rows(self) -> list[dict[str, Any]]:
        """``GET /api/runs/<run>/trials``: one row per trial under the run's own thresholds, with
        the movement terms the page re-labels from."""
        lab = self.relabel(self.metric)
        cand_out = self.candidate_outcomes(lab)
        why = self.reasons(lab["code"])
        grav = self.run.config.get("trial", {}).get("gravity", [[0.0, 0.0, -1.0]])
        rows = []
        for i in range(self.trial_count):
            c = int(self.cand[i])
            g = int(self.gravity[i])
            rows.append({
                "id": self.ids[c], "key": f"{self.ids[c]}/g{g}", "gravity_id": g,
                "gravity": grav[g] if g < len(grav) else None, "mode": self.modes[c],
                "outcome": OUTCOMES[int(lab["code"][i])], "candidate_outcome": cand_out[c],
                "saved_outcome": self.saved[c], "score": float(lab["score"][i]), "st": float(lab["st"][i]),
                "sr": float(lab["sr"][i]), "tm": float(self.tm[i]), "rm": float(self.rm[i]),
                "tm2": float(self.tm2[i]), "rm2": float(self.rm2[i]), "half_ok": bool(self.half_ok[i]),
                "second_half": float(lab["second_half"][i]), "fell": bool(self.fell[i]),
                "unstable": self.unstable[i], "width": round(float(self.widths[c]), 6),
                "force_left": round(float(self.forces[i, 0]), 3), "force_right": round(float(self.forces[i, 1]), 3),
                "force_palm": round(float(self.forces[i, 2]), 3), "records": int(self.records[i]),
                "reason": why[i] or None, **self._reason_numbers(i), **self.confirmed(c, cand_out[c]),
                "off_centring_mm": _opt(self.off_centring_mm, c), "robust": _opt_bool(self.survived, c),
                **({} if self.file_labels is None else {
                    "file_label": _opt_bool(self.file_labels, c),
                    "agrees": None if self.file_labels[c] < 0 or cand_out[c] == "unstable"
                    else (cand_out[c] == "good") == bool(self.file_labels[c])}),
                **self._extra_values(i),
            })
        return rows

    def _extra_values(self, i: int) -> dict[str, Any]:
        """Trial ``i``'s extra metrics as results.json nests them (``metrics``; nothing without any)."""
        out: dict[str, dict[str, float | None]] = {}
        for col in self.extra:
            v = float(col.values[i])
            out.setdefault(col.metric, {})[col.field.name] = v if np.isfinite(v) else None
        return {"metrics": out} if out else {}

    def extra_columns(self) -> list[dict[str, Any]]:
        """The extra metrics as the page's generic columns: key ``<metric>.<field>``, unit,
        description and per-trial values (null where not defined)."""
        return [{"key": f"{c.metric}.{c.field.name}", "metric": c.metric, "field": c.field.name, "unit": c.field.unit,
                 "description": c.field.description,
                 "values": [float(v) if np.isfinite(v) else None for v in c.values]} for c in self.extra]

    def _reason_numbers(self, i: int) -> dict[str, Any]:
        if self.translation is None or self.rotation is None or self.contacts_end is None:
            return {}
        return {"translation_mm": round(1000.0 * float(self.translation[i]), 6),
                "rotation_deg": round(float(np.rad2deg(self.rotation[i])), 6),
                "finger_contacts_end": [int(x) for x in self.contacts_end[i]]}

    def columns(self) -> dict[str, Any]:
        """The same table as :meth:`rows`, column-wise (``?format=columns``, what the page loads:
        per-trial columns, and per-candidate ones indexed by ``cand``); half the bytes."""
        lab = self.relabel(self.metric)
        cand_out = self.candidate_outcomes(lab)
        c = self.cand

        def opt(a: np.ndarray | None, nd: int) -> list[Any]:
            if a is None:
                return [None] * len(self.ids)
            return [None if not np.isfinite(x) else round(float(x), nd) for x in a]

        return {
            "cand": c.tolist(), "gravity_id": self.gravity.tolist(),
            "outcome_code": lab["code"].tolist(), "score": lab["score"].tolist(),
            "tm": self.tm.tolist(), "rm": self.rm.tolist(), "tm2": self.tm2.tolist(), "rm2": self.rm2.tolist(),
            "half_ok": self.half_ok.tolist(), "fell": self.fell.tolist(), "unstable": self.unstable,
            "forces": np.round(self.forces, 3).tolist(), "records": self.records.tolist(),
            "outcomes": list(OUTCOMES),
            # what the page's reason needs (metric.explain's decisions, in app.js reasonOf)
            "translation": None if self.translation is None else self.translation.tolist(),
            "rotation": None if self.rotation is None else self.rotation.tolist(),
            "contacts_end": None if self.contacts_end is None else self.contacts_end.tolist(),
            "held": {"m": HELD_M, "rad": HELD_RAD},
            "stopped_early": self.stopped_early,
            "extra": self.extra_columns(),
            "candidates": {"id": self.ids, "mode": self.modes, "width": np.round(self.widths, 6).tolist(),
                           "saved_outcome": self.saved, "candidate_outcome": cand_out,
                           "off_centring_mm": opt(self.off_centring_mm, 4),
                           "robust": [None] * len(self.ids) if self.survived is None
                           else [None if x < 0 else bool(x) for x in self.survived],
                           "file_label": [None] * len(self.ids) if self.file_labels is None
                           else [None if x < 0 else bool(x) for x in self.file_labels],
                           "confirmed": [self.confirmation[i].get("confirmed") if i in self.confirmation else None
                                         for i in self.ids],
                           "why_not": [self.confirmation[i].get("why_not") if i in self.confirmation else None
                                       for i in self.ids]},
        }


def _opt(a: np.ndarray | None, i: int) -> float | None:
    return None if a is None or not np.isfinite(a[i]) else round(float(a[i]), 4)


def _opt_bool(a: np.ndarray | None, i: int) -> bool | None:
    return None if a is None or a[i] < 0 else bool(a[i])


def _per_grasp(f: Path, ids: Sequence[str]) -> tuple[np.ndarray | None, np.ndarray | None]:
    """Off-centring [mm] and survival per candidate from ``<run>/eval/per_grasp.json`` (written by
    ``pbss eval``); a discovered grasp's id is its candidate's with ``d`` appended."""
    try:
        doc = json.loads((f / "eval" / "per_grasp.json").read_text())
        objs = list(doc["objects"].values())
    except (OSError, ValueError, KeyError, AttributeError):
        return None, None
    mine = [o for o in objs if Path(str(o.get("folder", ""))).resolve() == f.resolve()] or (objs if len(objs) == 1 else [])
    if not mine:
        return None, None
    o = mine[0]
    oc = o.get("off_centring_mm") or {}
    off = np.array([oc.get(i) if oc.get(i) is not None else oc.get(i + "d") for i in ids], dtype=float)
    rob = o.get("robustness")
    if not rob:
        return off, None
    table = rob.get("in_hand") or rob.get("held") or {}
    surv = np.array([-1 if i not in table else int(all(table[i])) for i in ids], np.int8)
    return off, surv


def _file_labels(f: Path, run: RunRecord, ids: Sequence[str], saved: Sequence[str]) -> np.ndarray | None:
    """A validated run's own labels per candidate (1 success, 0 failure, -1 unknown) from
    ``agreement.json``: its ``labels``, or for a file written before them, PBSS's saved outcome
    flipped where it is listed as a disagreement (unknown for unstable trials)."""
    if (run.source or {}).get("kind") != "validate":
        return None
    try:
        a = json.loads((f / "agreement.json").read_text())
        by = a.get("labels")
        if not isinstance(by, dict):
            differ = {str(r["id"]): r["file"] == "success" for r in a.get("disagreements", [])}
            by = {i: differ.get(i, o == "good") for i, o in zip(ids, saved, strict=True)
                  if i in differ or o not in ("", "unstable")}
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return None
    return np.array([-1 if i not in by else int(bool(by[i])) for i in ids], np.int8)


def _metric_json(m: MetricConfig) -> dict[str, float]:
    return {k: float(getattr(m, k)) for k in ("pos_th", "rot_th", "w_t", "w_r", "threshold", "discovered_threshold")}


def _movement_rows(poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(tm, rm) of (m, n, 7) poses, each row as :func:`pbss_engine.metric.movement` computes it."""
    m, n = poses.shape[:2]
    if n < 2:
        return np.zeros(m), np.zeros(m)
    dp = np.linalg.norm(np.diff(poses[:, :, :3], axis=1), axis=2)
    q = poses[:, :, 3:7]
    dots = np.sum(q[:, 1:] * q[:, :-1], axis=2)
    return np.ascontiguousarray(dp).mean(axis=1), np.ascontiguousarray(1.0 - dots**2).mean(axis=1)


class LazyCandidates(Mapping[str, Any]):
    """A run's candidates by id from the raw ``candidates.json`` records, each made a
    :class:`pbss_engine.sampling.Candidate` only when asked for (10,000 of them take seconds)."""

    def __init__(self, raw: Sequence[dict[str, Any]]) -> None:
        self._raw = {str(r["id"]): r for r in raw}
        self._made: dict[str, Any] = {}

    def __getitem__(self, cid: str) -> Any:
        if cid not in self._made:
            from pbss_engine.sampling import Candidate

            self._made[cid] = Candidate.from_json(self._raw[cid])
        return self._made[cid]

    def __contains__(self, cid: object) -> bool:
        return cid in self._raw

    def __iter__(self) -> Iterator[str]:
        return iter(self._raw)

    def __len__(self) -> int:
        return len(self._raw)


def _raw_candidates(f: Path) -> list[dict[str, Any]]:
    """``candidates.json``'s records (id, mode, width, poses) as parsed JSON, checked for the keys
    the app reads."""
    try:
        return candidate_records(f / "candidates.json")
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise InputError(f"run '{f.name}' is damaged: candidates.json cannot be read ({type(e).__name__}: {e})") from None


def index_run(folder: Path) -> RunIndex:
    """Index a finished run folder; a damaged one raises :class:`InputError` naming what is wrong."""

    f = Path(folder)
    if not (f / "run.json").is_file():
        if (f / "parts" / "progress.json").is_file():
            raise InputError(f"run '{f.name}' is still being written: its trials appear when it ends")
        raise InputError(f"'{f.name}' is not a finished PBSS run (no run.json)")
    try:
        run = read_run_record(f)
        cfg = run.run_config()
    except (OSError, ValueError, KeyError, TypeError, PbssError) as e:
        raise InputError(f"run '{f.name}' is damaged: run.json cannot be read ({type(e).__name__}: {e})") from None
    p = f / "trajectories.npz"
    if not p.is_file():
        raise InputError(f"run '{f.name}' is damaged: trajectories.npz is missing: re-run it with --force")
    try:
        a = trajectory_arrays(p, ("candidate_id", "gravity_id", "fell", "rec_offsets", "poses", "forces", "unstable",
                                  "contacts"), optional=("contacts",))
        unstable = [str(u) for u in a["unstable"]]
        contacts = a.get("contacts")
    except (OSError, ValueError, KeyError, EOFError) as e:
        raise InputError(f"run '{f.name}' is damaged: trajectories.npz cannot be read ({type(e).__name__}: {e})") from None
    tid = [str(x) for x in a["candidate_id"]]
    # results.json has each candidate's id, mode, width and saved outcome in candidate order: the
    # table needs nothing else from candidates.json (read only for a replay)
    saved: dict[str, str] = {}
    links: dict[str, dict[str, Any]] = {}
    cands: list[dict[str, Any]] = []
    res: ResultsFile | None = None
    try:
        res = read_results(f / "results.json")
        cands = [{"id": c.id, "mode": c.mode, "width": c.width} for c in res.candidates]
        saved = res.outcomes
        links = {c.id: dict(c.row["confirmation"]) for c in res.candidates if c.confirmation is not None}
    except InputError:
        pass
    known = {c["id"] for c in cands}
    if not cands or any(t not in known for t in tid):
        cands = _raw_candidates(f)
    pos = {str(c["id"]): i for i, c in enumerate(cands)}
    keep = [i for i, t in enumerate(tid) if t in pos]
    order = sorted(keep, key=lambda i: (pos[tid[i]], int(a["gravity_id"][i])))
    # candidates with no trial (unstable before the release is still a trial) are not rows
    used = sorted({pos[tid[i]] for i in order})
    remap = {c: k for k, c in enumerate(used)}
    n = len(order)
    tm, rm, tm2, rm2 = (np.zeros(n) for _ in range(4))
    half_ok = np.zeros(n, bool)
    forces = np.zeros((n, 3))
    records = np.zeros(n, np.int64)
    rec = a["rec_offsets"]
    lengths = np.array([rec[i + 1] - rec[i] for i in order], np.int64)
    starts = np.array([rec[i] for i in order], np.int64)
    records[:] = lengths
    # trials of equal length at once: a reduction along the last (contiguous) axis sums each row as
    # the 1-D call in pbss_engine.metric.movement does, so the terms are bit-identical (tested)
    for n_rec in np.unique(lengths):
        rows = np.nonzero(lengths == n_rec)[0]
        if n_rec == 0:
            continue
        take = starts[rows][:, None] + np.arange(n_rec)[None, :]
        poses = a["poses"][take]  # (m, n, 7)
        fr = a["forces"][take].astype(float)
        forces[rows] = fr.mean(axis=1)
        tm[rows], rm[rows] = _movement_rows(poses)
        h0 = (n_rec - 1) // 2
        if n_rec - h0 >= 2:
            half_ok[rows] = True
            tm2[rows], rm2[rows] = _movement_rows(np.ascontiguousarray(poses[:, h0:]))
    moved: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
    if contacts is not None:  # the numbers metric.explain decides on, computed by explain itself
        ex = [explain(a["poses"][s0:s0 + m], contacts[s0:s0 + m], Outcome.BAD) for s0, m in zip(starts, lengths, strict=True)]
        moved = (np.array([e.translation for e in ex], float), np.array([e.rotation for e in ex], float),
                 np.array([e.contacts_end for e in ex], np.int64).reshape(-1, 3))
    report = None
    try:
        report = json.loads((f / "eval" / "report.json").read_text())
    except (OSError, ValueError):
        pass
    ids = [str(cands[c]["id"]) for c in used]
    off, surv = _per_grasp(f, ids)
    saved_ids = [saved.get(i, "") for i in ids]
    extra = _extra_metrics(res, [(tid[i], int(a["gravity_id"][i])) for i in order])
    return RunIndex(
        folder=f, run=run, metric=cfg.metric, off_centring_mm=off, survived=surv,
        file_labels=_file_labels(f, run, ids, saved_ids),
        ids=ids, modes=[str(cands[c]["mode"]) for c in used],
        widths=np.array([float(cands[c]["width"]) for c in used], float),
        cand=np.array([remap[pos[tid[i]]] for i in order], np.int64),
        gravity=np.array([int(a["gravity_id"][i]) for i in order], np.int64),
        fell=np.array([bool(a["fell"][i]) for i in order], bool),
        unstable=[unstable[i] for i in order], tm=tm, rm=rm, tm2=tm2, rm2=rm2, half_ok=half_ok,
        forces=forces, records=records, saved=saved_ids, eval_report=report,
        translation=None if moved is None else moved[0], rotation=None if moved is None else moved[1],
        contacts_end=None if moved is None else moved[2], confirmation={i: links[i] for i in ids if i in links},
        extra=extra, nrecord=cfg.trial.nrecord,
    )


def _extra_metrics(res: ResultsFile | None, trials: Sequence[tuple[str, int]]) -> list[MetricColumn]:
    """Per trial (candidate id, gravity id), the extra metrics results.json saved (its
    ``extra_metrics`` says which, with units): no registry needed, so a run's metrics show in an
    app that lacks the package that computed them."""
    if res is None or not res.extra_metrics:
        return []
    per: dict[tuple[str, int], Any] = {}
    try:
        for c in res.candidates:
            for g in c.row.get("per_gravity", []):
                per[(c.id, int(g.get("gravity_id", -1)))] = g.get("metrics")
        return columns_from_json(res.extra_metrics, [per.get(t) for t in trials])
    except (TypeError, ValueError, AttributeError):
        return []  # a hand-edited results.json: the table shows without them


# -- one trial's replay --------------------------------------------------------------------------


class ReplaySource:
    """A run's scene, trial protocol and saved states, loaded once, to serve trials one at a time."""

    def __init__(self, index: RunIndex) -> None:
        from pbss_engine.trials.scene import load_scene
        from pbss_viz.replay import StateReplayer

        self.index = index
        f = index.folder
        cfg = index.run.run_config()
        self.cfg = cfg
        xml = Path(index.run.scene_xml)
        xml = xml if xml.is_absolute() else f / xml
        if not xml.is_file():
            raise InputError(f"the scene of run '{f.name}' is missing ({xml.name}): re-run it with --force")
        self.scene = load_scene(xml.resolve())
        self.replayer = StateReplayer(self.scene, cfg.trial)
        self.candidates = LazyCandidates(_raw_candidates(f))
        self._z = trajectory_arrays(f / "trajectories.npz", TRAJECTORY_KEYS)
        self._where = {(str(c), int(g)): i for i, (c, g) in enumerate(zip(self._z["candidate_id"],
                                                                           self._z["gravity_id"], strict=True))}
        from pbss_viz.geometry import VISUAL_GROUPS, viewed_bodies

        self.bodies = viewed_bodies(self.scene.model)
        self._groups = VISUAL_GROUPS
        self._lock = threading.Lock()

    def scene_json(self) -> dict[str, Any]:
        """Every drawn geom as a mesh in its body's frame (vertices [m], faces, colour)."""
        from pbss_viz.geometry import scene_meshes

        m = self.scene.model
        names = [m.body(b).name for b in self.bodies]
        meshes = []
        for g in scene_meshes(m, groups=self._groups):
            meshes.append({"body": names.index(g.body), "name": g.name, "object": g.body == "object",
                           "vertices": np.round(g.vertices.astype(float), 6).ravel().tolist(),
                           "faces": g.faces.astype(int).ravel().tolist(), "rgba": list(g.rgba)})
        t = self.cfg.trial
        return {"bodies": names, "meshes": meshes, "gravity": [list(map(float, g)) for g in t.gravity],
                "phases": {"close": t.close_steps, "lift": t.lift_steps, "hold": t.hold_steps},
                "timestep": float(m.opt.timestep), "qpos_every": t.qpos_every}

    def trial(self, candidate_id: str, gravity_id: int) -> dict[str, Any]:
        """One trial's frames (body poses, phase, contact points and forces) and its plots."""
        import mujoco

        from pbss_engine.io.trajectories import trajectory_at
        from pbss_engine.metric import score_poses
        from pbss_viz.replay import TrialView, interval_movement, running_scores

        i = self._where.get((candidate_id, gravity_id))
        cand = self.candidates.get(candidate_id)
        if i is None or cand is None:
            raise NotFound(f"no trial '{candidate_id}/g{gravity_id}' in this run: the trials table lists them")
        traj = trajectory_at(self._z, i, where=f"{self.index.folder / 'trajectories.npz'}")
        metric = self.index.metric
        score = score_poses(traj.poses, traj.fell, metric, unstable=bool(traj.unstable))
        view = TrialView(cand, traj, score)
        t = self.cfg.trial
        frames = []
        with self._lock:
            d = mujoco.MjData(self.scene.model)
            for k in range(len(traj.qpos)):
                d.qpos[:] = traj.qpos[k]
                mujoco.mj_kinematics(self.scene.model, d)
                poses = np.concatenate([d.xpos[self.bodies], d.xquat[self.bodies]], axis=1)
                pts, normals, forces = self.replayer.object_contacts(view, k)
                step = k * t.qpos_every
                phase = ("close" if step < t.close_steps else "release" if step == t.close_steps
                         else "lift" if step <= t.close_steps + t.lift_steps else "hold")
                frames.append({"t": float(traj.qpos_times[k]), "step": step, "phase": phase,
                               "poses": np.round(poses, 6).ravel().tolist(),
                               "contacts": np.round(pts, 6).ravel().tolist(),
                               "forces": np.round(normals * forces[:, None], 4).ravel().tolist()})
        dp, dq = interval_movement(traj.poses)
        return {
            "id": candidate_id, "gravity_id": gravity_id, "key": view.key, "mode": cand.mode,
            "outcome": score.outcome.value, "score": score.score, "frames": frames,
            "gravity": list(map(float, t.gravity[gravity_id])) if gravity_id < len(t.gravity) else [0, 0, -1],
            "records": {"t": traj.times.tolist(), "score": running_scores(traj.poses, traj.fell, metric).tolist(),
                        "dp": dp.tolist(), "dq": dq.tolist(), "forces": np.round(traj.forces, 4).tolist()},
            "metric": _metric_json(metric), "unstable": traj.unstable,
        }


# -- caches --------------------------------------------------------------------------------------


class Runs:
    """The app's state: the run list, and each opened run's index and replay source (cached by the
    modification time of its ``run.json``)."""

    def __init__(self, roots: Roots) -> None:
        self.roots = roots
        self.listing = RunList(roots)
        self._index: dict[Path, tuple[float, RunIndex]] = {}
        self._replay: dict[Path, tuple[float, ReplaySource]] = {}
        self._locks: dict[Path, threading.Lock] = {}
        self._lock = threading.Lock()

    def _lock_for(self, f: Path) -> threading.Lock:
        with self._lock:
            return self._locks.setdefault(f, threading.Lock())

    def index(self, name: str) -> RunIndex:
        f = self.roots.resolve(name)
        if not _is_run(f):
            raise NotFound(f"no run '{name}' here: GET /api/runs lists the runs")
        stamp = _mtime(f / "run.json")
        with self._lock_for(f):
            hit = self._index.get(f)
            if hit and hit[0] == stamp:
                return hit[1]
            idx = index_run(f)
            self._index[f] = (stamp, idx)
            return idx

    def replay(self, name: str) -> ReplaySource:
        idx = self.index(name)
        f = idx.folder
        stamp = _mtime(f / "run.json")
        with self._lock_for(f):
            hit = self._replay.get(f)
            if hit and hit[0] == stamp:
                return hit[1]
            try:
                src = ReplaySource(idx)
            except (OSError, ValueError, KeyError, EOFError) as e:
                raise InputError(f"run '{f.name}' cannot be replayed ({type(e).__name__}: {e})") from None
            while len(self._replay) >= 3:  # saved states are the big part: keep a few runs
                self._replay.pop(next(iter(self._replay)))
            self._replay[f] = (stamp, src)
            return src

    def prefetch(self, name: str) -> None:
        """Load a run's replay source in the background (the first click on a trial is then fast)."""
        def go() -> None:
            try:
                self.replay(name)
            except PbssError:
                pass

        threading.Thread(target=go, name="pbss-app-prefetch", daemon=True).start()


def compare(a: RunIndex, b: RunIndex, name_a: str, name_b: str) -> dict[str, Any]:
    """Two runs side by side: counts and the candidates (by id) whose outcome differs."""
    la, lb = a.relabel(a.metric), b.relabel(b.metric)
    oa = dict(zip(a.ids, a.candidate_outcomes(la), strict=True))
    ob = dict(zip(b.ids, b.candidate_outcomes(lb), strict=True))

    def counts(o: dict[str, str]) -> dict[str, int]:
        c = {k: 0 for k in OUTCOMES}
        for v in o.values():
            c[v] += 1
        return c

    common = [i for i in a.ids if i in ob]
    differ = [{"id": i, "a": oa[i], "b": ob[i]} for i in common if oa[i] != ob[i]]
    return {"a": {"run": name_a, "counts": counts(oa), "candidates": len(oa), "gripper": a.run.gripper.name,
                  "object": Path(a.run.object.path).name},
            "b": {"run": name_b, "counts": counts(ob), "candidates": len(ob), "gripper": b.run.gripper.name,
                  "object": Path(b.run.object.path).name},
            "common": len(common), "only_a": len(oa) - len(common), "only_b": len(ob) - len(common),
            "differ": differ}


def save_config(idx: RunIndex, metric: MetricConfig) -> Path:
    """Write the run's config with ``metric`` as ``<run>/app/config.json`` (loads with ``--config``)."""
    from pbss_engine.config import save_config as dumps
    from pbss_engine.fileio import atomic_write_bytes

    cfg = idx.run.run_config()
    out = idx.folder / "app" / "config.json"
    out.parent.mkdir(exist_ok=True)
    atomic_write_bytes(out, dumps(replace(cfg, metric=metric)).encode())
    return out


def apply_metric(idx: RunIndex, metric: MetricConfig) -> dict[str, Any]:
    """Write the re-labelled dataset as ``pbss rescore`` does (``<run>/rescored/``)."""
    from pbss_engine.orchestration.run_folder import rescore_run

    results, changes, seconds = rescore_run(idx.folder, metric, write=True)
    return {"written": [str(idx.folder / "rescored" / n) for n in ("results.json", "grasps.xml")],
            "changes": changes, "seconds": seconds, "candidates": len(results)}

