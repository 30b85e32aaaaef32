"""The trial protocol and the decoding of recorded states, the same for every physics backend.

:class:`TrialProtocol` says what a trial is — the initial state (fingers settled open or closed,
the object frozen at the candidate pose by a weld to a mocap anchor) and the open-loop control
sequence (close, release the weld, lift on a minimum-jerk profile, hold) — and reads what a
simulator recorded: the object's pose in ``g_ref``, the finger and palm contacts, and motion
no physics makes (non-finite states, an object faster than ``MAX_OBJECT_SPEED``).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol

import mujoco
import numpy as np

from pbss_engine.gripper.registry import CTRL_CLOSED, CTRL_OPEN
from pbss_engine.sim.interface import CONTROL_SPEC, STATE_SPEC
from pbss_engine.sim.settle import settle
from pbss_engine.transforms import Pose
from pbss_engine.trials.scene import GRIPPER_PREFIX, SceneIds

if TYPE_CHECKING:
    from pbss_engine.sampling import Candidate

# m/s: faster than this between two records is not physics (a squeeze ejecting an object reaches
# ~1 m/s, a 0.1 s fall 1 m/s, the lift 0.5 m/s) but an exploding contact: the trial is unstable
MAX_OBJECT_SPEED = 10.0

SETTLE_STEPS = 800  # steps the fingers settle, the object out of reach, before a trial


class ProtocolTiming(Protocol):
    """What the protocol reads of a trial's config, in physics steps (and the lift [m]):
    :class:`pbss_engine.trials.runner.TrialConfig` is one. A structural type, so that the protocol
    depends on nothing above the simulator interface (``trial`` imports the protocol)."""

    @property
    def close_steps(self) -> int: ...
    @property
    def lift_steps(self) -> int: ...
    @property
    def record_every(self) -> int: ...
    @property
    def lift_height(self) -> float: ...
    @property
    def nstep(self) -> int: ...
    @property
    def shake_steps(self) -> int: ...
    @property
    def shake_amplitude(self) -> float: ...
    @property
    def shake_hz(self) -> float: ...


def min_jerk(n: int) -> np.ndarray:
    """(n,) smooth 0→1 profile with zero velocity and acceleration at both ends."""
    s = np.arange(1, n + 1) / n
    return np.asarray(10 * s**3 - 15 * s**4 + 6 * s**5)


def gripper_qpos_index(m: mujoco.MjModel) -> np.ndarray:
    """qpos addresses of the gripper's slide and hinge joints (the lift among them)."""
    idx = []
    for j in range(m.njnt):
        if m.joint(j).name.startswith(GRIPPER_PREFIX) and int(m.jnt_type[j]) in (
            int(mujoco.mjtJoint.mjJNT_SLIDE),
            int(mujoco.mjtJoint.mjJNT_HINGE),
        ):
            idx.append(int(m.jnt_qposadr[j]))
    return np.array(idx, int)


