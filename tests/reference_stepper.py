"""The slow reference for the simulator path: one trial stepped in plain Python with ``mj_step``.

As mujoco's own ``rollout_test.py`` keeps ``py_rollout`` to check ``rollout`` against, the tests
keep this stepper to check :class:`pbss_engine.trials.runner.TrialRunner` (chunked ``Simulator.rollout``
calls, trials leaving the batch) against, bit for bit: the same protocol (``runner.initial_state``
and ``runner.control_sequence``, so a runner that injects faults injects them here too), the same
chunk boundaries (the release, then every ``record_every`` steps), a zero warm-start at every
chunk start and the warning counters cleared there, as every rollout call does.

What a trial is (initial state, controls), the fault checks and the decoding of poses and
contacts are the runner's; the stepping, chunking and recording are written here from MuJoCo's
calls, apart from the batched code, so a change in either that moves a result shows as a difference.
"""

from __future__ import annotations

from collections.abc import Callable

import mujoco
import numpy as np

from pbss_engine.sampling import Candidate
from pbss_engine.sim.interface import CONTROL_SPEC, STATE_SPEC
from pbss_engine.sim.mujoco_backend import clear_warnings, warning_reason
from pbss_engine.trials.runner import Trajectory, TrialRunner


def stepwise(
    runner: TrialRunner,
    candidate: Candidate,
    gravity_id: int = 0,
    *,
    on_step: Callable[[mujoco.MjModel, mujoco.MjData, int], bool | None] | None = None,
) -> Trajectory:
    """Step one trial of ``runner`` in Python; ``on_step(model, data, step)`` sees every step
    (after ``mj_step``) and returning True ends the trial there."""
    c = runner.cfg
    m = runner.models[gravity_id]
    d = mujoco.MjData(m)
    state, anchor = runner.initial_state(candidate)
    ctl = runner.control_sequence(candidate, anchor)
    mujoco.mj_setState(m, d, state, STATE_SPEC)
    nq = m.nq
    poses, contacts, forces, qpos = [], [], [], [d.qpos.astype(np.float32).copy()]
    release = None
    fell = False
    unstable = ""
    step = 0
    full = np.empty(runner.nstate)
    chunk_start, chunk_state = 0, state.copy()
    bounds = {c.close_steps, *range(c.close_steps + c.record_every, c.nstep + 1, c.record_every)}
    for step in range(1, c.nstep + 1):
        if step - 1 == chunk_start:
            clear_warnings(d)  # as each rollout call does
        mujoco.mj_setState(m, d, ctl[step - 1], CONTROL_SPEC)
        t_before = d.time
        mujoco.mj_step(m, d)
        # rollout sees a warning at the next step of its chunk, or at once when the data was reset
        if (step not in bounds or d.time <= t_before) and (reason := warning_reason(d, step)):
            unstable = reason
            break
        if step % c.qpos_every == 0:
            qpos.append(d.qpos.astype(np.float32).copy())
        if on_step is not None and on_step(m, d, step):
            break
        if step in bounds:
            mujoco.mj_getState(m, d, full, STATE_SPEC)
            fault = runner.protocol.end_faults(chunk_state[None], full[None], d.sensordata[None], chunk_start, step)[0]
            if fault:
                unstable = fault
                break
            chunk_start, chunk_state = step, full.copy()
            p = runner.object_in_gref(full)
            poses.append(p)
            cn, fo = runner.protocol.contacts(d.sensordata.copy())
            contacts.append(cn)
            forces.append(fo)
            if release is None:
                release = p[:3].copy()
            d.qacc_warmstart[:] = 0.0  # as every rollout chunk starts
            if np.linalg.norm(p[:3] - release) > c.fall_distance:
                fell = True
                break
            if c.decided(np.array(poses)[None])[0]:  # TrialConfig.stop_when_decided (early_stop)
                break
    if unstable:  # the chunk that went bad is dropped, as in the batched path
        fell, step = True, chunk_start
        qpos = qpos[: chunk_start // c.qpos_every + 1]
    dt = m.opt.timestep
    r = len(poses)
    return Trajectory(
        candidate_id=candidate.id,
        gravity_id=gravity_id,
        mode=candidate.mode,
        times=(c.close_steps + np.arange(r) * c.record_every) * dt,
        poses=np.array(poses).reshape(r, 7),
        contacts=np.array(contacts, np.int16).reshape(r, 3),
        forces=np.array(forces).reshape(r, 3),
        qpos=np.array(qpos, np.float32).reshape(-1, nq),
        qpos_times=np.arange(len(qpos)) * c.qpos_every * dt,
        fell=fell,
        steps=step,
        unstable=unstable,
    )
