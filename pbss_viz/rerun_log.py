"""A run in rerun: static geometry once, every trial on the ``sim_time`` and ``replay`` time lines.

The library takes an explicit :class:`rerun.RecordingStream` (it never calls ``rr.init``). Entity
paths::

    world/                              right-handed, Z up, metres (static ViewCoordinates)
      object                            Transform3D: the object's world pose        [replay]
        visual                          Mesh3D (static); albedo = the trial's outcome colour [replay]
        hulls/hull_###                  Mesh3D of the convex hulls (static; hidden in the blueprint)
      gripper/<link>                    Transform3D per gripper body (g_ref, left_finger, …) [replay]
        <geom>                          Mesh3D (static)
      contacts                          Points3D: contacts on the object (rebuilt, see below) [replay]
        forces                          Arrows3D: normal force, FORCE_SCALE m per N         [replay]
    status                              TextDocument: the trial being replayed              [replay]
    trials/<outcome>/<candidate id>/g<gravity id>/   outcome: good, bad, fall, discovered, unstable
      object                            Transform3D: the recorded poses the metric scores, in g_ref
      movement/translation              Scalars: ‖p_i − p_{i−1}‖ [m] (compare metric.pos_th)
      movement/rotation                 Scalars: 1 − (q_i·q_{i−1})² (compare metric.rot_th)
      score                             Scalars: the running score; the last value is the final
      final_score                       Scalars: the final score, once, at the trial's end
      outcome                           TextLog at the trial's end (colour = outcome; level INFO for
                                        good and discovered, WARN for bad and fall, ERROR for unstable)
      forces/{left,right,palm}          Scalars: recorded normal contact force [N]
      contacts/{left,right,palm}        Scalars: recorded contact counts
    run/counts                          BarChart: candidates per outcome (fall, bad, good, discovered, unstable)
    run/score_histogram                 BarChart: trial scores in 20 bins over [0, 1]
    run/thresholds                      TextDocument: the metric the labels come from (a panel of the layout)
      pos_th, rot_th, threshold, discovered_threshold
                                        Scalars: each threshold as a flat line over every trial's time
                                        span, drawn in the movement and score plots

Every series is named (``<candidate id>/g<k>``, ``… translation``, ``… left``) and drawn in its
trial's outcome colour, and the plots show their legends, so a line in a plot names its trial.

Time lines: ``sim_time`` restarts at 0 for each trial (overlay trials); ``replay`` lays the trials
end to end (a gap of ``gap`` seconds between them) so playing it shows one trial after another in
the 3D view; ``trial`` numbers them. ``world/*`` is on ``replay`` only; ``trials/*`` on all three.

Contact points come from :meth:`StateReplayer.object_contacts`: saved positions with zero velocity
through ``mj_forward``; their forces are quasi-static approximations. The recorded per-finger
forces under ``trials/…/forces`` are the simulation's own.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pbss_engine.config import RunConfig, to_jsonable
from pbss_engine.io.results import CandidateResult, count_outcomes
from pbss_engine.metric import MetricConfig, Outcome
from pbss_engine.orchestration.run_folder import RunSummary
from pbss_engine.progress import Reporter, task
from pbss_engine.sampling import Candidate
from pbss_engine.transforms import wxyz_to_xyzw
from pbss_engine.trials.runner import Trajectory
from pbss_engine.trials.scene import Scene
from pbss_viz.geometry import HULL_GROUP, body_poses, scene_meshes, viewed_bodies
from pbss_viz.palette import NEUTRAL, outcome_rgb
from pbss_viz.replay import RunReplay, StateReplayer, TrialView, interval_movement, running_scores

FORCE_SCALE = 0.0005  # m of arrow per N of normal force
HIST_BINS = 20
FINGERS = ("left", "right", "palm")
OUTCOME_ORDER = ("fall", "bad", "good", "discovered", "unstable")
# a trial's outcome as a log level: a bad grasp is a result, not an error; an unstable simulation is one
LOG_LEVEL = {Outcome.GOOD: "INFO", Outcome.DISCOVERED: "INFO", Outcome.BAD: "WARN", Outcome.FALL: "WARN",
             Outcome.UNSTABLE: "ERROR"}
THRESHOLD_LINES = ("pos_th", "rot_th", "threshold", "discovered_threshold")
THRESHOLD_RGB = (90, 90, 90)
UNITS = {"pos_th": "m", "rot_th": "1 − (q·q′)² per interval", "w_t": "weight of St", "w_r": "weight of Sr",
         "threshold": "score for good", "discovered_threshold": "second-half score for discovered"}


def _rr() -> Any:
    try:
        import rerun as rr
    except ImportError as e:  # pragma: no cover - the viz extra is installed in tests
        from pbss_engine.errors import MissingDependencyError

        raise MissingDependencyError("rerun-sdk", "rerun logging") from e
    return rr


def trial_path(key: str, outcome: Outcome | str) -> str:
    """``trials/<outcome>/<candidate id>/g<gravity id>`` of a trial key."""
    return f"trials/{outcome.value if isinstance(outcome, Outcome) else outcome}/{key}"


def threshold_label(name: str, value: float) -> str:
    """A threshold line's legend entry, e.g. ``pos_th = 1 mm``."""
    if name == "pos_th":
        return f"pos_th = {value * 1000:g} mm"
    return f"{name} = {value:g}"


