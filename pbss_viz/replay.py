"""A saved run, ready to replay: its scene, its trials and their labels, and states rebuilt per frame.

Everything a view shows comes from the run folder (``run.json``, ``candidates.json``,
``trajectories.npz``): nothing is re-simulated. Labels are re-computed from the saved poses with
:func:`pbss_engine.orchestration.run_folder.score_candidates`, so a replay under new thresholds shows the new
outcomes.

Contact points are not saved with a run (only per-finger counts and normal forces are). A replayed
frame rebuilds them: the saved ``qpos``, the trial's open-loop controls at that step and zero
velocity go through ``mj_forward``, which yields the contact set and quasi-static normal forces.
These forces are approximations (no velocity, no solver warm start): the recorded per-finger net
forces, logged beside them, are the simulation's own numbers.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np

from pbss_engine.config import RunConfig
from pbss_engine.errors import InputError
from pbss_engine.io.results import CandidateResult
from pbss_engine.io.run_record import RunRecord
from pbss_engine.metric import MetricConfig, Outcome, Score, score_poses
from pbss_engine.orchestration.run_folder import load_run, score_candidates
from pbss_engine.sampling import Candidate
from pbss_engine.trials.runner import CONTROL_SPEC, Trajectory, TrialConfig, TrialRunner
from pbss_engine.trials.scene import Scene, load_scene
from pbss_viz.palette import GROUPS, check_group


@dataclass(frozen=True)
class TrialView:
    """One trial (a candidate under one gravity direction) and its label."""

    candidate: Candidate
    trajectory: Trajectory = field(repr=False)
    score: Score  # this trial's own score and outcome

    @property
    def key(self) -> str:
        """``<candidate id>/g<gravity id>``, the trial's name in every view."""
        return f"{self.candidate.id}/g{self.trajectory.gravity_id}"

    @property
    def outcome(self) -> Outcome:
        return self.score.outcome


@dataclass(frozen=True)
class RunReplay:
    folder: Path
    run: RunRecord = field(repr=False)
    config: RunConfig = field(repr=False)
    scene: Scene = field(repr=False)
    candidates: list[Candidate] = field(repr=False)
    results: list[CandidateResult] = field(repr=False)
    trials: list[TrialView] = field(repr=False)
    metric: MetricConfig

    @property
    def qpos_every(self) -> int:
        return self.config.trial.qpos_every

    @property
    def timestep(self) -> float:
        return float(self.scene.model.opt.timestep)


def load_replay(folder: Path | str, *, metric: MetricConfig | None = None) -> RunReplay:
    """A run folder for replay; ``metric`` re-labels it (default: the run's own thresholds)."""
    run = load_run(Path(folder), with_qpos=True)
    cfg = run.config
    metric = metric or cfg.metric
    scene = load_scene(run.scene_xml)
    results = score_candidates(run.candidates, run.trajectories, metric)
    by_id = {r.candidate_id: r for r in results}
    cands = {c.id: c for c in run.candidates}
    trials = []
    for t in run.trajectories:
        r = by_id.get(t.candidate_id)
        if r is None or t.gravity_id >= len(r.scores):
            continue
        trials.append(TrialView(cands[t.candidate_id], t, r.scores[t.gravity_id]))
    return RunReplay(run.folder, run.run, cfg, scene, run.candidates, results, trials, metric)


def select_trials(trials: Sequence[TrialView], spec: str, *, limit: int | None = None) -> list[TrialView]:
    """Trials matching ``spec``: ``all``, ``good``, ``failed`` (bad or fall), ``discovered``, or
    comma-separated candidate ids (``o1a2b3c4d5``) or trial keys (``o1a2b3c4d5/g0``)."""
    from pbss_viz.palette import outcome_group

    spec = spec.strip()
    if spec == "all":
        out = list(trials)
    elif spec in GROUPS:
        group = check_group(spec)
        out = [t for t in trials if outcome_group(t.outcome) == group]
    else:
        wanted = [s.strip() for s in spec.split(",") if s.strip()]
        known = {t.candidate.id for t in trials} | {t.key for t in trials}
        missing = [w for w in wanted if w not in known]
        if missing:
            sample = ", ".join(sorted({t.candidate.id for t in trials})[:5])
            raise InputError(
                f"no trial '{missing[0]}' in this run: give all, {', '.join(GROUPS)} or candidate ids such as {sample}"
            )
        out = [t for w in wanted for t in trials if w in (t.candidate.id, t.key)]
    return out[:limit] if limit else out


