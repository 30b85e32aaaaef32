"""The MuJoCo backend: ``mujoco.rollout`` on native threads, with the GIL released.

``mujoco.rollout`` (4.0.1) stops stepping a trial at the first MuJoCo warning (NaN/Inf/huge
qpos, qvel or qacc — after which MuJoCo resets the data to qpos0 —, NaN controls, a full contact
or constraint buffer) and repeats its last state for the rest of the call, clearing the warning
counters at the start of each call. A trial whose sim time does not advance at every step of the
chunk is therefore faulted, and (only then) that one chunk is re-stepped in Python to name the
warning. A warning raised by the very last step of a chunk that neither resets nor recurs in the
next chunk goes unseen (a single step with zeroed controls or a missing contact); the tests'
plain-Python reference stepper (``tests/reference_stepper.py``) sees exactly what this path sees.
"""

from __future__ import annotations

import mujoco
import numpy as np
from mujoco import rollout

from pbss_engine.sim.interface import CONTROL_SPEC, STATE_SPEC, ChunkRollout, PhysicsBackend, with_gravity

_WARNING_TEXT: dict[mujoco.mjtWarning, str] = {
    mujoco.mjtWarning.mjWARN_INERTIA: "inertia matrix too close to singular",
    mujoco.mjtWarning.mjWARN_CONTACTFULL: "contact buffer full",
    mujoco.mjtWarning.mjWARN_CNSTRFULL: "constraint buffer full",
    mujoco.mjtWarning.mjWARN_BADQPOS: "NaN, Inf or huge value in qpos (MuJoCo reset the state)",
    mujoco.mjtWarning.mjWARN_BADQVEL: "NaN, Inf or huge value in qvel (MuJoCo reset the state)",
    mujoco.mjtWarning.mjWARN_BADQACC: "NaN, Inf or huge value in qacc (MuJoCo reset the state)",
    mujoco.mjtWarning.mjWARN_BADCTRL: "NaN, Inf or huge value in ctrl (MuJoCo zeroed the controls)",
}


def warning_reason(data: mujoco.MjData, step: int) -> str:
    """The MuJoCo warnings raised in ``data`` (since its counters were last cleared), as a reason
    naming each and ``step``; "" when there are none."""
    parts = [
        f"{text} ({w.name}, index {data.warning[int(w)].lastinfo})"
        for w, text in _WARNING_TEXT.items()
        if data.warning[int(w)].number
    ]
    return f"{'; '.join(parts)} at step {step}" if parts else ""


def clear_warnings(data: mujoco.MjData) -> None:
    for i in range(len(data.warning)):
        data.warning[i].number = 0
        data.warning[i].lastinfo = 0


class MujocoSimulator:
    """Batches of trials of one model in ``mujoco.rollout`` with ``nthread`` native threads."""

    backend = PhysicsBackend.MUJOCO

    def __init__(self, model: mujoco.MjModel, *, nthread: int = 1) -> None:
        self.model = model
        self.nthread = max(1, int(nthread))
        self.datas = [mujoco.MjData(model) for _ in range(self.nthread)]
        self._models: dict[bytes, mujoco.MjModel] = {}  # one copy per gravity vector

    def model_for(self, gravity: np.ndarray) -> mujoco.MjModel:
        """The scene's model with ``opt.gravity`` = ``gravity`` (3,) [m/s²] (a cached copy)."""
        g = np.ascontiguousarray(gravity, float)
        key = g.tobytes()
        m = self._models.get(key)
        if m is None:
            m = self._models[key] = with_gravity(self.model, g)
        return m

    def rollout(
        self,
        states: np.ndarray,
        controls: np.ndarray,
        gravity: np.ndarray,
        *,
        every: int,
        first_step: int = 0,
    ) -> ChunkRollout:
        models = [self.model_for(g) for g in gravity]
        n = states.shape[0]
        st, sd = rollout.rollout(
            models,
            self.datas,
            states,
            controls,
            control_spec=CONTROL_SPEC,
            initial_warmstart=np.zeros((n, self.model.nv)),
            persistent_pool=self.nthread > 1,
        )
        times = np.concatenate([states[:, :1], st[:, :, 0]], axis=1)
        stalled = (np.diff(times, axis=1) <= 0).any(axis=1)  # a warning froze or reset the data
        faults = [""] * n
        for j in np.flatnonzero(stalled):
            faults[j] = self._diagnose(models[int(j)], states[j], controls[j], first_step)
        keep = slice(every - 1, None, every)
        return ChunkRollout(st[:, keep], sd[:, keep], tuple(faults))

    def _diagnose(self, m: mujoco.MjModel, start: np.ndarray, controls: np.ndarray, s0: int) -> str:
        """Re-step one stalled chunk in Python (as rollout does) to name the warning that stopped it."""
        d = mujoco.MjData(m)
        mujoco.mj_setState(m, d, start, STATE_SPEC)
        d.qacc_warmstart[:] = 0.0
        for k, ctl in enumerate(controls):
            mujoco.mj_setState(m, d, ctl, CONTROL_SPEC)
            mujoco.mj_step(m, d)
            reason = warning_reason(d, s0 + k + 1)
            if reason:
                return reason
        return f"the simulation stalled in steps {s0 + 1}-{s0 + len(controls)}"
