"""The public Python API: run an object, open a run or a dataset, read grasps as arrays, rescore.

    import pbss_engine as pbss

    run = pbss.run("mug.obj", gripper="franka_hand", out="recordings/mug", samples=200)
    run.grasps.gripper_in_object      # (n, 4, 4) float: g_ref in the object frame [m]
    strict = run.rescore(pos_th=0.0005)  # new labels from the saved trajectories, no simulation
    data = pbss.open_dataset("datasets/egad")  # a `pbss batch` folder: data["A0"] is a Run

Everything here reads and writes the same folders as the command line (``pbss run``, ``pbss batch``,
``pbss rescore``): a run made by one opens in the other. Poses follow the README's frame
conventions: positions in metres, quaternions wxyz, ``g_ref`` the gripper frame (origin at the
closed pad midpoint, +Z from the fingertips to the palm, fingers closing along ±Y).
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from pbss_engine.errors import ConfigError, InputError
from pbss_engine.io.grasps import read_grasps_npz
from pbss_engine.io.results import read_results
from pbss_engine.io.run_record import read_run_record
from pbss_engine.metric import MetricConfig
from pbss_engine.orchestration.run_folder import (
    CandidateResult,
    LoadedRun,
    count_outcomes,
    grasp_set,
    load_run,
    rescore_run,
)
from pbss_engine.orchestration.stages import run_pipeline
from pbss_engine.progress import Progress, ProgressReporter
from pbss_engine.transforms import Pose, mat_to_quat

__all__ = ["Dataset", "Grasps", "Run", "open_dataset", "open_run", "run"]

FloatArray = npt.NDArray[np.float64]
StrArray = npt.NDArray[np.str_]
Frame = Literal["gripper_in_object", "object_in_gripper"]

# keyword options of run() named as the command line's flags, and the config key each sets
OPTION_ALIASES = {
    "samples": "sampler.num_samples",
    "orientations": "sampler.num_orientations",
    "grasp_mode": "sampler.grasp_mode",
    "material": "physics.material",
    "gravity": "trial.gravity",
    "fit": "fit_to_gripper",
}
CONFIG_SECTIONS = ("sampler", "physics", "decomposition", "trial", "metric")


@dataclass(frozen=True, eq=False, repr=False)
class Grasps:
    """n grasps as arrays, one row per grasp, in the order of the run's files.

    id: (n,) str, the candidate's id ("d" appended for a discovered grasp's settled pose).
    outcome: (n,) str, "good" or "discovered" for a run's dataset; for its attempts also "bad",
        "fall" or "unstable".
    mode: (n,) str, "outer" (pads close on the outside) or "inner" (pads open inside a hole).
    score: (n,) float in [0, 1], the movement score S (a discovered grasp: its settled half).
    width: (n,) float [m], the object's extent between the pads along the closing axis.
    gripper_in_object: (n, 4, 4) float, ``g_ref`` in the object's mesh frame (what a robot
        executes), positions in metres.
    object_in_gripper: (n, 4, 4) float, its inverse (what a trial places).

    Index it with a slice, an integer array, a boolean mask or one integer for a Grasps of those
    rows, e.g. ``run.grasps[run.grasps.score > 0.95]``; ``run.grasps[0]`` is a Grasps of one.
    """

    id: StrArray
    outcome: StrArray
    mode: StrArray
    score: FloatArray
    width: FloatArray
    gripper_in_object: FloatArray
    object_in_gripper: FloatArray

    def __len__(self) -> int:
        return len(self.id)

    def __repr__(self) -> str:
        kinds, counts = np.unique(self.outcome, return_counts=True)
        return f"Grasps(n={len(self)}: " + ", ".join(f"{k} {c}" for k, c in zip(kinds, counts, strict=True)) + ")"

    def __getitem__(self, index: int | slice | npt.ArrayLike) -> Grasps:
        """The grasps selected by a slice, an integer array, a boolean mask, or one index (n = 1)."""
        sel = index if isinstance(index, slice) else np.asarray(index)
        if isinstance(sel, np.ndarray) and sel.ndim == 0:  # one row: keep the (1, ...) shapes
            sel = sel.reshape(1)
        return Grasps(*(getattr(self, f)[sel] for f in _GRASP_FIELDS))

    def pos_quat(self, frame: Frame = "gripper_in_object") -> FloatArray:
        """(n, 7) float: position [m] and unit quaternion wxyz of ``frame`` for every grasp."""
        if frame not in ("gripper_in_object", "object_in_gripper"):
            raise ConfigError(f"frame must be 'gripper_in_object' or 'object_in_gripper', got {frame!r}")
        t = getattr(self, frame)
        if not len(t):
            return np.zeros((0, 7))
        return np.concatenate([t[:, :3, 3], mat_to_quat(t[:, :3, :3])], axis=1)

    @staticmethod
    def from_rows(rows: Sequence[tuple[str, str, str, float, float, Pose]]) -> Grasps:
        """From (id, outcome, mode, score, width [m], object_in_gripper) rows."""
        n = len(rows)
        return Grasps(
            id=np.array([r[0] for r in rows], dtype=str),
            outcome=np.array([r[1] for r in rows], dtype=str),
            mode=np.array([r[2] for r in rows], dtype=str),
            score=np.array([r[3] for r in rows], dtype=float),
            width=np.array([r[4] for r in rows], dtype=float),
            gripper_in_object=np.array([r[5].inverse().as_matrix() for r in rows]).reshape(n, 4, 4),
            object_in_gripper=np.array([r[5].as_matrix() for r in rows]).reshape(n, 4, 4),
        )


_GRASP_FIELDS = ("id", "outcome", "mode", "score", "width", "gripper_in_object", "object_in_gripper")


def _dataset_grasps(results: Sequence[CandidateResult], run: Mapping[str, Any]) -> Grasps:
    gs = grasp_set(results, obj=run["object"]["path"], scale=run["object"]["scale"], gripper=run["gripper"]["name"])
    return Grasps.from_rows([(g.id, g.kind.value, g.mode, g.score, g.width, g.object_in_gripper) for g in gs.grasps])


def _attempts(results: Sequence[CandidateResult]) -> Grasps:
    return Grasps.from_rows([(r.candidate_id, r.outcome.value, r.mode, r.score, r.width, r.object_in_gripper)
                             for r in results])


@dataclass(frozen=True, eq=False)
class Run:
    """A finished run folder (``pbss run --out``, or one object of a ``pbss batch`` dataset).

    grasps: the dataset, as ``grasps.xml`` holds it: every good grasp at the pose it was tried and
        every discovered grasp at the pose it settled in.
    attempts: every candidate at the pose it was tried, with its outcome (negatives included).
    counts: candidates per outcome, {"fall", "bad", "good", "discovered", "unstable"}.
    metric: the thresholds these labels were made under.
    object: the mesh file; scale: file units → metres; gripper: the gripper's name.
    info: ``run.json`` as a dict (config, versions, timings per stage [s], scene).
    """

    folder: Path
    object: Path
    scale: float
    gripper: str
    metric: MetricConfig
    counts: dict[str, int]
    grasps: Grasps
    attempts: Grasps
    info: dict[str, Any] = field(repr=False)
    _loaded: LoadedRun | None = field(default=None, repr=False)

    def rescore(
        self,
        *,
        pos_th: float | None = None,
        rot_th: float | None = None,
        w_t: float | None = None,
        w_r: float | None = None,
        threshold: float | None = None,
        discovered_threshold: float | None = None,
        write: bool = False,
    ) -> Run:
        """The same run re-labelled under other thresholds, from its saved trajectories (no simulation).

        pos_th: mean movement per record interval that scores St = 0 [m] (default: this run's, 1 mm).
        rot_th: mean 1 − (q·q′)² per record interval that scores Sr = 0 (default 1e-4 ≈ 1.15°).
        w_t, w_r: weights of St and Sr in S, summing to 1 (default 0.5 each).
        threshold: S at or above which a grasp is good, in [0, 1] (default 0.9).
        discovered_threshold: the second half's S at or above which a grasp that is not good is
            discovered, in [threshold, 1] (default 0.95).
        write: also save ``rescored/results.json`` and ``rescored/grasps.xml`` in the run folder
            (as ``pbss rescore`` does); otherwise nothing is written.

        Unset thresholds keep this run's. Raises ConfigError for a value out of range.
        """
        given = {"pos_th": pos_th, "rot_th": rot_th, "w_t": w_t, "w_r": w_r, "threshold": threshold,
                 "discovered_threshold": discovered_threshold}
        kw: dict[str, Any] = {k: float(v) for k, v in given.items() if v is not None}
        metric = replace(self.metric, **kw)
        loaded = self._loaded or load_run(self.folder)
        results, _, _ = rescore_run(loaded, metric, write=write)
        return replace(self, metric=metric, counts=count_outcomes(results), grasps=_dataset_grasps(results, self.info),
                       attempts=_attempts(results), _loaded=loaded)

    @property
    def scene_xml(self) -> Path:
        """The run's own copy of its MuJoCo scene (MJCF), to load with ``mujoco.MjModel.from_xml_path``."""
        return (self._loaded or load_run(self.folder)).scene_xml


def open_run(folder: str | os.PathLike[str]) -> Run:
    """A finished run folder, read back (``run.json``, ``grasps.npz``, ``results.json``).

    Raises InputError when ``folder`` is not a finished PBSS run. Reading is cheap (no
    trajectories are loaded until ``rescore`` needs them).
    """
    f = Path(folder)
    record = read_run_record(f)
    info = record.to_json()
    saved = read_results(f / "results.json")
    metric = saved.metric
    attempts = Grasps.from_rows([(c.id, c.outcome.value, c.mode, c.score, c.width, c.object_in_gripper)
                                 for c in saved.candidates])
    z = read_grasps_npz(f / "grasps.npz")
    grasps = Grasps(id=z.id, outcome=z.kind, mode=z.mode, score=z.score, width=z.width,
                    gripper_in_object=z.gripper_in_object, object_in_gripper=z.object_in_gripper)
    return Run(folder=f, object=Path(record.object.path), scale=record.object.scale,
               gripper=record.gripper.name, metric=metric, counts=dict(saved.counts),
               grasps=grasps, attempts=attempts, info=info)


def _overrides(options: Mapping[str, Any]) -> dict[str, Any]:
    over: dict[str, Any] = {}
    for key, value in options.items():
        if key in CONFIG_SECTIONS and isinstance(value, Mapping):
            over.update({f"{key}.{k}": v for k, v in value.items()})
        else:
            over[OPTION_ALIASES.get(key, key)] = value
    return over


def run(
    object: str | os.PathLike[str],
    *,
    gripper: str = "franka_hand",
    out: str | os.PathLike[str] | None = None,
    config: str | os.PathLike[str] | None = None,
    cache: str | os.PathLike[str] | None = None,
    force: bool = False,
    progress: Progress | None = None,
    **options: Any,
) -> Run:
    """Sample, simulate and score one object (what ``pbss run`` does); returns the finished run.

    object: a mesh file (OBJ, STL, PLY, OFF or GLB); units are inferred (a largest extent above 2
        units is millimetres) unless ``scale`` is given.
    gripper: a built-in name (``pbss grippers``), an MJCF path, or ``menagerie:<robot>``.
    out: the run folder (default ``recordings/<object>-<gripper>``); an unfinished run there resumes.
    config: a JSON config file; ``options`` override it.
    cache: the CoACD and scene cache (default ``$PBSS_CACHE`` or ``~/.cache/pbss``).
    force: overwrite a finished run, or one with another config, in ``out``.
    progress: called as ``progress(done, total, counts, elapsed_s)`` after every simulated unit
        (:class:`pbss_engine.progress.ProgressReporter`: the run's reporter).
    options: any key of the JSON config (docs/formats.md, config.json): top-level ones as they are (``scale``
        [file units → m], ``seed``, ``max_candidates``, ``bodies``, ``workers``, ...), a section as a
        dict (``sampler={"num_samples": 100}``, ``metric={"pos_th": 5e-4}``), and the command line's
        names ``samples``, ``orientations``, ``grasp_mode``, ``material``, ``gravity`` and ``fit``.

    Raises a PbssError subclass (MeshError, GripperError, ConfigError, ...) naming any bad input
    before anything is simulated; the run's files are the command line's, in ``out``.
    """
    from pbss_engine.config import load_config
    from pbss_engine.gripper.registry import is_mjcf_path

    over = _overrides(options)
    over["object"] = str(Path(object).absolute())
    over["gripper"] = str(Path(gripper).absolute()) if is_mjcf_path(gripper) else gripper
    if out is not None:
        over["out"] = str(out)
    cfg = load_config(Path(config) if config is not None else None, over)
    if cfg.mode == "interactive":
        raise ConfigError("mode 'interactive' needs the browser inspector: use `pbss run --mode interactive`")
    summary = run_pipeline(cfg, out=Path(out) if out is not None else None,
                           cache_dir=Path(cache) if cache is not None else None, force=force,
                           reporter=None if progress is None else ProgressReporter(progress))
    return open_run(summary.out)


@dataclass(frozen=True, eq=False)
class Dataset:
    """A ``pbss batch`` folder: one run folder per object, ``dataset.json`` and the grasp table.

    names: the objects whose run finished with at least one grasp, in the dataset's order.
    failed: every other object's name → why (unreadable, CoACD failed, no grasp held, ...).
    info: ``dataset.json`` as a dict.

    ``dataset[name]`` opens that object's Run; iterating yields the Runs of ``names``.
    """

    folder: Path
    names: tuple[str, ...]
    failed: dict[str, str]
    info: dict[str, Any] = field(repr=False)

    def __len__(self) -> int:
        return len(self.names)

    def __iter__(self) -> Iterator[Run]:
        return (self[name] for name in self.names)

    def __getitem__(self, name: str) -> Run:
        if name not in self.names:
            why = f"it failed: {self.failed[name]}" if name in self.failed else "no such object"
            raise InputError(f"dataset '{self.folder}' has no run for '{name}' ({why}); objects: "
                             + ", ".join(self.names[:10]) + (" ..." if len(self.names) > 10 else ""))
        return open_run(self.folder / name)

    def table(self) -> dict[str, npt.NDArray[Any]]:
        """Every attempt of every object as columns (n,), the rows of ``grasps.csv``.

        object, grasp_id, kind, mode: str; object_in_gripper: int, 1 for a grasp in the dataset and
        0 for a rejected attempt (ACRONYM's label); score: float in [0, 1]; width: float [m];
        pos_x, pos_y, pos_z [m] and quat_w, quat_x, quat_y, quat_z: the gripper (``g_ref``) in
        the object's frame.
        """
        from pbss_engine.io.grasps import TABLE_COLUMNS, read_grasps_h5, table_rows

        rows: list[tuple[object, ...]] = []
        for o in self.info["objects"]:
            h5 = self.folder / o["folder"] / "grasps.h5"
            if h5.exists():
                rows.extend(table_rows(o["name"], read_grasps_h5(h5)))
        kinds = {"object_in_gripper": int, "score": float, "width": float}
        out: dict[str, npt.NDArray[Any]] = {}
        for i, col in enumerate(TABLE_COLUMNS):
            kind = kinds.get(col, float if col.startswith(("pos_", "quat_")) else str)
            out[col] = np.array([r[i] for r in rows], dtype=kind)
        return out


def open_dataset(folder: str | os.PathLike[str]) -> Dataset:
    """A ``pbss batch --out`` folder, read back from its ``dataset.json``.

    Raises InputError when ``folder`` holds no finished dataset.
    """
    from pbss_engine.orchestration.batch import INDEX

    f = Path(folder)
    if not (f / INDEX).is_file():
        raise InputError(f"'{f}' is not a PBSS dataset (no {INDEX}): give the --out folder of `pbss batch`")
    info = json.loads((f / INDEX).read_text())
    names = tuple(o["name"] for o in info["objects"] if o["status"] == "done")
    failed = {o["name"]: o["error"] for o in info["objects"] if o["status"] != "done"}
    return Dataset(folder=f, names=names, failed=failed, info=info)
