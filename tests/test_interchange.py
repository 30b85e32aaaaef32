"""Other tools' grasp files, built as each format's public documentation and loader describe them.

What the loaders expect, written down (docs/interchange.md has the sources):

- ACRONYM ``acronym_tools.load_grasps``: ``.h5`` → ``np.array(f["grasps/transforms"])`` (n, 4, 4) and
  ``np.array(f["grasps/qualities/flex/object_in_gripper"])`` (n,); ``.json`` → ``transforms`` and
  ``quality_flex_object_in_gripper``. ``load_mesh``: ``object/file`` (a path under a mesh root,
  joined with ``os.path.join``) and ``object/scale`` (``.json``: ``object``, ``object_scale``).
  Poses: the Panda hand frame (origin at the hand, +Z the approach, fingers closing along X).
- GraspGen's dataset JSON: ``object.file`` (relative to the object dataset root), ``object.scale``,
  ``grasps.transforms`` (n, 4, 4, the gripper's base link) and ``grasps.object_in_gripper``, a mask
  used as ``grasps[mask]`` and ``grasps[~mask]`` — so it must be booleans.
- MultiGripperGrasp's JSON: ``gripper``, ``object_id``, ``pose`` (n, 7: position, quaternion
  scalar first as Isaac Sim's, the gripper in the object frame), ``result`` (1 passed, 0 failed).

These tests need no simulation; test_validate.py runs the trials.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import h5py
import numpy as np
import pytest

from pbss_engine.errors import InputError
from pbss_engine.gripper.frames import check_transforms, from_gref, gripper_frames, to_gref
from pbss_engine.gripper.registry import load_gripper, pad_midpoint
from pbss_engine.io.interchange import detect_format, read_grasps
from pbss_engine.transforms import mat_to_quat, quat_to_mat

PANDA_TCP = 0.1034  # m: the pad midpoint along the Panda hand frame's +Z


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=4)
    return quat_to_mat(q / np.linalg.norm(q))


def panda_pose(approach: np.ndarray, closing: np.ndarray, pad_midpoint_at: np.ndarray) -> np.ndarray:
    """ACRONYM's Panda hand frame for a grasp: +Z the approach, X the closing axis, the hand origin
    0.1034 m behind the pad midpoint."""
    z = approach / np.linalg.norm(approach)
    x = closing / np.linalg.norm(closing)
    t = np.eye(4)
    t[:3, 0], t[:3, 1], t[:3, 2] = x, np.cross(z, x), z
    t[:3, 3] = pad_midpoint_at - PANDA_TCP * z
    return t


def random_panda_grasps(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    out = np.tile(np.eye(4), (n, 1, 1))
    for i in range(n):
        out[i, :3, :3] = random_rotation(rng)
        out[i, :3, 3] = rng.uniform(-0.1, 0.1, 3)
    return out


def write_acronym_h5(path: Path, transforms: np.ndarray, success: np.ndarray, *, mesh: str = "meshes/box.obj",
                     scale: float = 1.0, gripper: str | None = "panda") -> Path:
    with h5py.File(path, "w") as f:
        f.create_dataset("grasps/transforms", data=transforms)
        f.create_dataset("grasps/qualities/flex/object_in_gripper", data=success.astype(np.float64))
        f.create_dataset("object/file", data=mesh, dtype=h5py.string_dtype())
        f.create_dataset("object/scale", data=scale)
        if gripper:
            f.create_dataset("gripper/type", data=gripper, dtype=h5py.string_dtype())
    return path


# -- frames declared by the grippers -------------------------------------------------------------


def test_franka_declares_acronyms_panda_frame() -> None:
    frames = gripper_frames(load_gripper("franka_hand"))
    assert frames.for_format("acronym") == "acronym"
    panda_in_gref = from_gref(np.eye(4)[None], frames.get("acronym"))[0]  # the Panda frame seen from g_ref
    np.testing.assert_allclose(panda_in_gref[:3, 3], [0, 0, PANDA_TCP], atol=1e-12)  # the hand, behind the pads
    np.testing.assert_allclose(panda_in_gref[:3, 2], [0, 0, -1], atol=1e-12)  # approach = −Z of g_ref
    assert abs(abs(panda_in_gref[:3, 0] @ [0, 1, 0]) - 1) < 1e-12  # closing along X = g_ref's Y
    assert "Panda" in frames.get("acronym").doc


def test_franka_hand_in_the_acronym_frame_matches_acronyms_gripper_marker() -> None:
    """ACRONYM's ``create_gripper_marker`` draws the Panda hand in its frame: the palm bar at
    z = 0.066 m, the open fingers at x = ±0.041 m reaching z = 0.112 m. PBSS's franka_hand, put in
    the declared frame, lands there (palm face, fingertips, open pads' inner faces)."""
    g = load_gripper("franka_hand")
    hand = g.geometry
    f = gripper_frames(g).get("acronym")
    pts_gref = np.array([[0, 0, hand.palm_z, 1], [0, 0, hand.tip_z_open, 1], [0, hand.max_opening / 2, 0, 1]])
    pts = (f.gref_in_frame @ pts_gref.T).T[:, :3]  # g_ref coordinates -> ACRONYM's
    assert pts[0, 2] == pytest.approx(0.066, abs=1e-3)  # palm
    assert pts[1, 2] == pytest.approx(0.112, abs=1e-3)  # fingertips
    assert abs(pts[2, 0]) == pytest.approx(0.041, abs=1.5e-3)  # fingers open, along ACRONYM's X


def test_robotiq_declares_tcp_and_base_and_no_acronym_frame() -> None:
    frames = gripper_frames(load_gripper("robotiq_2f85"))
    assert {"tcp", "base"} <= set(frames.names)
    assert frames.for_format("acronym") is None  # ACRONYM is a Panda dataset
    tcp = from_gref(np.eye(4)[None], frames.get("tcp"))[0]
    np.testing.assert_allclose(tcp[:3, 3], 0, atol=1e-12)
    np.testing.assert_allclose(tcp[:3, 2], [0, 0, -1], atol=1e-12)  # +Z the approach
    base = from_gref(np.eye(4)[None], frames.get("base"))[0]
    np.testing.assert_allclose(base[:3, 3], [0, 0, 0.1479], atol=1e-12)


def test_pbss_pad_midpoint_is_g_ref_origin_of_the_franka_model() -> None:
    """The frame statement rests on g_ref's origin being the closed pad midpoint in the MJCF itself."""
    g = load_gripper("franka_hand")
    model = g.spec().compile()
    np.testing.assert_allclose(pad_midpoint(model), 0.0, atol=1e-3)


def test_frames_round_trip_to_1e_12() -> None:
    t = random_panda_grasps(50)
    f = gripper_frames(load_gripper("franka_hand")).get("acronym")
    np.testing.assert_allclose(from_gref(to_gref(t, f), f), t, atol=1e-12)


def test_unknown_frame_names_the_choices() -> None:
    with pytest.raises(InputError, match="--frame.*g_ref, acronym"):
        gripper_frames(load_gripper("franka_hand")).get("tcp")


# -- the geometric check of the conversion --------------------------------------------------------


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_acronym_grasp_centred_on_a_face_puts_the_pads_on_the_centre_plane(seed: int, tmp_path: Path) -> None:
    """A box 40 × 60 × 50 mm; an ACRONYM Panda grasp from above, fingers closing on the ±Y faces,
    centred on them. Read back in g_ref, the pad midpoint lies on the box's centre plane y = 0 and
    the closing axis (g_ref Y) is the faces' normal — for any pose of the box in its mesh frame."""
    rng = np.random.default_rng(seed)
    box_in_obj = np.eye(4)
    box_in_obj[:3, :3] = random_rotation(rng) if seed else np.eye(3)
    box_in_obj[:3, 3] = rng.uniform(-0.05, 0.05, 3) if seed else 0.0
    grasp_in_box = panda_pose(np.array([0.0, 0.0, -1.0]), np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 0.005]))
    t = box_in_obj @ grasp_in_box
    p = write_acronym_h5(tmp_path / "g.h5", t[None], np.ones(1))
    gref = read_grasps(p).transforms[0]
    in_box = np.linalg.inv(box_in_obj) @ gref
    assert abs(in_box[1, 3]) < 1e-12  # on the centre plane between the ±Y faces
    np.testing.assert_allclose(in_box[:3, 3], [0, 0, 0.005], atol=1e-12)
    assert abs(abs(in_box[:3, 1] @ [0, 1, 0]) - 1) < 1e-12  # closing along the face normal
    np.testing.assert_allclose(in_box[:3, 2], [0, 0, 1], atol=1e-12)  # g_ref +Z towards the palm: up