class TrialProtocol:
    """Initial states, controls and state decoding for the trials of one scene model."""

    def __init__(self, model: mujoco.MjModel, cfg: ProtocolTiming) -> None:
        self.model = model
        self.cfg = cfg
        self.ids = SceneIds.of(model)
        self.nstate = mujoco.mj_stateSize(model, STATE_SPEC)
        self.ncontrol = mujoco.mj_stateSize(model, CONTROL_SPEC)
        self._data = mujoco.MjData(model)
        self._gripper_qpos = gripper_qpos_index(model)
        self.finger_qpos = {"outer": self._settled_fingers(CTRL_OPEN), "inner": self._settled_fingers(CTRL_CLOSED)}
        self.gref_home = self._gref_world()

    # -- set-up ------------------------------------------------------------------------------

    def _settled_fingers(self, ctrl: float) -> np.ndarray:
        """Gripper joint positions after settling at a finger control, the object out of reach."""
        m = self.model
        d = mujoco.MjData(m)
        d.mocap_pos[self.ids.anchor_mocap] = [0.0, 0.0, -10.0]
        d.qpos[self.ids.object_qpos : self.ids.object_qpos + 3] = [0.0, 0.0, -10.0]
        settle(m, actuator=self.ids.finger_actuator, ctrl=ctrl, steps=SETTLE_STEPS, data=d)
        idx = self._gripper_qpos
        q = d.qpos[idx].copy()
        q[idx == self.ids.lift_qpos] = 0.0
        return q

    def _gref_world(self) -> Pose:
        d = mujoco.MjData(self.model)
        mujoco.mj_kinematics(self.model, d)
        return Pose.from_arrays(d.xpos[self.ids.g_ref_body], d.xquat[self.ids.g_ref_body])

    # -- the trial ---------------------------------------------------------------------------

    def initial_state(self, candidate: Candidate) -> tuple[np.ndarray, Pose]:
        """(nstate,) state with the object frozen at the candidate pose; the anchor pose."""
        m = self.model
        d = self._data
        mujoco.mj_resetData(m, d)
        d.qpos[self._gripper_qpos] = self.finger_qpos[candidate.mode]
        world = self.gref_home @ candidate.object_in_gripper
        a = self.ids.object_qpos
        d.qpos[a : a + 3] = world.pos
        d.qpos[a + 3 : a + 7] = world.quat
        state = np.empty(self.nstate)
        mujoco.mj_getState(m, d, state, STATE_SPEC)
        return state, world

    def control_sequence(self, candidate: Candidate, anchor: Pose) -> np.ndarray:
        """(nstep, ncontrol) open-loop controls: [ctrl (nu), eq_active (neq), mocap pos, quat]."""
        c = self.cfg
        m = self.model
        ctl = np.zeros((c.nstep, self.ncontrol))
        grip = CTRL_CLOSED if candidate.mode == "outer" else CTRL_OPEN
        ctl[:, self.ids.finger_actuator] = grip
        lift = np.zeros(c.nstep)
        lift[c.close_steps : c.close_steps + c.lift_steps] = c.lift_height * min_jerk(c.lift_steps)
        lift[c.close_steps + c.lift_steps :] = c.lift_height
        if c.shake_steps:  # a tug after the hold: the hand dips by up to 2 x shake_amplitude and back
            t = np.arange(1, c.shake_steps + 1) * float(m.opt.timestep)
            lift[c.nstep - c.shake_steps :] -= c.shake_amplitude * (1.0 - np.cos(2.0 * np.pi * c.shake_hz * t))
        ctl[:, self.ids.lift_actuator] = lift
        eq = m.nu
        ctl[:, eq : eq + m.neq] = m.eq_active0.astype(float)
        ctl[c.close_steps :, eq + self.ids.hold_weld] = 0.0
        mp = eq + m.neq + 3 * self.ids.anchor_mocap
        ctl[:, mp : mp + 3] = anchor.pos
        mq = eq + m.neq + 3 * m.nmocap + 4 * self.ids.anchor_mocap
        ctl[:, mq : mq + 4] = anchor.quat
        return ctl

    def chunk_bounds(self) -> list[int]:
        """Step numbers where the rollout is cut: the release, then every ``record_every``."""
        c = self.cfg
        return [0, c.close_steps, *range(c.close_steps + c.record_every, c.nstep + 1, c.record_every)]

    # -- decoding ----------------------------------------------------------------------------

    def object_in_gref(self, states: np.ndarray) -> np.ndarray:
        """(..., 7) object pose in g_ref from (..., nstate) states (g_ref only slides along Z)."""
        a = 1 + self.ids.object_qpos
        pos = states[..., a : a + 3] - np.asarray(self.gref_home.pos)
        pos = pos.copy()
        pos[..., 2] -= states[..., 1 + self.ids.lift_qpos]
        return np.concatenate([pos, states[..., a + 3 : a + 7]], axis=-1)

    def contacts(self, sensordata: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Contact counts and normal forces [N] of the left finger, right finger and palm.

        The sensors report each body's net contact force in the world frame, which is aligned
        with g_ref: the fingers' normal is the closing axis (Y), the palm's the approach axis (Z).
        """
        s = np.stack([sensordata[..., a : a + 4] for a in self.ids.contact_sensors], axis=-2)
        normal = np.abs(np.stack([s[..., 0, 2], s[..., 1, 2], s[..., 2, 3]], axis=-1))
        return s[..., 0].astype(np.int16), normal

    def end_faults(self, start: np.ndarray, end: np.ndarray, sensordata: np.ndarray, s0: int, s1: int) -> list[str]:
        """Per trial, a non-finite end state or an implausibly fast object between ``start`` and
        ``end`` (n, nstate) states, ``s1 - s0`` steps apart; "" when neither."""
        finite = np.isfinite(end).all(axis=1) & np.isfinite(sensordata).all(axis=1)
        seconds = (s1 - s0) * float(self.model.opt.timestep)
        with np.errstate(invalid="ignore"):
            moved = np.linalg.norm(self.object_in_gref(end)[:, :3] - self.object_in_gref(start)[:, :3], axis=1)
        out = []
        for ok, dist in zip(finite, moved, strict=True):
            if not ok:
                out.append(f"non-finite state at step {s1}")
            elif dist > MAX_OBJECT_SPEED * seconds:
                out.append(f"object moved {dist:.3g} m in {seconds:.3g} s (faster than {MAX_OBJECT_SPEED:g} m/s) "
                           f"by step {s1}")
            else:
                out.append("")
        return out
