from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
import pytest

from conftest import data_path
from grippers import GRIPPER_DIR
from pbss_engine.errors import GripperError
from pbss_engine.gripper.registry import (
    CTRL_CLOSED,
    CTRL_OPEN,
    FINGER_ACTUATOR,
    LIFT_ACTUATOR,
    gripper_names,
    load_gripper,
    pad_midpoint,
)


@pytest.mark.parametrize("name", gripper_names())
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


def test_the_registry_is_the_grippers_folder() -> None:
    assert gripper_names() == sorted(p.stem for p in GRIPPER_DIR.glob("*.xml"))
    assert {"franka_hand", "robotiq_2f85"} <= set(gripper_names())


@pytest.mark.parametrize("name", gripper_names())
def test_builtin_facts_come_from_the_file(name: str) -> None:
    """Description (custom text pbss_description) and grip force (half the finger actuator's
    forcerange) are read from the MJCF, nothing typed beside it."""
    g = load_gripper(name)
    assert Path(g.source).name == f"{name}.xml"  # grippers/ or a $PBSS_GRIPPERS folder
    spec = mujoco.MjSpec.from_file(g.source)
    assert g.description == {t.name: t.data for t in spec.texts}["pbss_description"]
    assert g.force_n == pytest.approx(0.5 * float(np.abs(spec.actuator(FINGER_ACTUATOR).forcerange).max()))
    assert g.force_n > 0 and g.description


def test_a_new_gripper_is_one_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from pbss_engine.gripper import registry as gmod

    xml = (GRIPPER_DIR / "franka_hand.xml").read_text()
    mine = xml.replace('data="Franka Emika Panda Hand"', 'data="my strong hand"').replace(
        'forcerange="-140 140"', 'forcerange="-300 300"')
    assert mine != xml
    (tmp_path / "franka_hand.xml").write_text(xml)
    (tmp_path / "my_hand.xml").write_text(mine)
    monkeypatch.setattr(gmod, "GRIPPER_DIR", tmp_path)
    assert gmod.gripper_names() == ["franka_hand", "my_hand"]
    g = gmod.load_gripper("my_hand")
    assert (g.name, g.description, g.force_n) == ("my_hand", "my strong hand", 150.0)
    assert g.geometry.max_opening == pytest.approx(load_gripper("franka_hand").geometry.max_opening)
    (tmp_path / "bare.xml").write_text(mine.replace('<text name="pbss_description" data="my strong hand"/>', ""))
    with pytest.raises(GripperError, match="pbss_description"):
        gmod.load_gripper("bare")


@pytest.mark.slow
def test_a_users_gripper_folder_joins_the_registry_end_to_end(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                              capsys: pytest.CaptureFixture[str]) -> None:
    """One MJCF dropped into a folder named by $PBSS_GRIPPERS, no other edit: listed by `pbss
    grippers`, loaded by name with the file's description and force, and run by `pbss run`."""
    import json

    import trimesh

    from pbss_engine.cli import main

    hands = tmp_path / "hands"
    hands.mkdir()
    xml = (GRIPPER_DIR / "franka_hand.xml").read_text()
    (hands / "my_hand.xml").write_text(xml.replace('data="Franka Emika Panda Hand"', 'data="my strong hand"')
                                       .replace('forcerange="-140 140"', 'forcerange="-300 300"'))
    monkeypatch.setenv("PBSS_GRIPPERS", str(hands))
    assert "my_hand" in gripper_names() and "franka_hand" in gripper_names()
    assert main(["grippers", "--json"]) == 0
    listed = {g["name"]: g for g in json.loads(capsys.readouterr().out)}
    assert (listed["my_hand"]["description"], listed["my_hand"]["force_n"]) == ("my strong hand", 150.0)
    mesh = tmp_path / "box.obj"
    trimesh.creation.box((0.04, 0.03, 0.05)).export(mesh)
    out = tmp_path / "run"
    assert main(["run", str(mesh), "--gripper", "my_hand", "--max-candidates", "2", "--samples", "40",
                 "--workers", "1", "--quiet", "--out", str(out), "--cache", str(tmp_path / "cache")]) == 0
    run = json.loads((out / "run.json").read_text())
    assert run["gripper"]["name"] == "my_hand" and run["gripper"]["force_n"] == 150.0
    assert run["gripper"]["source"] == str(hands / "my_hand.xml") and run["trials"] == 2
    # a name taken twice, or a folder that is not one, is one clear error
    (hands / "franka_hand.xml").write_text(xml)
    with pytest.raises(GripperError, match="two registry folders"):
        load_gripper("my_hand")
    monkeypatch.setenv("PBSS_GRIPPERS", str(tmp_path / "nowhere"))
    with pytest.raises(GripperError, match="PBSS_GRIPPERS names .* not a folder"):
        gripper_names()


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
