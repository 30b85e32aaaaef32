"""Grasp trials in MuJoCo: candidates in, trajectories out.

One trial (per candidate and gravity direction): the gripper stands vertical, fingers open (closed
for inner grasps); the object is frozen at the candidate pose by a weld to a mocap anchor; the
fingers close (inner: open) for ``close_steps``; the weld is released and the gripper lifts
``lift_height`` over ``lift_steps`` (minimum-jerk profile), then holds for ``hold_steps``.
From the release on, every ``record_every`` steps the object's pose in ``g_ref`` and the
per-finger contacts are recorded; a trial stops early once the object has moved
``fall_distance`` away from where it was released (a fall), and, with ``stop_when_decided`` (a
run's default), once its label is decided (:func:`pbss_engine.metric.decided`: it can no longer
be kept, or it is good and still after the lift).

A whole trial is an open-loop control sequence (ctrl, equality activation, mocap pose)
(:mod:`pbss_engine.trials.protocol`), so every batch of trials is stepped by a simulator backend
(:mod:`pbss_engine.sim`: MuJoCo's ``rollout`` on native threads, or MuJoCo Warp). The batch is
rolled out in chunks of ``record_every`` steps so that fallen trials leave the batch; every chunk
starts with a zero warm-start, which makes a trial's result independent of the batch and thread
it runs in (``hst`` and ``hmt`` agree bit for bit; the plain-Python ``mj_step`` reference in
``tests/reference_stepper.py`` steps the same trial and agrees too). The interactive viewer
watches single trials through the same path (:meth:`TrialRunner.run_watched`).

A trial whose simulation goes bad ends ``unstable``, with the reason in ``Trajectory.unstable``:
a fault the engine reports (for MuJoCo a warning: NaN/Inf/huge qpos, qvel or qacc, after which
MuJoCo resets the data to qpos0 — that would look like a teleport; NaN controls; contact or
constraint buffer full; see :mod:`pbss_engine.sim.mujoco_backend`), a non-finite state, or the
object moving faster than ``MAX_OBJECT_SPEED`` between two records. The chunk that went bad is
dropped: the trajectory ends at its last good record.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from pbss_engine.errors import ConfigError
from pbss_engine.metric.movement import MetricConfig, decided
from pbss_engine.sim.backends import make_simulator
from pbss_engine.sim.interface import (
    CONTROL_SPEC,
    STATE_SPEC,
    PhysicsBackend,
    Simulator,
    with_gravity,
)
from pbss_engine.sim.mujoco_backend import warning_reason
from pbss_engine.transforms import Pose
from pbss_engine.trials.protocol import MAX_OBJECT_SPEED, TrialProtocol, min_jerk
from pbss_engine.trials.scene import Scene, SceneIds, load_scene

if TYPE_CHECKING:
    from pbss_engine.sampling import Candidate, GraspMode

# re-exported: these lived here before the simulator interface (pbss_engine.sim) existed
__all__ = [
    "CONTROL_SPEC",
    "GRAVITY_SETS",
    "MAX_OBJECT_SPEED",
    "RunnerCache",
    "STATE_SPEC",
    "Trajectory",
    "TrialConfig",
    "TrialRunner",
    "min_jerk",
    "warning_reason",
]

GRAVITY_SETS: dict[str, tuple[tuple[float, float, float], ...]] = {
    "down": ((0.0, 0.0, -1.0),),
    "six": ((0.0, 0.0, -1.0), (0.0, 0.0, 1.0), (1.0, 0.0, 0.0), (-1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, -1.0, 0.0)),
    "five": ((0.0, 0.0, -1.0), (1.0, 0.0, 0.0), (-1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, -1.0, 0.0)),
}


@dataclass(frozen=True)
class TrialConfig:
    """Trial protocol. Steps are physics steps of ``PhysicsConfig.timestep``."""

    # 0.2 s closing, 0.4 s lifting, 0.4 s holding at 2 ms: labels agree with a 1.6 s protocol
    # (150/250/400) on 96-97 % of EGAD trials at 60 % of the cost (benchmarks/bench_trial.py)
    close_steps: int = 100
    lift_steps: int = 200
    hold_steps: int = 200
    record_every: int = 50
    qpos_every: int = 10  # full qpos kept for replay and video, every this many steps
    lift_height: float = 0.10
    fall_distance: float = 0.04  # m
    gravity: tuple[tuple[float, float, float], ...] = GRAVITY_SETS["down"]  # unit directions in g_ref
    gravity_magnitude: float = 9.81
    batch_size: int = 128
    # after the hold, a tug (as ACRONYM's and GraspGen's generators shake): the hand dips by up to
    # 2 × shake_amplitude and back, shake_hz times a second, for shake_steps (0: off, the paper's protocol)
    shake_steps: int = 0
    shake_amplitude: float = 0.01  # m
    shake_hz: float = 4.0
    # stop each trial once its label is decided under these thresholds (metric.decided: it can no
    # longer be kept, or it is good and still after the lift); None runs every trial to the end.
    # RunConfig sets it to its metric unless early_stop is off (benchmarks/bench_trials.py)
    stop_when_decided: MetricConfig | None = None

    def __post_init__(self) -> None:
        for name in ("close_steps", "lift_steps", "hold_steps", "record_every", "qpos_every", "batch_size"):
            if int(getattr(self, name)) < 1:
                raise ConfigError(f"trial.{name} must be a positive integer, got {getattr(self, name)}")
        if not (int(self.shake_steps) >= 0 and 0 <= self.shake_amplitude <= self.lift_height / 2 and 0 < self.shake_hz < 1e3):
            raise ConfigError(
                f"trial.shake_steps must be ≥ 0, trial.shake_amplitude in [0, lift_height / 2] m and trial.shake_hz "
                f"in (0, 1000) Hz; got {self.shake_steps}, {self.shake_amplitude}, {self.shake_hz}"
            )
        if (self.lift_steps + self.hold_steps + self.shake_steps) % self.record_every:
            raise ConfigError(
                f"trial.lift_steps + trial.hold_steps + trial.shake_steps "
                f"({self.lift_steps + self.hold_steps + self.shake_steps}) must be a "
                f"multiple of trial.record_every ({self.record_every})"
            )
        if self.record_every % self.qpos_every or self.close_steps % self.qpos_every:
            raise ConfigError("trial.qpos_every must divide trial.record_every and trial.close_steps")
        if not 0.0 <= self.lift_height <= 0.10:
            raise ConfigError(f"trial.lift_height must lie in [0, 0.10] m (the lift joint's range), got {self.lift_height}")
        if not 0 < self.fall_distance < np.inf:
            raise ConfigError(f"trial.fall_distance must be a positive number [m], got {self.fall_distance}")
        if not 0 < self.gravity_magnitude <= 1000:
            raise ConfigError(f"trial.gravity_magnitude must lie in (0, 1000] m/s², got {self.gravity_magnitude}")
        if not self.gravity:
            raise ConfigError("trial.gravity needs at least one direction: a list of 3-vectors, or down, five or six")
        for g in self.gravity:
            if len(g) != 3 or not np.all(np.isfinite(g)) or not np.linalg.norm(g) > 0:
                raise ConfigError(f"trial.gravity direction {g} must be a finite non-zero 3-vector")

    @property
    def nstep(self) -> int:
        return self.close_steps + self.lift_steps + self.hold_steps + self.shake_steps

    @property
    def nrecord(self) -> int:
        return 1 + (self.lift_steps + self.hold_steps + self.shake_steps) // self.record_every

    @property
    def quiet_from(self) -> int:
        """The record interval from which a still, good trial may stop (metric.decided): the end
        of the lift; never before a shake (the tug is what it tests)."""
        if self.shake_steps:
            return self.nrecord
        return -(-self.lift_steps // self.record_every)

    def decided(self, poses: np.ndarray) -> np.ndarray:
        """(n,) bool: which of the trials that recorded ``poses`` (n, r, 7) so far may stop."""
        if self.stop_when_decided is None:
            return np.zeros(len(poses), bool)
        return decided(poses, self.nrecord, self.stop_when_decided, quiet_from=self.quiet_from)


@dataclass(frozen=True)
class Trajectory:
    """What one trial recorded. Poses are the object's mesh frame in ``g_ref``.

    poses: (n, 7) position [m] + quaternion wxyz, from the release, every ``record_every`` steps.
    times: (n,) sim time [s] of each pose. contacts: (n, 3) contact counts with the left finger,
    right finger and palm; forces: (n, 3) total normal force [N] on each.
    qpos: (k, nq) float32 full model state every ``qpos_every`` steps from the start, for replay.
    fell: the trial ended early: the object fell, or the simulation went unstable (a trial that
    stopped because its label was decided, ``TrialConfig.stop_when_decided``, has ``fell`` unset
    and ``steps`` below the protocol's).
    unstable: why the simulation went bad ("" when it did not); the trial ended at its last good
    record, so an unstable trial always has ``fell`` set too (readers that do not know about
    instability score it a fall, never a good grasp).
    """

    candidate_id: str
    gravity_id: int
    mode: GraspMode  # the candidate's: outer or inner
    times: np.ndarray = field(repr=False)
    poses: np.ndarray = field(repr=False)
    contacts: np.ndarray = field(repr=False)
    forces: np.ndarray = field(repr=False)
    qpos: np.ndarray = field(repr=False)
    qpos_times: np.ndarray = field(repr=False)
    fell: bool
    steps: int  # steps simulated before the trial ended
    unstable: str = ""

    @property
    def final_pose(self) -> Pose:
        return Pose.from_array7(self.poses[-1])


class TrialRunner:
    """Runs batches of trials of one scene through a :class:`~pbss_engine.sim.interface.Simulator`.

    backend: the physics engine (MuJoCo's C engine with ``nthread`` native threads, or MuJoCo
    Warp); the protocol, the chunking and the decoding into :class:`Trajectory` are the same for
    both. ``scene.model`` is not modified (each gravity direction simulates a copy).
    """

    def __init__(
        self,
        scene: Scene,
        cfg: TrialConfig,
        *,
        nthread: int = 1,
        backend: PhysicsBackend | str = PhysicsBackend.MUJOCO,
        simulator: Simulator | None = None,
    ) -> None:
        self.scene = scene
        self.cfg = cfg
        self.model = scene.model
        self.ids: SceneIds = scene.ids
        self.nthread = max(1, int(nthread))
        # g_ref is aligned with the world: gravity directions in g_ref are world vectors
        self.gravity = np.array([np.asarray(g, float) / np.linalg.norm(g) * cfg.gravity_magnitude for g in cfg.gravity])
        self.models = [with_gravity(self.model, g) for g in self.gravity]  # for replay and the live views
        self.protocol = TrialProtocol(self.model, cfg)
        self.sim: Simulator = simulator or make_simulator(backend, self.model, nthread=self.nthread)
        self.nstate = self.protocol.nstate
        self.ncontrol = self.protocol.ncontrol

    # -- the protocol (overridable, e.g. to inject faults in tests) ----------------------------

    def initial_state(self, candidate: Candidate) -> tuple[np.ndarray, Pose]:
        """(nstate,) state with the object frozen at the candidate pose; the anchor pose."""
        return self.protocol.initial_state(candidate)

    def control_sequence(self, candidate: Candidate, anchor: Pose) -> np.ndarray:
        """(nstep, ncontrol) open-loop controls: [ctrl (nu), eq_active (neq), mocap pos, quat]."""
        return self.protocol.control_sequence(candidate, anchor)

    def object_in_gref(self, states: np.ndarray) -> np.ndarray:
        """(..., 7) object pose in g_ref from (..., nstate) states."""
        return self.protocol.object_in_gref(states)

    # -- running -----------------------------------------------------------------------------

    def run(
        self,
        candidates: Sequence[Candidate],
        *,
        on_trial: Callable[[Trajectory], None] | None = None,
    ) -> list[Trajectory]:
        """Trajectories for every (candidate, gravity direction), candidate-major order."""
        jobs = [(c, g) for c in candidates for g in range(len(self.cfg.gravity))]
        out: list[Trajectory] = []
        for start in range(0, len(jobs), self.cfg.batch_size):
            batch = self._run_batch(jobs[start : start + self.cfg.batch_size])
            for t in batch:
                if on_trial is not None:
                    on_trial(t)
            out.extend(batch)
        return out

    def _run_batch(
        self,
        jobs: list[tuple[Candidate, int]],
        *,
        watch: Callable[[int, np.ndarray, np.ndarray, np.ndarray], None] | None = None,
    ) -> list[Trajectory]:
        """watch(first_step, trial indices (m,), states (m, k, nstate), controls (m, k, ncontrol)):
        sees every step of each chunk of the trials still running (see :meth:`run_watched`)."""
        c = self.cfg
        proto = self.protocol
        n = len(jobs)
        nq = self.model.nq
        states = np.empty((n, self.nstate))
        controls = np.empty((n, c.nstep, self.ncontrol))
        for i, (cand, _) in enumerate(jobs):
            states[i], anchor = self.initial_state(cand)
            controls[i] = self.control_sequence(cand, anchor)
        gravity = self.gravity[[g for _, g in jobs]]
        nrec = c.nrecord
        poses = np.full((n, nrec, 7), np.nan)
        contacts = np.zeros((n, nrec, 3), np.int16)
        forces = np.zeros((n, nrec, 3))
        nq_frames = c.nstep // c.qpos_every + 1
        qpos = np.full((n, nq_frames, nq), np.nan, np.float32)
        qpos[:, 0] = states[:, 1 : 1 + nq]
        nrec_done = np.zeros(n, int)
        steps_done = np.zeros(n, int)
        alive = np.ones(n, bool)
        stopped = np.zeros(n, bool)  # decided before the end (TrialConfig.stop_when_decided): not a fall
        unstable = [""] * n
        bounds = proto.chunk_bounds()
        release = None
        for k in range(len(bounds) - 1):
            s0, s1 = bounds[k], bounds[k + 1]
            idx = np.flatnonzero(alive)
            if idx.size == 0:
                break
            every = c.qpos_every if watch is None else 1  # the same steps; only what comes back differs
            r = self.sim.rollout(states[idx], controls[idx, s0:s1], gravity[idx], every=every, first_step=s0)
            st, sd = r.states, r.sensordata
            faults = proto.end_faults(states[idx], st[:, -1], sd[:, -1], s0, s1)
            faults = [engine or mine for engine, mine in zip(r.faults, faults, strict=True)]
            if any(faults):
                ok = np.array([not f for f in faults])
                for j in np.flatnonzero(~ok):
                    unstable[idx[j]] = faults[j]
                alive[idx[~ok]] = False
                idx, st, sd = idx[ok], st[ok], sd[ok]
            if watch is not None:
                watch(s0, idx, st, controls[idx, s0:s1])
                st, sd = st[:, c.qpos_every - 1 :: c.qpos_every], sd[:, c.qpos_every - 1 :: c.qpos_every]
            states[idx] = st[:, -1]
            steps_done[idx] = s1
            frames = s0 // c.qpos_every + 1 + np.arange(st.shape[1])
            qpos[idx[:, None], frames[None, :]] = st[:, :, 1 : 1 + nq]
            rec = nrec_done[idx]
            poses[idx, rec] = proto.object_in_gref(st[:, -1])
            cn, fo = proto.contacts(sd[:, -1])
            contacts[idx, rec] = cn
            forces[idx, rec] = fo
            nrec_done[idx] += 1
            if release is None:
                release = poses[:, 0, :3].copy()
            moved = np.linalg.norm(poses[idx, rec, :3] - release[idx], axis=1)
            alive[idx[moved > c.fall_distance]] = False
            if c.stop_when_decided is not None and idx.size:
                assert (rec == rec[0]).all()  # the live trials of a batch record in step
                ended = c.decided(poses[idx, : int(rec[0]) + 1]) & (moved <= c.fall_distance)
                stopped[idx[ended]] = True
                alive[idx[ended]] = False
        dt = self.model.opt.timestep
        times = (c.close_steps + np.arange(nrec) * c.record_every) * dt
        out = []
        for i, (cand, g) in enumerate(jobs):
            r_i = nrec_done[i]
            kq = steps_done[i] // c.qpos_every + 1
            out.append(
                Trajectory(
                    candidate_id=cand.id,
                    gravity_id=g,
                    mode=cand.mode,
                    times=times[:r_i].copy(),
                    poses=poses[i, :r_i].copy(),
                    contacts=contacts[i, :r_i].copy(),
                    forces=forces[i, :r_i].copy(),
                    qpos=qpos[i, :kq].copy(),
                    qpos_times=np.arange(kq) * c.qpos_every * dt,
                    fell=bool(not alive[i] and not stopped[i]),
                    steps=int(steps_done[i]),
                    unstable=unstable[i],
                )
            )
        return out

    # -- one trial, watched -----------------------------------------------------------------

    def run_watched(
        self,
        candidate: Candidate,
        gravity_id: int = 0,
        *,
        on_chunk: Callable[[int, np.ndarray, np.ndarray], bool | None],
    ) -> Trajectory | None:
        """One trial stepped as :meth:`run` steps it (the same simulator, chunks and physics: the
        trajectory is the batched path's, bit for bit), with ``on_chunk(first_step, states,
        controls)`` seeing every chunk before it is recorded: states (k, nstate) the state after each
        of the steps ``first_step + 1 … first_step + k``, controls (k, ncontrol) those steps' controls.
        A chunk that went bad (the trial ends ``unstable``) is not shown. ``on_chunk`` may block (a
        paused viewer); returning True aborts the trial, and then None is returned."""

        def hook(first_step: int, idx: np.ndarray, states: np.ndarray, controls: np.ndarray) -> None:
            if idx.size and on_chunk(first_step, states[0], controls[0]):
                raise _Aborted

        try:
            return self._run_batch([(candidate, gravity_id)], watch=hook)[0]
        except _Aborted:
            return None


class _Aborted(Exception):
    """A watcher of :meth:`TrialRunner.run_watched` stopped the trial."""


class RunnerCache:
    """Trial runners by (scene file, trial protocol, backend, threads), the least recently used
    dropped beyond ``size``: building a runner settles the fingers and (Warp) uploads the model,
    so every place that simulates many chunks of one scene keeps its runners here (each executor
    of :mod:`pbss_engine.orchestration.executors` one, each of its worker processes one)."""

    def __init__(self, size: int = 4) -> None:
        self.size = size
        self._runners: OrderedDict[tuple[str, TrialConfig, PhysicsBackend, int], TrialRunner] = OrderedDict()

    def get(
        self,
        xml_path: str | Path,
        trial: TrialConfig,
        *,
        nthread: int = 1,
        backend: PhysicsBackend | str = PhysicsBackend.MUJOCO,
    ) -> TrialRunner:
        key = (str(xml_path), trial, PhysicsBackend.parse(backend), max(1, int(nthread)))
        runner = self._runners.get(key)
        if runner is None:
            runner = TrialRunner(load_scene(key[0]), trial, nthread=key[3], backend=key[2])
            self._runners[key] = runner
            while len(self._runners) > self.size:
                self._runners.popitem(last=False)
        else:
            self._runners.move_to_end(key)
        return runner

    def drop(self, xml_path: str | Path) -> None:
        """Forget every runner of the scene ``xml_path``."""
        for key in [k for k in self._runners if k[0] == str(xml_path)]:
            del self._runners[key]