def body_path(model_body_name: str) -> str:
    return f"world/{model_body_name}"


def blueprint(paths: Sequence[str] = (), metric: MetricConfig | None = None) -> Any:
    """The layout the viewer opens on: the 3D replay, trial status and the thresholds on the left;
    score, movement and force plots (legends, threshold lines), outcome counts and the outcome log
    on the right; ``replay`` time. ``paths``: the trials' entity paths (:func:`trial_path`; none:
    every plot shows all of ``trials/``); ``metric``: thresholds named in the plot titles."""
    import rerun.blueprint as rrb

    def each(leaf: str) -> list[str]:
        return [f"+ /{p}/{leaf}" for p in paths] or ["+ /trials/**"]

    def line(name: str) -> list[str]:
        return [f"+ /run/thresholds/{name}"]

    def legend() -> Any:
        return rrb.PlotLegend(corner=rrb.Corner2D.RightTop, visible=True)

    m = metric
    pos = f" (pos_th {m.pos_th * 1000:g} mm)" if m else ""
    rot = f" (rot_th {m.rot_th:g})" if m else ""
    thr = f" (threshold {m.threshold:g}, discovered {m.discovered_threshold:g})" if m else ""

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial3DView(
                    name="scene",
                    origin="/world",
                    contents=["+ /world/**", "- /world/object/hulls/**"],
                    eye_controls=rrb.EyeControls3D(position=[0.22, -0.22, 0.62], look_target=[0.0, 0.0, 0.5],
                                                   eye_up=[0.0, 0.0, 1.0]),
                ),
                rrb.Horizontal(
                    rrb.TextDocumentView(name="trial", origin="/status"),
                    rrb.TextDocumentView(name="thresholds", origin="/run/thresholds", contents=["+ $origin"]),
                    column_shares=[3, 2],
                ),
                row_shares=[5, 2],
            ),
            rrb.Vertical(
                rrb.TimeSeriesView(name="score" + thr, origin="/",
                                   contents=each("score") + each("final_score") + line("threshold")
                                   + line("discovered_threshold"), plot_legend=legend()),
                rrb.TimeSeriesView(name="translation per interval [m]" + pos, origin="/",
                                   contents=each("movement/translation") + line("pos_th"), plot_legend=legend()),
                rrb.TimeSeriesView(name="rotation per interval" + rot, origin="/",
                                   contents=each("movement/rotation") + line("rot_th"), plot_legend=legend()),
                rrb.TimeSeriesView(name="finger forces [N]", origin="/", contents=each("forces/**"),
                                   plot_legend=legend()),
                rrb.Horizontal(
                    rrb.BarChartView(name="outcomes (fall, bad, good, discovered, unstable)", origin="/run/counts"),
                    rrb.BarChartView(name="score histogram", origin="/run/score_histogram"),
                ),
                rrb.TextLogView(name="outcomes", origin="/trials"),
                row_shares=[3, 2, 2, 2, 2, 2],
            ),
            column_shares=[3, 2],
        ),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(timeline="replay", play_state="paused"),
    )


