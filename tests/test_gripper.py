from __future__ import annotations

import numpy as np
import pytest

from conftest import data_path
from pbss_engine.errors import GripperError
from pbss_engine.gripper import (
    CTRL_CLOSED,
    CTRL_OPEN,
    FINGER_ACTUATOR,
    LIFT_ACTUATOR,
    gripper_names,
    load_gripper,
    pad_midpoint,
)


@pytest.mark.parametrize("name", ["franka_hand", "robotiq_2f85"])
def test_builtin_convention(name: str) -> None:
    g = load_gripper(name)
    m = g.spec().compile()
    assert m.actuator(FINGER_ACTUATOR).ctrlrange.tolist() == [0.0, 255.0]
    assert m.actuator(LIFT_ACTUATOR).ctrlrange.tolist() == pytest.approx([0.0, 0.10])
    # with the fingers closed the pad midpoint is at the g_ref origin (within 1 mm)
    assert np.linalg.norm(pad_midpoint(m, CTRL_CLOSED)) < 1e-3
    geo = g.geometry
    assert geo.palm_z > 0 > geo.tip_z_open  # +Z points from the fingertips to the palm
    assert geo.min_opening < 1e-3


def test_builtin_sizes_match_real_hands() -> None:
    franka = load_gripper("franka_hand").geometry
    robotiq = load_gripper("robotiq_2f85").geometry
    assert franka.max_opening == pytest.approx(0.080, abs=1e-3)
    assert robotiq.max_opening == pytest.approx(0.085, abs=1.5e-3)
    assert load_gripper("franka_hand").force_n == 70.0


def test_robotiq_pads_follow_the_linkage_path() -> None:
    """Open pads sit ~13 mm nearer the palm than closed ones, as on the real 4-bar hand."""
    m = load_gripper("robotiq_2f85").spec().compile()
    rise = pad_midpoint(m, CTRL_OPEN)[2] - pad_midpoint(m, CTRL_CLOSED)[2]
    assert rise == pytest.approx(0.013, abs=1.5e-3)


def test_unknown_gripper_lists_valid_names() -> None:
    with pytest.raises(GripperError) as e:
        load_gripper("panda_hand_v9")
    for n in gripper_names():
        assert n in str(e.value)


def test_missing_mjcf_path() -> None:
    with pytest.raises(GripperError, match="does not exist"):
        load_gripper("/nonexistent/hand.xml")


@pytest.mark.parametrize(
    ("folder", "xml", "opening"),
    [("franka_emika_panda", "hand.xml", 0.080), ("robotiq_2f85", "2f85.xml", 0.085)],
)
def test_menagerie_import_standardises(folder: str, xml: str, opening: float) -> None:
    path = data_path("grippers", "menagerie", folder, xml)
    g = load_gripper(str(path))
    m = g.spec().compile()
    assert np.linalg.norm(pad_midpoint(m, CTRL_CLOSED)) < 1e-3
    assert g.geometry.max_opening == pytest.approx(opening, abs=2e-3)
    assert g.geometry.palm_z > 0 > g.geometry.tip_z_open
    # 0 = open, 255 = closed after remapping, whatever the original convention was
    assert pad_midpoint(m, CTRL_OPEN)[2] >= pad_midpoint(m, CTRL_CLOSED)[2] - 2e-3
    assert m.joint("lift") is not None


def test_menagerie_by_name_offline(monkeypatch: pytest.MonkeyPatch) -> None:
    root = data_path("grippers", "menagerie")
    monkeypatch.setenv("MENAGERIE_ROOT", str(root))
    g = load_gripper("menagerie:robotiq_2f85/2f85")
    assert g.geometry.max_opening == pytest.approx(0.085, abs=2e-3)
