"""The contact model against analytic friction limits (a pinched plate, :mod:`pbss_engine.contact_probe`)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from pbss_engine.contact_probe import creep, mean_radius, pinched_plate, slip_torque
from pbss_engine.gripper import load_gripper
from pbss_engine.scene import PhysicsConfig

FRANKA = load_gripper("franka_hand")
F_LIMIT = 2 * PhysicsConfig().object_friction * FRANKA.force_n  # Coulomb: two pads, μ·F each [N]


def test_a_load_below_the_friction_limit_holds_still_and_above_it_slips(cache_dir: Path) -> None:
    phys = PhysicsConfig()
    held = creep(pinched_plate(phys, cache_dir=cache_dir), np.array([0, 0, -0.6 * F_LIMIT, 0, 0, 0]))[0]
    soft = creep(pinched_plate(replace(phys, impratio=10.0), cache_dir=cache_dir),
                 np.array([0, 0, -0.6 * F_LIMIT, 0, 0, 0]))[0]
    slips = creep(pinched_plate(phys, cache_dir=cache_dir), np.array([0, 0, -1.2 * F_LIMIT, 0, 0, 0]))[0]
    assert held < 0.001  # m/s: under 0.1 mm per 0.1 s record, a tenth of the metric's pos_th
    assert soft > 2.0 * held  # the old impratio 10 let the same grasp creep three times as fast
    assert slips > 0.1  # above μ·N it lets go


def test_a_rim_pinch_resists_the_torque_a_flat_pad_does(cache_dir: Path) -> None:
    overlap = 0.008
    pad_limit = 2 * PhysicsConfig().object_friction * FRANKA.force_n * mean_radius(2 * FRANKA.geometry.pad_half_width, overlap)
    tau = slip_torque(pinched_plate(PhysicsConfig(), overlap=overlap, cache_dir=cache_dir))
    old = slip_torque(pinched_plate(replace(PhysicsConfig(), impratio=10.0), overlap=overlap, cache_dir=cache_dir))
    assert 0.9 * pad_limit < tau < 1.4 * pad_limit  # measured 1.20: MuJoCo's patch is a few points, not uniform
    assert old < 0.8 * pad_limit  # the old impratio 10 let a rim pinch creep round at two thirds of it