# -- readers --------------------------------------------------------------------------------------


def test_acronym_h5_as_its_loader_reads_it(tmp_path: Path) -> None:
    t = random_panda_grasps(20)
    ok = (np.arange(20) % 3 == 0).astype(float)
    p = write_acronym_h5(tmp_path / "Box_abc_0.01.h5", t, ok, scale=0.01)
    g = read_grasps(p)
    assert (g.format, g.frame, g.gripper, g.object_file, g.scale) == ("acronym", "acronym", "franka_hand",
                                                                     "meshes/box.obj", 0.01)
    np.testing.assert_array_equal(g.labels, ok > 0.5)
    np.testing.assert_allclose(g.raw_transforms, t)
    f = gripper_frames(load_gripper("franka_hand")).get("acronym")
    np.testing.assert_allclose(g.transforms, t @ f.gref_in_frame, atol=1e-15)


def test_acronym_json_as_its_loader_reads_it(tmp_path: Path) -> None:
    t = random_panda_grasps(5)
    doc = {"transforms": t.tolist(), "quality_flex_object_in_gripper": [1, 0, 1, 0, 0],
           "object": "meshes/Mug/abc.obj", "object_scale": 0.02}
    p = tmp_path / "Mug_abc_0.02.json"
    p.write_text(json.dumps(doc))
    g = read_grasps(p)  # the file names no gripper: ACRONYM's grasps are all the Panda's
    assert g.gripper == "franka_hand"
    assert (g.format, g.frame, g.object_file, g.scale) == ("acronym", "acronym", "meshes/Mug/abc.obj", 0.02)
    assert g.labels is not None and g.labels.tolist() == [True, False, True, False, False]