@dataclass
class RerunLogger:
    """Logs scenes, trials and run summaries into ``rec`` (an explicit recording stream)."""

    rec: Any
    metric: MetricConfig
    gap: float = 0.25  # s of ``replay`` time between trials
    contacts: bool = True
    offset: float = 0.0
    trials_logged: int = 0
    _scene: Scene | None = field(default=None, repr=False)
    _replayer: StateReplayer | None = field(default=None, repr=False)
    _bodies: list[int] = field(default_factory=list, repr=False)
    _scores: list[float] = field(default_factory=list, repr=False)

    # -- static -----------------------------------------------------------------------------

    def log_scene(self, scene: Scene, trial_cfg: Any, *, paths: Sequence[str] = ()) -> None:
        """Static geometry (object visual mesh and hulls, gripper geoms), the blueprint for the
        trials at ``paths`` (:func:`trial_path`; none: all of ``trials/``)."""
        rr = _rr()
        self._scene = scene
        self._replayer = StateReplayer(scene, trial_cfg)
        self._bodies = viewed_bodies(scene.model)
        self.rec.send_blueprint(blueprint(paths, self.metric))
        self.rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        for g in scene_meshes(scene.model):
            if g.body == "object":
                path = "world/object/hulls/" + g.name if g.group == HULL_GROUP else "world/object/visual"
            else:
                path = f"{body_path(g.body)}/{g.name}"
            rgba = np.round(np.asarray(g.rgba) * 255).astype(np.uint8)
            if path == "world/object/visual":  # its colour changes per trial: static data would shadow that
                self.rec.log(path, rr.Mesh3D(vertex_positions=g.vertices, triangle_indices=g.faces), static=True)
                self.rec.set_time("replay", duration=0.0)
                self.rec.log(path, rr.Mesh3D.from_fields(albedo_factor=[*NEUTRAL, 255]))
                self.rec.reset_time()
                continue
            self.rec.log(
                path,
                rr.Mesh3D(vertex_positions=g.vertices, triangle_indices=g.faces, albedo_factor=rgba),
                static=True,
            )
        self.log_thresholds(self.metric)

    def log_thresholds(self, metric: MetricConfig) -> None:
        """The thresholds as a table (static) and the style of their lines in the plots."""
        rr = _rr()
        rows = "\n".join(f"| {k} | {v:g} | {UNITS.get(k, '')} |" for k, v in to_jsonable(metric).items())
        self.rec.log("run/thresholds", rr.TextDocument(
            f"| metric | value | unit / meaning |\n|---|---|---|\n{rows}\n\n"
            "good: score ≥ threshold; discovered: not good, second half ≥ discovered_threshold; "
            "fall: moved 4 cm; else bad", media_type="text/markdown"), static=True)
        for name in THRESHOLD_LINES:
            self.rec.log(f"run/thresholds/{name}",
                         rr.SeriesLines(colors=[THRESHOLD_RGB], names=[threshold_label(name, getattr(metric, name))],
                                        widths=[1.0]), static=True)

    def _log_threshold_lines(self, idx: list[Any]) -> None:
        rr = _rr()
        for name in THRESHOLD_LINES:
            v = float(getattr(self.metric, name))
            self.rec.send_columns(f"run/thresholds/{name}", indexes=idx, columns=rr.Scalars.columns(scalars=[v, v]))

    # -- per trial --------------------------------------------------------------------------

    def log_trial(self, trial: TrialView) -> None:
        """Everything of one trial, with ``send_columns``; advances the ``replay`` offset."""
        assert self._scene is not None and self._replayer is not None, "log_scene first"
        rr = _rr()
        t = trial.trajectory
        base = trial_path(trial.key, trial.outcome)
        colour = outcome_rgb(trial.outcome)
        index = self.trials_logged
        replay0 = self.offset

        # world: bodies, contacts, the object's colour, the status line (replay time)
        if len(t.qpos):
            qt = np.asarray(t.qpos_times, float)
            rt = rr.TimeColumn("replay", duration=replay0 + qt)
            poses = body_poses(self._scene.model, self._replayer.data, t.qpos, self._bodies)
            for j, b in enumerate(self._bodies):
                self.rec.send_columns(
                    body_path(self._scene.model.body(b).name),
                    indexes=[rt],
                    columns=rr.Transform3D.columns(translation=poses[:, j, :3], quaternion=wxyz_to_xyzw(poses[:, j, 3:])),
                )
            if self.contacts:
                self._log_contacts(trial, rt)
            self.rec.set_time("replay", duration=replay0)
            self.rec.set_time("trial", sequence=index)
            self.rec.log("world/object/visual", rr.Mesh3D.from_fields(albedo_factor=[*colour, 255]))
            s = trial.score
            self.rec.log(
                "status",
                rr.TextDocument(
                    f"**trial {index}: `{trial.candidate.id}` gravity {t.gravity_id} ({trial.candidate.mode})**  \n"
                    f"**{trial.outcome.value}**, score {s.score:.3f} (St {s.st:.3f}, Sr {s.sr:.3f}; "
                    f"tm {s.tm * 1000:.3f} mm, rm {s.rm:.2e}; second half {s.second_half:.3f})"
                    + (f"; unstable: {t.unstable}" if t.unstable else "; fell" if t.fell else ""),
                    media_type="text/markdown",
                ),
            )
            self.rec.reset_time()
            duration = float(qt[-1])
        else:
            duration = float(t.times[-1]) if len(t.times) else 0.0

        # trials/<key>: what the metric saw (sim time, replay time, trial number)
        if len(t.times):
            times = np.asarray(t.times, float)
            idx = [
                rr.TimeColumn("sim_time", duration=times),
                rr.TimeColumn("replay", duration=replay0 + times),
                rr.TimeColumn("trial", sequence=np.full(len(times), index)),
            ]
            self.rec.send_columns(
                f"{base}/object", indexes=idx,
                columns=rr.Transform3D.columns(translation=t.poses[:, :3], quaternion=wxyz_to_xyzw(t.poses[:, 3:7])),
            )
            dp, dq = interval_movement(t.poses)
            self.rec.send_columns(f"{base}/movement/translation", indexes=idx, columns=rr.Scalars.columns(scalars=dp))
            self.rec.send_columns(f"{base}/movement/rotation", indexes=idx, columns=rr.Scalars.columns(scalars=dq))
            run = running_scores(t.poses, t.fell, self.metric)
            self.rec.send_columns(f"{base}/score", indexes=idx, columns=rr.Scalars.columns(scalars=run))
            for i, name in enumerate(FINGERS):
                self.rec.send_columns(f"{base}/forces/{name}", indexes=idx,
                                      columns=rr.Scalars.columns(scalars=np.asarray(t.forces[:, i], float)))
                self.rec.send_columns(f"{base}/contacts/{name}", indexes=idx,
                                      columns=rr.Scalars.columns(scalars=np.asarray(t.contacts[:, i], float)))
            styles: list[tuple[str, Any]] = [
                (f"{base}/score", rr.SeriesLines(colors=[colour], names=[trial.key], widths=[1.5])),
                (f"{base}/final_score", rr.SeriesPoints(colors=[colour], names=[f"{trial.key} final"],
                                                        markers=["circle"], marker_sizes=[4.0])),
                (f"{base}/movement/translation", rr.SeriesLines(colors=[colour], names=[f"{trial.key} translation"])),
                (f"{base}/movement/rotation", rr.SeriesLines(colors=[colour], names=[f"{trial.key} rotation"])),
            ]
            for name in FINGERS:
                styles.append((f"{base}/forces/{name}", rr.SeriesLines(colors=[colour], names=[f"{trial.key} {name}"])))
                styles.append((f"{base}/contacts/{name}",
                               rr.SeriesLines(colors=[colour], names=[f"{trial.key} {name} contacts"])))
            for path, style in styles:
                self.rec.log(path, style, static=True)
            end = float(times[-1])
            self._log_threshold_lines([
                rr.TimeColumn("sim_time", duration=[0.0, end]),
                rr.TimeColumn("replay", duration=[replay0, replay0 + end]),
                rr.TimeColumn("trial", sequence=[index, index]),
            ])
            self.rec.set_time("sim_time", duration=float(times[-1]))
            self.rec.set_time("replay", duration=replay0 + float(times[-1]))
            self.rec.set_time("trial", sequence=index)
            self.rec.log(f"{base}/final_score", rr.Scalars(trial.score.score))
            level = LOG_LEVEL[trial.outcome]
            self.rec.log(
                f"{base}/outcome",
                rr.TextLog(f"{trial.key} {trial.outcome.value} score {trial.score.score:.3f}", level=level,
                           color=[*colour, 255]),
            )
            self.rec.reset_time()
        self._scores.append(trial.score.score)
        self.trials_logged += 1
        self.offset = replay0 + duration + self.gap

    def _log_contacts(self, trial: TrialView, rt: Any) -> None:
        rr = _rr()
        assert self._replayer is not None
        pts, vecs, lengths = [], [], []
        for k in range(len(trial.trajectory.qpos)):
            p, n, f = self._replayer.object_contacts(trial, k)
            pts.append(p)
            vecs.append(n * f[:, None] * FORCE_SCALE)
            lengths.append(len(p))
        p_all = np.concatenate(pts) if pts else np.zeros((0, 3))
        v_all = np.concatenate(vecs) if vecs else np.zeros((0, 3))
        self.rec.send_columns("world/contacts", indexes=[rt],
                              columns=rr.Points3D.columns(positions=p_all).partition(lengths))
        self.rec.send_columns("world/contacts/forces", indexes=[rt],
                              columns=rr.Arrows3D.columns(origins=p_all, vectors=v_all).partition(lengths))
        self.rec.log("world/contacts", rr.Points3D.from_fields(radii=[0.002], colors=[[255, 0, 255]]), static=True)
        self.rec.log("world/contacts/forces", rr.Arrows3D.from_fields(radii=[0.0008], colors=[[255, 0, 255]]),
                     static=True)

    # -- per run ----------------------------------------------------------------------------

    def log_summary(self, counts: dict[str, int], scores: Iterable[float] | None = None) -> None:
        """Outcome counts (per candidate) and a histogram of trial scores, static."""
        rr = _rr()
        values = np.array([counts.get(k, 0) for k in OUTCOME_ORDER], float)
        self.rec.log("run/counts", rr.BarChart(values, abscissa=np.arange(len(values), dtype=float)), static=True)
        s = np.asarray(list(scores if scores is not None else self._scores), float)
        hist, edges = np.histogram(s, bins=HIST_BINS, range=(0.0, 1.0))
        self.rec.log("run/score_histogram",
                     rr.BarChart(hist.astype(float), abscissa=(edges[:-1] + edges[1:]) / 2,
                                 widths=np.diff(edges)), static=True)