def running_scores(poses: np.ndarray, fell: bool, metric: MetricConfig) -> np.ndarray:
    """(n,) the score of the first i + 1 recorded poses, for each i; the last is the final score."""
    n = len(poses)
    return np.array([score_poses(poses[: i + 1], fell and i == n - 1, metric).score for i in range(n)])


def interval_movement(poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(n,) per-interval translation ‖p_i − p_{i−1}‖ [m] and rotation 1 − (q_i·q_{i−1})², the terms
    the metric averages and compares with pos_th and rot_th (0 at the first pose)."""
    dp = np.zeros(len(poses))
    dq = np.zeros(len(poses))
    if len(poses) > 1:
        dp[1:] = np.linalg.norm(np.diff(poses[:, :3], axis=0), axis=1)
        dq[1:] = 1.0 - np.sum(poses[1:, 3:7] * poses[:-1, 3:7], axis=1) ** 2
    return dp, dq


class StateReplayer:
    """Rebuilds a trial's MuJoCo state at its saved ``qpos`` frames (positions, contacts)."""

    def __init__(self, scene: Scene, trial_cfg: TrialConfig) -> None:
        self.runner = TrialRunner(scene, trial_cfg, nthread=1)
        self.qpos_every = trial_cfg.qpos_every
        self.model = scene.model
        self.data = mujoco.MjData(self.model)
        self._controls: dict[str, np.ndarray] = {}
        self._object = scene.ids.object_body

    def controls(self, candidate: Candidate) -> np.ndarray:
        """(nstep, ncontrol) the trial's open-loop controls (see :meth:`TrialRunner.control_sequence`)."""
        if candidate.id not in self._controls:
            _, anchor = self.runner.initial_state(candidate)
            self._controls[candidate.id] = self.runner.control_sequence(candidate, anchor)
        return self._controls[candidate.id]

    def set_frame(self, trial: TrialView, k: int, *, dynamics: bool = False) -> mujoco.MjData:
        """``data`` at the trial's qpos frame ``k``; with ``dynamics``, contacts and forces too."""
        m = self.runner.models[trial.trajectory.gravity_id] if dynamics else self.model
        d = self.data
        step = k * self.qpos_every
        ctl = self.controls(trial.candidate)
        mujoco.mj_setState(m, d, ctl[max(step - 1, 0)], CONTROL_SPEC)
        d.qpos[:] = trial.trajectory.qpos[k]
        d.qvel[:] = 0.0
        d.time = float(trial.trajectory.qpos_times[k])
        if dynamics:
            mujoco.mj_forward(m, d)
        else:
            mujoco.mj_kinematics(m, d)
        return d

    def object_contacts(self, trial: TrialView, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Contacts on the object at frame ``k``: points (c, 3) [m, world], unit normals (c, 3)
        pointing from the gripper into the object, and normal forces (c,) [N] (approximate: see
        the module docstring)."""
        m = self.runner.models[trial.trajectory.gravity_id]
        d = self.set_frame(trial, k, dynamics=True)
        pts, normals, forces = [], [], []
        f6 = np.zeros(6)
        for i in range(d.ncon):
            c = d.contact[i]
            b1, b2 = int(m.geom_bodyid[c.geom1]), int(m.geom_bodyid[c.geom2])
            if self._object not in (b1, b2) or c.exclude != 0:
                continue
            mujoco.mj_contactForce(m, d, i, f6)
            n = np.array(c.frame[:3])  # from geom1 to geom2
            if b1 == self._object:
                n = -n
            pts.append(np.array(c.pos))
            normals.append(n)
            forces.append(max(0.0, float(f6[0])))
        if not pts:
            return np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0)
        return np.array(pts), np.array(normals), np.array(forces)
