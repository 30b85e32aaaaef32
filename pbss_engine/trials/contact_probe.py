"""A pinched plate: how PBSS's contact model holds a thin wall, against analytic friction limits.

A plate (``wall`` thick, 60 × 60 mm) is pinched at its top edge by a gripper, the pads reaching
``overlap`` into it from below (a rim pinch; the pads' full height pinches the wall with the whole
pad), with the trial protocol's own close and release and gravity off. Then a steady or ramped
wrench acts at the plate's centre. Two measurements use it:

- :func:`slip_torque`: a torque about the closing axis ramps up until the plate has turned 1°; a
  flat pad on a flat wall resists 2·μ·F·r̄ (Coulomb, uniform pressure over the w × h contact patch,
  r̄ its mean distance from the patch centre: :func:`mean_radius`).
- :func:`creep`: a steady load below the friction limit (a force along the pads, or a torque)
  holds a real pad still; MuJoCo's soft friction lets it creep, the slower the harder the friction
  constraint (``PhysicsConfig.impratio``).

``benchmarks/bench_torsion.py`` and ``benchmarks/bench_creep.py`` print the tables;
``tests/test_contact.py`` holds the defaults to them.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np
import trimesh

from pbss_engine.gripper.registry import Gripper, load_gripper
from pbss_engine.mesh.load import object_from_trimesh
from pbss_engine.sampling import Candidate
from pbss_engine.transforms import Pose
from pbss_engine.trials.runner import TrialConfig, TrialRunner
from pbss_engine.trials.scene import PhysicsConfig, prepare_scene

_CONTROLS = (mujoco.mjtState.mjSTATE_CTRL | mujoco.mjtState.mjSTATE_EQ_ACTIVE | mujoco.mjtState.mjSTATE_MOCAP_POS
             | mujoco.mjtState.mjSTATE_MOCAP_QUAT)


def mean_radius(w: float, h: float, n: int = 400) -> float:
    """Mean distance of a uniform w × h rectangle's points from its centre [m]."""
    x, y = np.meshgrid((np.arange(n) + 0.5) / n - 0.5, (np.arange(n) + 0.5) / n - 0.5)
    return float(np.hypot(x * w, y * h).mean())


@dataclass
class Pinch:
    """A plate held by the gripper after the release: model and data ready to step, the plate's body."""

    model: mujoco.MjModel
    data: mujoco.MjData
    body: int
    contacts: int  # contacts between the plate and the gripper


def pinched_plate(physics: PhysicsConfig, *, wall: float = 0.004, overlap: float = 0.017,
                  gripper: Gripper | None = None, cache_dir: Path | None = None) -> Pinch:
    """The plate pinched ``overlap`` [m] deep at its edge, ``wall`` [m] thick, gravity off."""
    g = gripper or load_gripper("franka_hand")
    plate = object_from_trimesh(trimesh.creation.box((0.06, wall, 0.06)), name=f"plate{wall}")
    scene = prepare_scene(plate, g, physics=physics, cache_dir=cache_dir)
    runner = TrialRunner(scene, TrialConfig())
    pad_top = g.geometry.pad_z[1]
    top = pad_top - (2 * pad_top - overlap)  # the plate's top edge: ``overlap`` into the pad from below
    pose = Pose((0.0, 0.0, top - 0.03), (1.0, 0.0, 0.0, 0.0))
    cand = Candidate("plate", "outer", wall, pose, pose.inverse(), (0.0, 0.0, 0.0))
    m = scene.model
    m.opt.gravity[:] = 0.0
    d = mujoco.MjData(m)
    state, anchor = runner.initial_state(cand)
    ctl = runner.control_sequence(cand, anchor)
    mujoco.mj_setState(m, d, state, mujoco.mjtState.mjSTATE_FULLPHYSICS)
    ids = scene.ids
    for k in range(runner.cfg.close_steps):
        mujoco.mj_setState(m, d, ctl[k], _CONTROLS)
        mujoco.mj_step(m, d)
    d.eq_active[ids.hold_weld] = 0
    d.ctrl[ids.lift_actuator] = 0.0
    for _ in range(50):
        mujoco.mj_step(m, d)
    body = ids.object_body
    contacts = sum(1 for c in d.contact[: d.ncon] if body in (m.geom_bodyid[c.geom1], m.geom_bodyid[c.geom2]))
    return Pinch(m, d, body, contacts)


def _turned(q: np.ndarray, q0: np.ndarray) -> float:
    return 2.0 * float(np.arccos(min(1.0, abs(float(np.dot(q, q0))))))


def slip_torque(p: Pinch, *, max_torque: float = 2.0, seconds: float = 2.0) -> float:
    """Torque [N·m] about the closing axis (Y) at which the plate has turned 1°, ramped from 0 to
    ``max_torque`` over ``seconds``; inf when it never turned that far."""
    m, d, body = p.model, p.data, p.body
    q0 = d.xquat[body].copy()
    steps = int(seconds / m.opt.timestep)
    for k in range(steps):
        tau = max_torque * k / steps
        d.xfrc_applied[body, 3:6] = [0.0, tau, 0.0]
        mujoco.mj_step(m, d)
        if _turned(d.xquat[body], q0) > np.deg2rad(1.0):
            return tau
    return float("inf")


def creep(p: Pinch, load: np.ndarray, *, seconds: float = 0.6) -> tuple[float, float]:
    """(translation [m/s], rotation [rad/s]) of the plate over the second half of ``seconds`` under the
    steady wrench ``load`` (6,: force [N], torque [N·m], world frame, at the plate's centre), which
    ramps up over the first tenth so that it does not strike."""
    m, d, body = p.model, p.data, p.body
    steps = int(seconds / m.opt.timestep)
    ramp = max(1, steps // 10)
    half = (d.xpos[body].copy(), d.xquat[body].copy())
    for k in range(steps):
        d.xfrc_applied[body] = np.asarray(load, float) * min(1.0, (k + 1) / ramp)
        mujoco.mj_step(m, d)
        if k == steps // 2:
            half = (d.xpos[body].copy(), d.xquat[body].copy())
    dt = (steps - steps // 2 - 1) * m.opt.timestep
    return float(np.linalg.norm(d.xpos[body] - half[0])) / dt, _turned(d.xquat[body], half[1]) / dt