def log_replay(rec: Any, replay: RunReplay, trials: Sequence[TrialView] | None = None, *,
               contacts: bool = True, reporter: Reporter | None = None) -> RerunLogger:
    """Log a saved run (or some of its trials) into ``rec``; ``reporter`` is told the trials done."""
    trials = replay.trials if trials is None else trials
    logger = RerunLogger(rec, replay.metric, contacts=contacts)
    logger.log_scene(replay.scene, replay.config.trial, paths=[trial_path(t.key, t.outcome) for t in trials])
    with task(reporter, "logging trials to rerun", total=len(trials), unit="trials") as progress:
        for i, t in enumerate(trials):
            logger.log_trial(t)
            progress.update(i + 1)
    logger.log_summary(count_outcomes(replay.results), [t.score.score for t in trials])
    return logger


def save_rrd(replay: RunReplay, path: Path, trials: Sequence[TrialView] | None = None, *,
             contacts: bool = True, reporter: Reporter | None = None) -> Path:
    """Write ``path`` (.rrd) with the run (or some trials)."""
    rr = _rr()
    rec = rr.RecordingStream("pbss", recording_id=f"pbss-{replay.folder.name}")
    rec.save(str(path))
    log_replay(rec, replay, trials, contacts=contacts, reporter=reporter)
    with task(reporter, f"writing {Path(path).name}"):
        rec.flush()
        rec.disconnect()
    return Path(path)