def test_a_file_naming_no_gripper_needs_one(tmp_path: Path) -> None:
    doc = {"object": {"file": "box.obj", "scale": 1.0}, "grasps": {"transforms": random_panda_grasps(2).tolist()}}
    (tmp_path / "g.json").write_text(json.dumps(doc))
    with pytest.raises(InputError, match="--gripper"):
        read_grasps(tmp_path / "g.json")
    np.save(tmp_path / "p.npy", random_panda_grasps(2))
    with pytest.raises(InputError, match="--gripper"):
        read_grasps(tmp_path / "p.npy", frame="acronym")


def test_graspgen_json(tmp_path: Path) -> None:
    t = random_panda_grasps(6, seed=3)
    doc = {"object": {"file": "objs/box.obj", "scale": 1.0},
           "grasps": {"transforms": t.tolist(), "object_in_gripper": [True, False] * 3}}
    p = tmp_path / "box.json"
    p.write_text(json.dumps(doc))
    g = read_grasps(p, gripper="franka_hand")
    assert (g.format, g.frame, g.object_file) == ("graspgen", "acronym", "objs/box.obj")
    assert g.labels is not None and g.labels.tolist() == [True, False] * 3
    # for the 2F-85 GraspGen's transforms are the base link: the declared frame says so
    assert read_grasps(p, gripper="robotiq_2f85").frame == "base"


def test_mgg_json_pose_is_position_and_wxyz(tmp_path: Path) -> None:
    t = random_panda_grasps(4, seed=5)
    pose = np.concatenate([t[:, :3, 3], mat_to_quat(t[:, :3, :3])], axis=1)
    doc = {"gripper": "franka_panda", "object_id": "box", "pose": pose.tolist(), "result": [1, 0, 0, 1]}
    p = tmp_path / "franka_panda-box.json"
    p.write_text(json.dumps(doc))
    g = read_grasps(p)
    assert (g.format, g.gripper, g.object_file) == ("mgg", "franka_hand", "box")
    np.testing.assert_allclose(g.raw_transforms, t, atol=1e-12)
    assert g.labels is not None and g.labels.tolist() == [True, False, False, True]


def test_npy_needs_a_frame(tmp_path: Path) -> None:
    p = tmp_path / "poses.npy"
    t = random_panda_grasps(3)
    np.save(p, t)
    with pytest.raises(InputError, match="--frame"):
        read_grasps(p, gripper="franka_hand")
    np.testing.assert_allclose(read_grasps(p, frame="g_ref").transforms, t)
    a = read_grasps(p, frame="acronym", gripper="franka_hand")
    assert a.frame == "acronym" and a.labels is None


