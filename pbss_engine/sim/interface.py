"""The simulator interface: the one place PBSS steps physics.

A :class:`Simulator` rolls out a batch of trials of one scene for one chunk of steps: initial
states, open-loop controls and a gravity vector per trial in; the states and sensor data every
``every`` steps and a fault per trial out. Trials are independent (each chunk starts from a
zero warm-start), so the caller may drop trials between chunks — a fallen or unstable trial
leaves the batch — and a trial's result does not depend on its batch mates.

The layout of states and controls is MuJoCo's (``mj_getState``) whatever the backend:

- state: (nstate,) ``mjSTATE_FULLPHYSICS`` — time, qpos, qvel, act, mocap_pos, mocap_quat, …
- control: (ncontrol,) ``CONTROL_SPEC`` — ctrl (nu), eq_active (neq), mocap_pos (3 nmocap),
  mocap_quat (4 nmocap)

What a trial is (its initial state and controls) and what its states mean (object pose,
contacts) is backend-independent and lives above, in :mod:`pbss_engine.trials.protocol` and
:class:`pbss_engine.trials.runner.TrialRunner`.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from dataclasses import dataclass, field
from enum import Enum
from typing import Protocol

import mujoco
import numpy as np

from pbss_engine.errors import ConfigError

STATE_SPEC = mujoco.mjtState.mjSTATE_FULLPHYSICS
CONTROL_SPEC = (
    mujoco.mjtState.mjSTATE_CTRL
    | mujoco.mjtState.mjSTATE_EQ_ACTIVE
    | mujoco.mjtState.mjSTATE_MOCAP_POS
    | mujoco.mjtState.mjSTATE_MOCAP_QUAT
)


class PhysicsBackend(str, Enum):
    """Which physics engine steps the trials (where they run — threads, processes, Ray — is a
    separate choice)."""

    MUJOCO = "mujoco"  # MuJoCo's C engine through mujoco.rollout, native threads
    WARP = "warp"  # MuJoCo Warp (pip install 'pbss[warp]'), on a CUDA GPU or, slowly, the CPU

    @classmethod
    def parse(cls, value: str | PhysicsBackend) -> PhysicsBackend:
        try:
            return cls(value)
        except ValueError:
            raise ConfigError(
                f"unknown physics backend {value!r}: use one of {', '.join(b.value for b in cls)}"
            ) from None


@dataclass(frozen=True)
class ChunkRollout:
    """What a simulator recorded for a chunk of ``k`` steps of ``n`` trials.

    states: (n, k // every, nstate) the state after steps ``every, 2·every, …, k`` of the chunk.
    sensordata: (n, k // every, nsensordata) the sensor data at the same steps.
    faults: per trial, why the engine could not step it ("" when it could): a MuJoCo warning,
    a full contact buffer, …; a faulted trial's states are not to be used.
    """

    states: np.ndarray = field(repr=False)
    sensordata: np.ndarray = field(repr=False)
    faults: tuple[str, ...]


class Simulator(Protocol):
    """Steps batches of trials of one scene (see the module docstring for the layouts)."""

    backend: PhysicsBackend
    model: mujoco.MjModel  # the scene as compiled; never modified

    def rollout(
        self,
        states: np.ndarray,
        controls: np.ndarray,
        gravity: np.ndarray,
        *,
        every: int,
        first_step: int = 0,
    ) -> ChunkRollout:
        """Step every trial ``k`` steps from ``states`` (n, nstate) with ``controls``
        (n, k, ncontrol) under ``gravity`` (n, 3) [m/s²]; ``every`` divides ``k``. first_step:
        steps the trials took before this chunk (it only numbers the steps in fault reasons)."""
        ...


def with_gravity(model: mujoco.MjModel, gravity: Sequence[float] | np.ndarray) -> mujoco.MjModel:
    """A copy of ``model`` with ``opt.gravity`` set to ``gravity`` [m/s²]; ``model`` is unchanged."""
    m = copy.copy(model)
    m.opt.gravity[:] = gravity
    return m
