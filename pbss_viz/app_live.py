"""Live mode in ``pbss app``: a run's candidates simulated again at wall-clock pace, shown in the page.

The session is :class:`pbss_viz.interactive.InteractiveSession` (the same physics, controls and
scoring as ``pbss interactive``) with a view that keeps only the latest state instead of sending
meshcat commands: the page polls ``GET /api/live/<id>`` (body poses, contact points and forces,
step, phase, the controller's status and the finished trials) and drives it with
``POST /api/live/<id>/control`` (pause, resume, step, skip, jump, speed, quit). A session starts
paused, so nothing runs before the page shows it. One state at a time: memory stays constant
however long it runs.

Every candidate whose trials all ran to their end is saved as it finishes into a new run folder
beside the source run (``<run>-live-<n>``, written by :class:`pbss_engine.orchestration.run_folder.RunFolder` as
``pbss run`` writes one: resumable parts while the session runs, the dataset and ``run.json`` when
it stops), so the session appears in the runs list, live, and then as a finished run. Skipped
candidates are not saved; a session that finished none leaves no folder.
"""

from __future__ import annotations

import shutil
import threading
import time
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from pbss_engine.errors import InputError
from pbss_engine.trials.runner import TrialConfig
from pbss_viz.palette import outcome_hex


class LiveView:
    """The latest state of a live trial: world poses of the drawn bodies and the object's contacts."""

    def __init__(self, model: mujoco.MjModel, bodies: Sequence[int], object_body: int, trial: TrialConfig) -> None:
        self.model = model
        self.bodies = list(bodies)
        self.object_body = object_body
        self.trial = trial
        self.seq = 0
        self._state: dict[str, Any] = {}
        self._colour: str = outcome_hex(None)
        self._lock = threading.Lock()
        self._f6 = np.zeros(6)

    def pose(self, d: mujoco.MjData) -> None:
        m = self.model
        poses = np.concatenate([d.xpos[self.bodies], d.xquat[self.bodies]], axis=1)
        pts, fs = [], []
        for i in range(d.ncon):
            c = d.contact[i]
            b1, b2 = int(m.geom_bodyid[c.geom1]), int(m.geom_bodyid[c.geom2])
            if self.object_body not in (b1, b2) or c.exclude != 0:
                continue
            mujoco.mj_contactForce(m, d, i, self._f6)
            n = np.array(c.frame[:3]) * (-1.0 if b1 == self.object_body else 1.0)  # gripper → object
            pts.append(np.array(c.pos))
            fs.append(n * max(0.0, float(self._f6[0])))
        with self._lock:
            self.seq += 1
            self._state = {"seq": self.seq, "t": float(d.time), "poses": np.round(poses, 6).ravel().tolist(),
                           "contacts": np.round(np.array(pts), 6).ravel().tolist() if pts else [],
                           "forces": np.round(np.array(fs), 4).ravel().tolist() if fs else []}

    def colour(self, rgb: tuple[int, int, int] | None) -> None:
        with self._lock:
            self._colour = outcome_hex(None) if rgb is None else "#{:02x}{:02x}{:02x}".format(*rgb)

    def snapshot(self) -> dict[str, Any]:
        with self._lock:
            return {**self._state, "colour": self._colour}