def test_formats_are_detected(tmp_path: Path) -> None:
    p = write_acronym_h5(tmp_path / "a.h5", random_panda_grasps(2), np.ones(2))
    assert detect_format(p) == "acronym"
    (tmp_path / "b.json").write_text(json.dumps({"pose": [[0, 0, 0, 1, 0, 0, 0]]}))
    assert detect_format(tmp_path / "b.json") == "mgg"
    (tmp_path / "c.json").write_text(json.dumps({"grasps": {"transforms": [np.eye(4).tolist()]}}))
    assert detect_format(tmp_path / "c.json") == "graspgen"


def test_reading_2000_grasps(tmp_path: Path) -> None:
    """ACRONYM's files hold 2,000 grasps each (its loader's docstring): all come back, in order."""
    t = random_panda_grasps(2000, seed=7)
    p = write_acronym_h5(tmp_path / "big.h5", t, np.ones(2000))
    g = read_grasps(p)
    assert g.transforms.shape == (2000, 4, 4)
    np.testing.assert_allclose(g.raw_transforms, t)


# -- bad transforms ------------------------------------------------------------------------------


def test_non_rigid_and_nan_transforms_are_refused() -> None:
    t = random_panda_grasps(3)
    scaled = t.copy()
    scaled[1, :3, :3] *= 2.0
    with pytest.raises(InputError, match="transform 1 is not a rigid transform"):
        check_transforms(scaled, where="x")
    mirrored = t.copy()
    mirrored[2, :3, 0] *= -1
    with pytest.raises(InputError, match="transform 2 is not a rigid transform"):
        check_transforms(mirrored, where="x")
    nan = t.copy()
    nan[0, 0, 3] = np.nan
    with pytest.raises(InputError, match="transform 0 holds NaN"):
        check_transforms(nan, where="x")
    with pytest.raises(InputError, match=r"shape \(n, 4, 4\)"):
        check_transforms(np.zeros((3, 3, 3)), where="x")


def test_relative_mesh_path(tmp_path: Path) -> None:
    from pbss_engine.io.interchange import relative_mesh_path

    (tmp_path / "m" / "Mug").mkdir(parents=True)
    mesh = tmp_path / "m" / "Mug" / "a.obj"
    mesh.write_text("")
    assert relative_mesh_path(str(mesh), tmp_path / "m") == "Mug/a.obj"
    assert os.path.join(tmp_path / "m", "Mug/a.obj") == str(mesh)
    assert relative_mesh_path(str(mesh), None) == "a.obj"
    with pytest.raises(InputError, match="--mesh-root"):
        relative_mesh_path(str(mesh), tmp_path / "elsewhere")


def test_an_imported_hand_declares_frames_by_site_or_numeric(tmp_path: Path) -> None:
    """A user's MJCF marks its own frames: a site in the model's coordinates, or a numeric."""
    from conftest import PARALLEL_JAW_MJCF

    xml = PARALLEL_JAW_MJCF.replace(
        "<!--actuators-->",
        '<actuator><position name="grip" tendon="split" ctrlrange="0 0.04" kp="500" forcerange="-30 30"/></actuator>'
        '<custom><numeric name="pbss_frame:mine" data="0 0 0.1 1 0 0 0"/>'
        '<text name="pbss_formats" data="mgg=base"/></custom>')
    # the palm's top face, +Z the approach (pointing at the fingers): 180° about X
    xml = xml.replace('<geom type="box" size="0.02 0.05 0.01"/>',
                      '<geom type="box" size="0.02 0.05 0.01"/><site name="pbss_frame:base" pos="0 0 0.01" quat="0 1 0 0"/>', 1)
    (tmp_path / "hand.xml").write_text(xml)
    g = load_gripper(str(tmp_path / "hand.xml"))
    frames = gripper_frames(g)
    assert {"mine", "base"} <= set(frames.names) and frames.for_format("mgg") == "base"
    base_in_gref = from_gref(np.eye(4)[None], frames.get("base"))[0]
    np.testing.assert_allclose(base_in_gref[:3, 2], [0, 0, -1], atol=1e-9)  # approach = −Z of g_ref
    # the pads of this hand are 40 mm below the palm's centre (fingers' centres): the site 10 mm above it
    model = g.spec().compile()
    assert base_in_gref[2, 3] - float(pad_midpoint(model)[2]) == pytest.approx(0.05, abs=2e-3)