class RerunObserver:
    """A :class:`pbss_engine.orchestration.run_folder.RunObserver` that logs a run as it goes.

    sink: an ``.rrd`` path, or a ``rerun+http://…/proxy`` URL of a live viewer.
    """

    def __init__(self, sink: str | Path, *, contacts: bool = True, reporter: Reporter | None = None) -> None:
        rr = _rr()
        self.sink = str(sink)
        self.reporter = reporter
        self.rec = rr.RecordingStream("pbss")
        s = str(sink)
        if s.startswith(("rerun://", "rerun+http://", "rerun+https://")):
            self.rec.connect_grpc(s)
        else:
            Path(s).parent.mkdir(parents=True, exist_ok=True)
            self.rec.save(s)
        self.contacts = contacts
        self.logger: RerunLogger | None = None
        self.trial_cfg: Any = None
        self.paths: list[str] = []  # entity paths of the trials logged so far

    def on_start(self, scene: Scene, candidates: Sequence[Candidate], cfg: RunConfig) -> None:
        self.logger = RerunLogger(self.rec, cfg.metric, contacts=self.contacts)
        self.logger.log_scene(scene, cfg.trial)  # outcomes are not known yet: the plots show all of trials/
        self.paths = []

    def on_trial(self, candidate: Candidate, trajectories: Sequence[Trajectory], result: CandidateResult) -> None:
        assert self.logger is not None
        for t in sorted(trajectories, key=lambda t: t.gravity_id):
            view = TrialView(candidate, t, result.scores[t.gravity_id])
            self.logger.log_trial(view)
            self.paths.append(trial_path(view.key, view.outcome))
            n = len(self.paths)
            if n & (n - 1) == 0:  # 1, 2, 4, 8, … trials: the layout learns the new entity paths
                self.rec.send_blueprint(blueprint(self.paths, self.logger.metric))

    def on_end(self, summary: RunSummary) -> None:
        assert self.logger is not None
        self.rec.send_blueprint(blueprint(self.paths, self.logger.metric))
        self.logger.log_summary(summary.counts)
        where = self.sink if "://" in self.sink else Path(self.sink).name
        with task(self.reporter, f"writing the rerun recording ({where})"):
            self.rec.flush()
            self.rec.disconnect()
