"""What the node does with a checked request, through the same Python API as ``pbss run`` and
``pbss validate`` (no ROS here, so it is testable and reusable on its own).

Every request gets its own run folder under the node's root, named by the request's content (the
mesh bytes, the gripper, every run option), so the same request again finds its finished run and
answers from it (``cached``), and a cancelled one resumes from its saved batches.
"""

from __future__ import annotations

import hashlib
import json
import threading
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pbss_engine.config import RunConfig, load_config
from pbss_engine.gripper.registry import Gripper, load_gripper
from pbss_engine.io.grasps import read_grasps_npz
from pbss_engine.io.results import read_results
from pbss_engine.io.run_record import read_run_record
from pbss_engine.orchestration.run_folder import config_digest
from pbss_engine.progress import NULL_TASK, Reporter, Task
from pbss_ros.protocol import Job, pose_json


@dataclass(frozen=True)
class Reply:
    """A finished job: the reply payload (without status) and what the topics show."""

    payload: dict[str, Any]
    run_dir: Path
    gripper: Gripper
    object_path: Path
    scale: float


# stage, trials done, trials in all, outcome counts, what the stage does
Feedback = Callable[[str, int, int, dict[str, int], str], None]


class _TrialsFeedback:
    def __init__(self, owner: FeedbackReporter, what: str, total: float | None) -> None:
        self.owner, self.what = owner, what
        owner.trials = (0, int(total or 0), {})
        self.started = False

    def update(self, done: float, *, info: str = "", counts: Mapping[str, int] | None = None) -> None:
        self.owner.trials = (int(done), self.owner.trials[1], dict(counts or {}))
        if not self.started:  # the first update only says where the task starts (a resumed run's trials)
            self.started = True
            return
        self.owner.send("simulating", *self.owner.trials, self.what)

    def close(self) -> None:
        return


class FeedbackReporter:
    """A job's progress as action feedback: the :class:`~pbss_engine.progress.Reporter` a job runs
    with. Each stage's start is one ``preparing`` message (``finishing`` after the simulation), the
    simulation (the task counting ``trials``) one ``simulating`` message after every unit; every
    message carries the trials done so far, of how many, and their outcome counts."""

    def __init__(self, send: Feedback) -> None:
        self.send = send
        self.trials: tuple[int, int, dict[str, int]] = (0, 0, {})
        self._simulated = False

    def task(self, what: str, *, total: float | None = None, unit: str = "") -> Task:
        if unit == "trials":
            self._simulated = True
            return _TrialsFeedback(self, what, total)
        self.send("finishing" if self._simulated else "preparing", *self.trials, what)
        return NULL_TASK

    def note(self, text: str) -> None:
        return


def _file_digest(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16]


