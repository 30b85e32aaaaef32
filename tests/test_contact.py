"""The contact model against analytic friction limits (a pinched plate, :mod:`pbss_engine.trials.contact_probe`)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from pbss_engine.gripper.registry import load_gripper
from pbss_engine.trials.contact_probe import creep, mean_radius, pinched_plate, slip_torque
from pbss_engine.trials.scene import PhysicsConfig

FRANKA = load_gripper("franka_hand")
F_LIMIT = 2 * PhysicsConfig().object_friction * FRANKA.force_n  # Coulomb: two pads, μ·F each [N]


@pytest.mark.parametrize("impratio", [10.0, 30.0])
def test_a_load_below_the_friction_limit_creeps_and_above_it_slips(impratio: float, cache_dir: Path) -> None:
    phys = replace(PhysicsConfig(), impratio=impratio)
    below = creep(pinched_plate(phys, cache_dir=cache_dir), np.array([0, 0, -0.6 * F_LIMIT, 0, 0, 0]))[0]
    above = creep(pinched_plate(phys, cache_dir=cache_dir), np.array([0, 0, -1.2 * F_LIMIT, 0, 0, 0]))[0]
    # m/s: a real pad holds still below μ·N; MuJoCo's soft friction creeps, as 1 / impratio
    # (measured 1.9 and 0.65 mm/s), under the metric's pos_th of 1 mm per 0.1 s record
    assert below < 0.006 * 10.0 / impratio
    assert above > 0.1  # above μ·N it lets go


def test_harder_friction_creeps_slower(cache_dir: Path) -> None:
    load = np.array([0, 0, -0.6 * F_LIMIT, 0, 0, 0])
    soft = creep(pinched_plate(replace(PhysicsConfig(), impratio=10.0), cache_dir=cache_dir), load)[0]
    hard = creep(pinched_plate(replace(PhysicsConfig(), impratio=30.0), cache_dir=cache_dir), load)[0]
    assert hard < 0.5 * soft


def test_a_rim_pinch_resists_the_torque_a_flat_pad_does_with_harder_friction(cache_dir: Path) -> None:
    overlap = 0.008
    pad_limit = 2 * PhysicsConfig().object_friction * FRANKA.force_n * mean_radius(2 * FRANKA.geometry.pad_half_width, overlap)
    hard = slip_torque(pinched_plate(replace(PhysicsConfig(), impratio=30.0), overlap=overlap, cache_dir=cache_dir))
    soft = slip_torque(pinched_plate(replace(PhysicsConfig(), impratio=10.0), overlap=overlap, cache_dir=cache_dir))
    # torsional 0.003: measured 1.20 and 0.69 of the flat-pad limit (MuJoCo's patch is a few points)
    assert 0.9 * pad_limit < hard < 1.4 * pad_limit
    assert soft < 0.8 * pad_limit  # impratio 10 lets a rim pinch creep round at two thirds of it