class LiveSession:
    """A session over candidates of a finished run, in a daemon thread, paused until resumed."""

    def __init__(self, sid: str, run: str, source: Any, candidate_ids: Sequence[str] | None, *,
                 speed: float = 1.0, save_to: Path | None = None) -> None:
        from pbss_viz.interactive import Controller, InteractiveSession

        cands = source.candidates
        ids = list(candidate_ids) if candidate_ids else list(cands)
        missing = [i for i in ids if i not in cands]
        if missing:
            raise InputError(f"no candidate '{missing[0]}' in run '{run}'")
        if not ids:
            raise InputError(f"run '{run}' has no candidates to run live")
        if not 0.01 <= speed <= 100:
            raise InputError(f"speed must lie in [0.01, 100], got {speed}")
        self.id = sid
        self.run = run
        self.trial = source.cfg.trial
        self.view = LiveView(source.scene.model, source.bodies, source.scene.ids.object_body, self.trial)
        self.controller = Controller(ids, paused=True, speed=speed)
        chosen = [cands[i] for i in ids]
        self.session = InteractiveSession(source.scene, self.trial, source.index.metric, chosen,
                                          self.controller, view=self.view,  # type: ignore[arg-type]
                                          backend=source.cfg.physics_backend)
        self.error: str | None = None
        self.finished = False
        self.saved = 0
        self.save_to = save_to
        self.save_name: str | None = None  # the saved run's name in the app (set by the server)
        self._folder: Any = None
        self._trajs: list[Any] = []
        self._t0 = time.perf_counter()
        if save_to is not None:
            self._start_folder(source, chosen, save_to)
            self.session.on_candidate = self._keep
        self._thread = threading.Thread(target=self._go, name=f"pbss-app-live-{sid}", daemon=True)
        self._thread.start()

    def _start_folder(self, source: Any, candidates: Sequence[Any], out: Path) -> None:
        """A run folder for the session: the source run's config, object, gripper and scene copy."""
        from pbss_engine.io.run_record import RunRecord
        from pbss_engine.orchestration.run_folder import Prepared, RunFolder

        run: RunRecord = source.index.run
        cfg = replace(run.run_config(), out=str(out), mode="interactive")
        scene_dir = source.index.folder / "scene"
        prep = Prepared(
            cfg=cfg, candidates=tuple(candidates), obj=run.object, gripper=run.gripper,
            scene_xml=str(source.scene.xml_path), scene=run.scene,
            scene_files={p.name: p.read_bytes() for p in sorted(scene_dir.iterdir()) if p.is_file()},
            timings={k: run.timings_s.get(k, 0.0) for k in ("sampling", "scene", "decomposition")},
        )
        self._prep = prep
        self._folder = RunFolder(out, cfg)
        self._folder.start(prep)

    def _keep(self, candidate: Any, trajs: list[Any]) -> None:
        if any(t.candidate_id == candidate.id for t in self._trajs):  # run again after a jump: keep the first
            return
        self._folder.save_part(trajs)
        self._trajs.extend(trajs)
        self.saved += 1

    def _finish(self) -> None:
        if self._folder is None or self.save_to is None:
            return
        if not self._trajs:
            shutil.rmtree(self.save_to, ignore_errors=True)  # nothing finished: no empty run left behind
            return
        self._folder.finish(self._prep, self._trajs, simulation_s=time.perf_counter() - self._t0, workers=1,
                            resumed=0, t_start=self._t0)

    def _go(self) -> None:
        try:
            self.session.run(linger=600.0)
            self._finish()
        except Exception as e:  # a bug: the session ends, the server keeps serving
            self.error = f"internal error: {type(e).__name__}: {e}"
        finally:
            self.finished = True

    def state(self) -> dict[str, Any]:
        s = self.controller.snapshot()
        s.pop("candidates", None)  # the page polls ~30 times a second: not the whole id list each time
        step = int(s.get("step") or 0)
        t = self.trial
        phase = ("close" if step < t.close_steps else "release" if step == t.close_steps
                 else "lift" if step <= t.close_steps + t.lift_steps else "hold")
        g = int(s.get("gravity_id") or 0)
        return {"id": self.id, "run": self.run, **s, "phase": phase, "frame": self.view.snapshot(),
                "saved": self.saved, "saving_to": self.save_name,
                "gravity": list(map(float, t.gravity[g])) if g < len(t.gravity) else [0.0, 0.0, -1.0],
                "finished": self.finished, "error": self.error}

    def control(self, body: dict[str, Any]) -> None:
        try:
            self.controller.control(str(body.get("action", "")), steps=int(body.get("steps", 1)),
                                    candidate_id=body.get("id"),
                                    speed=float(body["speed"]) if "speed" in body else None)
        except (TypeError, ValueError) as e:
            raise InputError(f"bad control {body}: {e}") from None

    def close(self) -> None:
        self.controller.control("quit")

    def join(self, timeout: float) -> None:
        self._thread.join(timeout)
