"""The simulator interface — the one place PBSS steps physics — and its backends.

- :mod:`~pbss_engine.sim.interface`: :class:`PhysicsBackend`, the :class:`Simulator` protocol
  (a batch of trials' states and controls in, recorded states, sensor data and faults out).
- :mod:`~pbss_engine.sim.backends`: :func:`make_simulator`, the backend by name.
- :mod:`~pbss_engine.sim.mujoco_backend`: MuJoCo's C ``rollout`` on native threads (the default).
- :mod:`~pbss_engine.sim.warp_backend`: MuJoCo Warp (the optional ``warp`` extra), CPU or GPU.
- :mod:`~pbss_engine.trials.protocol`: what a trial is (initial state, controls) and how recorded
  states are read (object in ``g_ref``, finger contacts, implausible motion), for every backend.
- :mod:`~pbss_engine.sim.settle`: stepping a model without gravity at a fixed control.

This package imports nothing at import time, so that low-level modules (``gripper``) can use
:mod:`~pbss_engine.sim.settle` without a cycle; see docs/architecture.md.
"""
