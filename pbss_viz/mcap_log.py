"""A run as MCAP with Foxglove schemas, so the file opens in Foxglove (and in rerun).

Channels (log time = the ``replay`` time line of :mod:`pbss_viz.rerun_log`: trials end to end)::

    /tf              foxglove.FrameTransform   world → object, world → gripper/<link>, per saved frame
    /scene           foxglove.SceneUpdate      static meshes: one entity per body (frame-locked)
    /trial/label     foxglove.SceneUpdate      a text over the object: trial, outcome, score (outcome colour)
    /contacts        foxglove.SceneUpdate      contact points and normal-force arrows (rebuilt, approximate)
    /metric/pose     foxglove.PoseInFrame      the recorded poses the metric scores, in gripper/g_ref
    /metric/score    JSON                      per recorded pose: running score, movement terms, the trial's
                                               outcome and entity, and the thresholds (plotted as lines)
    /trial/forces    JSON                      per recorded pose: per-finger normal force [N] and contact count
    /trial/outcome   JSON                      at each trial's end: outcome, score, St, Sr, tm, rm, colour, entity
    /log             foxglove.Log              at each trial's end: one line named trials/<outcome>/<id>/g<k>;
                                               INFO for good and discovered, WARNING for bad and fall,
                                               ERROR for unstable (a failed grasp is a result, not an error)
    /run/summary     JSON                      once: outcome counts, score histogram, metric thresholds

Beside ``run.mcap`` goes ``run.layout.json``, a Foxglove layout (Layouts → Import from file): the 3D
scene following the gripper, plots of score, translation, rotation (one series per outcome, in its
colour, with legends, and each threshold as a grey line) and finger forces, the outcome log, the
current trial's outcome and the thresholds. :func:`foxglove_layout` builds it.

Quaternions are converted to Foxglove's xyzw at the edge (:func:`pbss_engine.transforms.wxyz_to_xyzw`).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from pbss_engine.config import RunConfig, to_jsonable
from pbss_engine.errors import MissingDependencyError
from pbss_engine.io.results import CandidateResult, count_outcomes
from pbss_engine.metric import MetricConfig, Outcome
from pbss_engine.orchestration.run_folder import RunSummary
from pbss_engine.sampling import Candidate
from pbss_engine.transforms import wxyz_to_xyzw
from pbss_engine.trials.runner import Trajectory
from pbss_engine.trials.scene import Scene
from pbss_viz.geometry import HULL_GROUP, body_poses, scene_meshes, viewed_bodies
from pbss_viz.palette import outcome_hex, outcome_rgb
from pbss_viz.replay import RunReplay, StateReplayer, TrialView, interval_movement, running_scores
from pbss_viz.rerun_log import FINGERS, FORCE_SCALE, HIST_BINS, OUTCOME_ORDER, THRESHOLD_LINES, trial_path

TOPICS = ("/tf", "/scene", "/trial/label", "/contacts", "/metric/pose", "/metric/score", "/trial/forces",
          "/trial/outcome", "/log", "/run/summary")
LAYOUT_SUFFIX = ".layout.json"  # run.mcap → run.layout.json

_NUM = {"type": "number"}
_STR = {"type": "string"}
_INT = {"type": "integer"}


def _schema(props: dict[str, Any]) -> dict[str, Any]:
    return {"type": "object", "properties": props}


SCHEMAS: dict[str, dict[str, Any]] = {
    "/metric/score": _schema({"trial": _STR, "candidate_id": _STR, "gravity_id": _INT, "sim_time": _NUM,
                              "score": _NUM, "translation": _NUM, "rotation": _NUM, "outcome": _STR, "entity": _STR,
                              **{k: _NUM for k in THRESHOLD_LINES}}),
    "/trial/forces": _schema({"trial": _STR, "sim_time": _NUM, **{f"force_{f}": _NUM for f in FINGERS},
                              **{f"contacts_{f}": _INT for f in FINGERS}}),
    "/trial/outcome": _schema({"trial": _STR, "candidate_id": _STR, "gravity_id": _INT, "mode": _STR,
                               "outcome": _STR, "score": _NUM, "st": _NUM, "sr": _NUM, "tm": _NUM, "rm": _NUM,
                               "second_half": _NUM, "fell": {"type": "boolean"}, "unstable": _STR, "color": _STR,
                               "entity": _STR}),
    "/run/summary": _schema({"counts": {"type": "object"}, "score_histogram": {"type": "object"},
                             "metric": {"type": "object"}, "trials": _INT}),
}


SCHEMA_NAMES = {"/metric/score": "pbss.MetricScore", "/trial/forces": "pbss.TrialForces",
                "/trial/outcome": "pbss.TrialOutcome", "/run/summary": "pbss.RunSummary"}


def _fox() -> tuple[Any, Any, Any]:
    try:
        import foxglove
        from foxglove import channels, messages
    except ImportError as e:  # pragma: no cover
        raise MissingDependencyError("foxglove-sdk", "MCAP logging") from e
    return foxglove, channels, messages


def _ns(t: float) -> int:
    return round(t * 1e9)


class McapLogger:
    """Writes scenes and trials to one MCAP file (its own foxglove Context: no global state)."""

    def __init__(self, path: Path | str, metric: MetricConfig, *, gap: float = 0.25, contacts: bool = True) -> None:
        fox, ch, self.M = _fox()
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.ctx = fox.Context()
        self.writer = fox.open_mcap(str(self.path), allow_overwrite=True, context=self.ctx)
        self.metric = metric
        self.gap = gap
        self.contacts = contacts
        self.offset = 0.0
        self.trials_logged = 0
        self.scores: list[float] = []
        self.tf = ch.FrameTransformChannel("/tf", context=self.ctx)
        self.scene_ch = ch.SceneUpdateChannel("/scene", context=self.ctx)
        self.label_ch = ch.SceneUpdateChannel("/trial/label", context=self.ctx)
        self.contact_ch = ch.SceneUpdateChannel("/contacts", context=self.ctx)
        self.pose_ch = ch.PoseInFrameChannel("/metric/pose", context=self.ctx)
        self.log_ch = ch.LogChannel("/log", context=self.ctx)
        self.json = {
            t: fox.Channel(t, schema=fox.Schema(name=SCHEMA_NAMES[t], encoding="jsonschema", data=json.dumps(s).encode()),
                           message_encoding="json", context=self.ctx)
            for t, s in SCHEMAS.items()
        }
        self._scene: Scene | None = None
        self._replayer: StateReplayer | None = None
        self._bodies: list[int] = []

    # -- helpers ------------------------------------------------------------------------------

    def _stamp(self, t: float) -> Any:
        n = _ns(t)
        return self.M.Timestamp(n // 1_000_000_000, n % 1_000_000_000)

    def _vq(self, p: ArrayLike, q_wxyz: ArrayLike) -> tuple[Any, Any]:
        M = self.M
        p = np.asarray(p, float)
        x, y, z, w = wxyz_to_xyzw(np.asarray(q_wxyz, float))
        return (M.Vector3(x=float(p[0]), y=float(p[1]), z=float(p[2])),
                M.Quaternion(x=float(x), y=float(y), z=float(z), w=float(w)))

    def _pose(self, p: ArrayLike, q_wxyz: ArrayLike) -> Any:
        v, q = self._vq(p, q_wxyz)
        return self.M.Pose(position=v, orientation=q)

    def _color(self, rgb: ArrayLike, a: float = 1.0) -> Any:
        c = np.asarray(rgb, float)
        return self.M.Color(r=float(c[0]), g=float(c[1]), b=float(c[2]), a=float(a))

    # -- static -------------------------------------------------------------------------------

    def log_scene(self, scene: Scene, trial_cfg: Any) -> None:
        M = self.M
        self._scene = scene
        self._replayer = StateReplayer(scene, trial_cfg)
        self._bodies = viewed_bodies(scene.model)
        entities: dict[str, list[Any]] = {}
        for g in scene_meshes(scene.model):
            eid = "object_hulls" if g.group == HULL_GROUP else g.body
            tri = M.TriangleListPrimitive(
                pose=self._pose((0, 0, 0), (1, 0, 0, 0)),
                points=[M.Point3(x=float(v[0]), y=float(v[1]), z=float(v[2])) for v in g.vertices],
                indices=[int(i) for i in g.faces.ravel()],
                color=self._color(g.rgba[:3], 0.35 if g.group == HULL_GROUP else g.rgba[3]),
            )
            entities.setdefault(eid, []).append((g.body, tri))
        ents = []
        for eid, prims in entities.items():
            ents.append(M.SceneEntity(timestamp=self._stamp(0.0), frame_id=prims[0][0], id=eid, frame_locked=True,
                                      triangles=[p for _, p in prims]))
        self.scene_ch.log(M.SceneUpdate(entities=ents), log_time=0)

    # -- per trial ----------------------------------------------------------------------------

    def log_trial(self, trial: TrialView) -> None:
        assert self._scene is not None and self._replayer is not None, "log_scene first"
        M = self.M
        t = trial.trajectory
        t0 = self.offset
        rgb = np.asarray(outcome_rgb(trial.outcome), float) / 255
        model = self._scene.model
        duration = float(t.qpos_times[-1]) if len(t.qpos) else (float(t.times[-1]) if len(t.times) else 0.0)
        s = trial.score
        entity = trial_path(trial.key, trial.outcome)
        label = M.SceneUpdate(entities=[M.SceneEntity(
            timestamp=self._stamp(t0), frame_id="object", id="label", frame_locked=True,
            metadata=[M.KeyValuePair(key="entity", value=entity), M.KeyValuePair(key="outcome", value=trial.outcome.value)],
            texts=[M.TextPrimitive(pose=self._pose((0, 0, 0.06), (1, 0, 0, 0)), billboard=True, font_size=14.0,
                                   scale_invariant=True, color=self._color(rgb),
                                   text=f"{trial.key} {trial.outcome.value} {s.score:.3f}")],
        )])
        self.label_ch.log(label, log_time=_ns(t0))
        if len(t.qpos):
            poses = body_poses(model, self._replayer.data, t.qpos, self._bodies)
            for k, qt in enumerate(t.qpos_times):
                tt = t0 + float(qt)
                for j, b in enumerate(self._bodies):
                    v, q = self._vq(poses[k, j, :3], poses[k, j, 3:])
                    self.tf.log(M.FrameTransform(timestamp=self._stamp(tt), parent_frame_id="world",
                                                 child_frame_id=model.body(b).name, translation=v, rotation=q),
                                log_time=_ns(tt))
                if self.contacts:
                    self._log_contacts(trial, k, tt)
        run = running_scores(t.poses, t.fell, self.metric)
        dp, dq = interval_movement(t.poses)
        lines = {k: float(getattr(self.metric, k)) for k in THRESHOLD_LINES}
        for i, st in enumerate(t.times):
            tt = t0 + float(st)
            self.pose_ch.log(M.PoseInFrame(timestamp=self._stamp(tt), frame_id="gripper/g_ref",
                                           pose=self._pose(t.poses[i, :3], t.poses[i, 3:7])), log_time=_ns(tt))
            self.json["/metric/score"].log({"trial": trial.key, "candidate_id": trial.candidate.id,
                                            "gravity_id": t.gravity_id, "sim_time": float(st), "score": float(run[i]),
                                            "translation": float(dp[i]), "rotation": float(dq[i]),
                                            "outcome": trial.outcome.value, "entity": entity, **lines},
                                           log_time=_ns(tt))
            self.json["/trial/forces"].log({"trial": trial.key, "sim_time": float(st),
                                            **{f"force_{f}": float(t.forces[i, j]) for j, f in enumerate(FINGERS)},
                                            **{f"contacts_{f}": int(t.contacts[i, j]) for j, f in enumerate(FINGERS)}},
                                           log_time=_ns(tt))
        t_end = t0 + (float(t.times[-1]) if len(t.times) else duration)
        r, g, b = outcome_rgb(trial.outcome)
        self.json["/trial/outcome"].log({
            "trial": trial.key, "candidate_id": trial.candidate.id, "gravity_id": t.gravity_id,
            "mode": trial.candidate.mode, "outcome": trial.outcome.value, "score": s.score, "st": s.st, "sr": s.sr,
            "tm": s.tm, "rm": s.rm, "second_half": s.second_half, "fell": t.fell, "unstable": t.unstable,
            "color": f"#{r:02x}{g:02x}{b:02x}", "entity": entity,
        }, log_time=_ns(t_end))
        why = f" ({t.unstable})" if t.unstable else " (fell)" if t.fell else ""
        self.log_ch.log(M.Log(timestamp=self._stamp(t_end), level=getattr(M.LogLevel, LOG_LEVELS[trial.outcome]),
                              name=entity,
                              message=f"{trial.key} {trial.outcome.value}{why}: score {s.score:.3f} (St {s.st:.3f}, "
                                      f"Sr {s.sr:.3f}, tm {s.tm * 1000:.3f} mm, rm {s.rm:.2e})"),
                        log_time=_ns(t_end))
        self.scores.append(s.score)
        self.trials_logged += 1
        self.offset = t0 + duration + self.gap

    def _log_contacts(self, trial: TrialView, k: int, tt: float) -> None:
        M = self.M
        assert self._replayer is not None
        pts, normals, forces = self._replayer.object_contacts(trial, k)
        magenta = self._color((1.0, 0.0, 1.0))
        arrows, spheres = [], []
        for p, n, f in zip(pts, normals, forces, strict=True):
            arrows.append(M.ArrowPrimitive(pose=self._pose(p, _quat_x_to(n)), shaft_length=float(f * FORCE_SCALE),
                                           shaft_diameter=0.0015, head_length=0.004, head_diameter=0.003,
                                           color=magenta))
            spheres.append(M.SpherePrimitive(pose=self._pose(p, (1, 0, 0, 0)), size=M.Vector3(x=0.004, y=0.004, z=0.004),
                                             color=magenta))
        self.contact_ch.log(M.SceneUpdate(entities=[M.SceneEntity(timestamp=self._stamp(tt), frame_id="world",
                                                                  id="contacts", arrows=arrows, spheres=spheres)]),
                            log_time=_ns(tt))

    def log_summary(self, counts: dict[str, int]) -> None:
        hist, edges = np.histogram(np.asarray(self.scores, float), bins=HIST_BINS, range=(0.0, 1.0))
        self.json["/run/summary"].log({
            "counts": counts, "trials": self.trials_logged,
            "score_histogram": {"edges": edges.tolist(), "counts": hist.tolist()},
            "metric": to_jsonable(self.metric),
        }, log_time=_ns(self.offset))

    def close(self) -> None:
        self.writer.close()


# a trial's outcome as a foxglove.LogLevel name: a failed grasp is a result, not an error
LOG_LEVELS = {Outcome.GOOD: "Info", Outcome.DISCOVERED: "Info", Outcome.BAD: "Warning", Outcome.FALL: "Warning",
              Outcome.UNSTABLE: "Error"}


def _quat_x_to(n: np.ndarray) -> np.ndarray:
    """wxyz quaternion turning +X onto unit vector ``n`` (Foxglove arrows point along +X)."""
    x = np.array([1.0, 0.0, 0.0])
    n = np.asarray(n, float) / max(1e-12, float(np.linalg.norm(n)))
    c = float(np.dot(x, n))
    if c < -1 + 1e-9:
        return np.array([0.0, 0.0, 0.0, 1.0])
    axis = np.cross(x, n)
    q = np.array([1.0 + c, *axis])
    return q / np.linalg.norm(q)


def layout_path(mcap: Path | str) -> Path:
    """The Foxglove layout written beside an MCAP file: ``run.mcap`` → ``run.layout.json``."""
    p = Path(mcap)
    return p.with_name(p.stem + LAYOUT_SUFFIX)


def _plot(title: str, series: list[tuple[str, str, str]]) -> dict[str, Any]:
    return {"foxglovePanelTitle": title, "xAxisVal": "timestamp", "showLegend": True, "legendDisplay": "floating",
            "showXAxisLabels": True, "showYAxisLabels": True, "isSynced": True,
            "paths": [{"value": path, "label": label, "color": color, "enabled": True, "timestampMethod": "receiveTime",
                       "showLine": True} for path, label, color in series]}


def foxglove_layout(metric: MetricConfig) -> dict[str, Any]:
    """A Foxglove layout for a PBSS MCAP: the 3D scene (camera following the gripper, a grid on the
    world's z = 0 as the floor), plots with legends and threshold lines, the outcome log, the
    current trial's outcome and the thresholds (``metric`` names them in the plot titles)."""
    grey = "#5a5a5a"
    outcomes = [Outcome(o) for o in OUTCOME_ORDER]

    def per_outcome(field: str) -> list[tuple[str, str, str]]:
        return [(f'/metric/score{{outcome=="{o.value}"}}.{field}', o.value, outcome_hex(o)) for o in outcomes]

    def line(name: str, label: str) -> tuple[str, str, str]:
        return (f"/metric/score.{name}", label, grey)

    m = metric
    panels: dict[str, Any] = {
        "3D!pbss": {
            "followTf": "gripper/g_ref", "followMode": "follow-position",
            "cameraState": {"distance": 0.45, "perspective": True, "phi": 65.0, "thetaOffset": 45.0,
                            "target": [0.0, 0.0, 0.0], "targetOffset": [0.0, 0.0, 0.0],
                            "targetOrientation": [0.0, 0.0, 0.0, 1.0], "fovy": 45.0, "near": 0.01, "far": 50.0},
            "scene": {"enableStats": False},
            "layers": {"grid": {"layerId": "foxglove.Grid", "visible": True, "frameLocked": True, "label": "floor",
                                "instanceId": "grid", "frameId": "world", "size": 2, "divisions": 40, "lineWidth": 1,
                                "color": "#248eff40", "position": [0, 0, 0], "rotation": [0, 0, 0]}},
            "topics": {"/scene": {"visible": True}, "/trial/label": {"visible": True}, "/contacts": {"visible": True},
                       "/metric/pose": {"visible": False}},
        },
        "Plot!score": _plot(f"score (threshold {m.threshold:g}, discovered {m.discovered_threshold:g})",
                            per_outcome("score") + [line("threshold", f"threshold {m.threshold:g}"),
                                                    line("discovered_threshold",
                                                         f"discovered_threshold {m.discovered_threshold:g}")]),
        "Plot!translation": _plot(f"translation per interval [m] (pos_th {m.pos_th * 1000:g} mm)",
                                  per_outcome("translation") + [line("pos_th", f"pos_th {m.pos_th * 1000:g} mm")]),
        "Plot!rotation": _plot(f"rotation per interval, 1 - (q·q')² (rot_th {m.rot_th:g})",
                               per_outcome("rotation") + [line("rot_th", f"rot_th {m.rot_th:g}")]),
        "Plot!forces": _plot("finger forces [N]", [(f"/trial/forces.force_{f}", f, c) for f, c in
                                                   zip(FINGERS, ("#1f77b4", "#ff7f0e", "#7f7f7f"), strict=True)]),
        "RosOut!pbss": {"searchTerms": [], "minLogLevel": 1, "topicToRender": "/log"},
        "RawMessages!outcome": {"topicPath": "/trial/outcome", "diffEnabled": False, "diffMethod": "custom",
                                "diffTopicPath": "", "showFullMessageForDiff": False, "expansion": "all"},
        "RawMessages!thresholds": {"topicPath": "/run/summary.metric", "diffEnabled": False, "diffMethod": "custom",
                                   "diffTopicPath": "", "showFullMessageForDiff": False, "expansion": "all"},
    }
    left = {"direction": "column", "splitPercentage": 60, "first": "3D!pbss",
            "second": {"direction": "row", "splitPercentage": 50, "first": "RosOut!pbss",
                       "second": {"direction": "column", "splitPercentage": 55, "first": "RawMessages!outcome",
                                  "second": "RawMessages!thresholds"}}}
    right = {"direction": "column", "splitPercentage": 25, "first": "Plot!score",
             "second": {"direction": "column", "splitPercentage": 33, "first": "Plot!translation",
                        "second": {"direction": "column", "splitPercentage": 50, "first": "Plot!rotation",
                                   "second": "Plot!forces"}}}
    return {"configById": panels, "layout": {"direction": "row", "splitPercentage": 55, "first": left, "second": right},
            "globalVariables": {}, "userNodes": {}, "playbackConfig": {"speed": 1.0}}


def write_layout(mcap: Path | str, metric: MetricConfig) -> Path:
    """Write :func:`foxglove_layout` beside ``mcap`` (see :func:`layout_path`)."""
    out = layout_path(mcap)
    out.write_text(json.dumps(foxglove_layout(metric), indent=1) + "\n")
    return out


def write_mcap(replay: RunReplay, path: Path | str, trials: Sequence[TrialView] | None = None, *,
               contacts: bool = True) -> Path:
    """Write a saved run (or some of its trials) to ``path``."""
    trials = replay.trials if trials is None else trials
    log = McapLogger(path, replay.metric, contacts=contacts)
    try:
        log.log_scene(replay.scene, replay.config.trial)
        for t in trials:
            log.log_trial(t)
        log.log_summary(count_outcomes(replay.results))
    finally:
        log.close()
    write_layout(path, replay.metric)
    return Path(path)


class McapObserver:
    """A :class:`pbss_engine.orchestration.run_folder.RunObserver` writing the run to an MCAP file as it goes."""

    def __init__(self, path: Path | str, *, contacts: bool = True) -> None:
        self.path = Path(path)
        self.contacts = contacts
        self.log: McapLogger | None = None

    def on_start(self, scene: Scene, candidates: Sequence[Candidate], cfg: RunConfig) -> None:
        self.log = McapLogger(self.path, cfg.metric, contacts=self.contacts)
        self.log.log_scene(scene, cfg.trial)

    def on_trial(self, candidate: Candidate, trajectories: Sequence[Trajectory], result: CandidateResult) -> None:
        assert self.log is not None
        for t in sorted(trajectories, key=lambda t: t.gravity_id):
            self.log.log_trial(TrialView(candidate, t, result.scores[t.gravity_id]))

    def on_end(self, summary: RunSummary) -> None:
        assert self.log is not None
        self.log.log_summary(summary.counts)
        self.log.close()
        write_layout(self.path, self.log.metric)