class JobRunner:
    """Runs jobs one at a time in folders under ``root``; ``cache_dir`` is the CoACD cache."""

    def __init__(self, root: Path, *, cache_dir: Path | None = None) -> None:
        self.root = Path(root)
        self.cache_dir = cache_dir
        self._grippers: dict[str, Gripper] = {}

    def gripper_ref(self, job: Job) -> str:
        """The gripper as a run config names it: the jaw built from dimensions becomes an MJCF file."""
        if isinstance(job.gripper, dict):
            from pbss_engine.gripper.parallel_jaw import JawDimensions, write_parallel_jaw

            return str(write_parallel_jaw(JawDimensions(**job.gripper), self.root / "grippers"))
        return job.gripper

    def _gripper(self, ref: str) -> Gripper:
        if ref not in self._grippers:
            self._grippers[ref] = load_gripper(ref)
        return self._grippers[ref]

    def config(self, job: Job) -> RunConfig:
        return load_config(None, {"object": str(job.object_path), "gripper": self.gripper_ref(job), **job.overrides})

    def folder(self, job: Job, cfg: RunConfig) -> Path:
        """The run folder of a request: the same for the same mesh bytes, gripper and options."""
        parts = [config_digest(cfg), _file_digest(job.object_path), self._gripper(cfg.gripper).digest,
                 json.dumps(cfg.to_json()["metric"], sort_keys=True)]
        if job.kind == "validate_grasps":
            assert job.transforms is not None
            parts += [hashlib.sha256(np.ascontiguousarray(job.transforms, np.float64).tobytes()).hexdigest(),
                      job.mode, job.frame]
        key = hashlib.sha256("|".join(parts).encode()).hexdigest()[:12]
        name = "".join(c if c.isalnum() or c in "-_" else "_" for c in f"{job.object_path.stem}-{Path(cfg.gripper).stem}")
        sub = "runs" if job.kind == "generate_grasps" else "validate"
        return self.root / sub / f"{name}-{key}"

    def run(self, job: Job, *, reporter: Reporter | None = None, cancel: threading.Event | None = None) -> Reply:
        """Run (or find) the job's run; raises PbssError (Cancelled included) with the reply's line.
        reporter: told what each stage does (:class:`FeedbackReporter` for action feedback)."""
        cfg = self.config(job)
        out = self.folder(job, cfg)
        gripper = self._gripper(cfg.gripper)
        cached = (out / "run.json").is_file() and not job.force
        if not cached:
            if job.kind == "generate_grasps":
                from pbss_engine.orchestration.stages import run_pipeline

                run_pipeline(cfg, out=out, cache_dir=self.cache_dir, reporter=reporter, cancel=cancel,
                             force=job.force)
            else:
                from pbss_engine.orchestration.validate import validate_poses

                assert job.transforms is not None
                validate_poses(job.transforms, object_path=job.object_path, gripper=cfg.gripper, out=out,
                               frame=job.frame, cfg=cfg, reporter=reporter, force=job.force,
                               mode=job.mode,  # type: ignore[arg-type]
                               cache_dir=self.cache_dir, cancel=cancel, source={"via": "ros"})
        run = read_run_record(out)
        results = read_results(out / "results.json")
        payload: dict[str, Any] = {
            "run_dir": str(out.absolute()),
            "cached": cached,
            "counts": run.counts,
            "candidates": run.candidates,
            "trials": run.trials,
            "object": {"path": run.object.path, "scale": run.object.scale},
            "gripper": {"name": gripper.name, "source": gripper.source,
                        "max_opening_m": gripper.geometry.max_opening, "force_n": gripper.force_n},
        }
        if job.kind == "generate_grasps":
            payload.update(self._grasps(out, gripper, job.max_grasps))
        else:
            payload["results"] = [{"index": i, "id": c.id, "outcome": c.outcome.value, "score": c.score,
                                   "width": c.width, "mode": c.mode}
                                  for i, c in enumerate(results.candidates)]
        return Reply(payload, out, gripper, Path(run.object.path), run.object.scale)

    def _grasps(self, out: Path, gripper: Gripper, limit: int) -> dict[str, Any]:
        """The valid grasps, best score first: g_ref and each conventional frame of the gripper."""
        from pbss_engine.gripper.frames import from_gref, gripper_frames

        z = read_grasps_npz(out / "grasps.npz")
        order = np.argsort(-z.score, kind="stable")
        if limit:
            order = order[:limit]
        frames = gripper_frames(gripper)
        conventional = {name: from_gref(z.gripper_in_object[order], frames.get(name)) for name in frames.frames}
        grasps = []
        for k, i in enumerate(order):
            g: dict[str, Any] = {
                "id": str(z.id[i]), "outcome": str(z.kind[i]), "mode": str(z.mode[i]),
                "score": float(z.score[i]), "width": float(z.width[i]),
                "gripper_in_object": pose_json(z.gripper_in_object[i]),
                "object_in_gripper": pose_json(z.object_in_gripper[i]),
            }
            if conventional:
                g["gripper_in_object_frames"] = {n: pose_json(t[k]) for n, t in conventional.items()}
            grasps.append(g)
        return {"grasps_total": len(z.score), "grasps": grasps,
                "frames": {"object": "the mesh file's frame after scaling [m]", "gripper": "g_ref",
                           "conventional": {n: f.doc for n, f in frames.frames.items()}}}
