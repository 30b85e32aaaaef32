"""The candidate sampler against analytic truths, an independent MuJoCo collision check, and EGAD."""

from __future__ import annotations

import json
from functools import cache
from pathlib import Path

import mujoco
import numpy as np
import pytest
import trimesh

from pbss_engine.errors import ConfigError, InputError
from pbss_engine.gripper.registry import Gripper, load_gripper
from pbss_engine.io.candidates import load_candidates, save_candidates
from pbss_engine.mesh.demo import demo_mesh
from pbss_engine.mesh.load import load_mesh
from pbss_engine.sampling import (
    Candidate,
    SamplerConfig,
    sample_candidates,
    search_candidates,
)
from pbss_engine.transforms import Pose, quat_to_mat

EGAD = (Path(__file__).resolve().parents[1] / "../shared/data/egad_eval").resolve()
BOX = (0.05, 0.03, 0.04)
SPHERE_R = 0.03
TUBE = (0.03, 0.04, 0.03)  # inner radius, outer radius, height [m]
TORUS = (0.035, 0.01)  # major, minor radius [m]: a 50 mm hole, 20 mm deep
MUG = (0.023, 0.028, 0.07)  # demo_mesh(): wall inner, outer radius, height [m]; bottom and handle below


@cache
def gripper(name: str = "franka_hand") -> Gripper:
    return load_gripper(name)


def tube_mesh() -> trimesh.Trimesh:
    r_in, r_out, h = TUBE
    return trimesh.creation.annulus(r_min=r_in, r_max=r_out, height=h, sections=64)


@cache
def candidates(shape: str, grip: str = "franka_hand", mode: str = "both") -> tuple[Candidate, ...]:
    mesh = {
        "box": lambda: trimesh.creation.box(BOX),
        "sphere": lambda: trimesh.creation.icosphere(subdivisions=4, radius=SPHERE_R),
        "tube": tube_mesh,
        "torus": lambda: trimesh.creation.torus(major_radius=TORUS[0], minor_radius=TORUS[1]),
        "mug": demo_mesh,
    }[shape]()
    if shape == "mug":  # default settings: what users of the demo see
        cfg = SamplerConfig(grasp_mode=mode)  # type: ignore[arg-type]
    else:  # the torus's hole wall is a small part of its surface: more samples to find it
        n = 500 if shape == "torus" else 200
        cfg = SamplerConfig(num_samples=n, grasp_mode=mode, seed=3)  # type: ignore[arg-type]
    return tuple(sample_candidates(mesh, gripper(grip).geometry, cfg))


def axes(c: Candidate) -> np.ndarray:
    """Columns: g_ref X, Y, Z in the object frame."""
    return quat_to_mat(c.gripper_in_object.quat)


# ---------------------------------------------------------------------------------------------
# Analytic truths


@pytest.mark.parametrize("grip", ["franka_hand", "robotiq_2f85"])
def test_box_closing_axis_is_a_face_normal_and_width_the_box(grip: str) -> None:
    cands = candidates("box", grip)
    assert len(cands) >= 30
    for c in cands:
        y = axes(c)[:, 1]
        k = int(np.argmax(np.abs(y)))
        assert abs(y[k]) > np.cos(np.deg2rad(1.0)), (c.id, y)
        assert c.width == pytest.approx(BOX[k], abs=1e-3), (c.id, c.width, BOX[k])
        assert c.mode == "outer"


def test_box_candidates_are_centred() -> None:
    """Both pads equidistant: the grasp centre lies on the box's mid-plane along the closing axis."""
    for c in candidates("box"):
        y = axes(c)[:, 1]
        assert abs(float(np.dot(c.gripper_in_object.pos, y))) < 1e-3


def test_sphere_closing_axis_passes_through_the_centre() -> None:
    cands = candidates("sphere")
    assert len(cands) >= 100
    for c in cands:
        p = np.asarray(c.gripper_in_object.pos)
        y = axes(c)[:, 1]
        miss = np.linalg.norm(p - np.dot(p, y) * y)  # distance of the centre from the closing line
        assert miss < 3e-3, (c.id, miss)
        assert c.width == pytest.approx(2 * SPHERE_R, abs=2e-3)


def test_tube_has_inner_candidates_within_the_stroke() -> None:
    inner = [c for c in candidates("tube") if c.mode == "inner"]
    assert len(inner) >= 10
    hand = gripper().geometry
    for c in inner:
        assert 2 * hand.finger_width < c.width <= hand.max_opening
        # wall to wall through the axis, where the finger's edges (at ±hand_height/2) meet the wall
        chord = 2 * np.sqrt(TUBE[0] ** 2 - (hand.hand_height / 2) ** 2)
        assert c.width == pytest.approx(chord, abs=2e-3)
        z = axes(c)[:, 2]
        assert abs(z[2]) > 0.5  # the fingers go in through the opening, not through the wall


def test_torus_has_inner_candidates_through_the_hole() -> None:
    """A 50 mm hole takes the closed franka fingers (21 x 38 mm, 43.4 mm across the corners) with
    ~3 mm to spare. The hole's wall is saddle-shaped (concave round the hole, convex along its
    axis), so only hands near its waist see both walls face them within the antipodal cone."""
    inner = candidates("torus", mode="inner")
    assert len(inner) >= 10
    hand = gripper().geometry
    for c in inner:
        assert 2 * hand.finger_width < c.width <= 2 * (TORUS[0] - TORUS[1]) + 1e-3
        assert abs(axes(c)[2, 2]) > 0.9  # in along the torus axis
    depths = {c.id: max_penetration("torus", "franka_hand", c) for c in inner[:60]}
    worst = max(depths, key=lambda k: depths[k])
    assert depths[worst] <= 1e-3, (worst, depths[worst])


@pytest.mark.parametrize("grip", ["franka_hand", "robotiq_2f85"])
def test_mug_has_inner_candidates_in_its_mouth(grip: str) -> None:
    """The demo mug's 46 mm mouth takes the closed franka fingers (21 x 38 mm: 43.4 mm across
    the corners, 45.4 mm with the 1 mm clearance) on the chord through its axis only; the palm
    must stay above the rim, so the pads reach at most ~37 mm (franka) below it."""
    inner = candidates("mug", grip, mode="inner")
    assert len(inner) >= 50, len(inner)
    hand = gripper(grip).geometry
    rim = MUG[2] / 2
    chord = 2 * np.sqrt(MUG[0] ** 2 - (hand.hand_height / 2) ** 2)  # where the finger's edges meet the wall
    for c in inner:
        assert c.width == pytest.approx(chord, abs=2e-3), c.id
        assert axes(c)[2, 2] > 0.99, c.id  # in from above, along the mug's axis
        assert c.gripper_in_object.pos[2] + hand.palm_z > rim, c.id  # the palm above the rim
    rng = np.random.default_rng(0)
    pick = rng.choice(len(inner), size=min(40, len(inner)), replace=False)
    depths = {inner[i].id: max_penetration("mug", grip, inner[i]) for i in pick}
    worst = max(depths, key=lambda k: depths[k])
    assert depths[worst] <= 1e-3, (worst, depths[worst])


# ---------------------------------------------------------------------------------------------
# Independent route: pose the gripper's MuJoCo model around the object, look for penetration


def _ring(body: mujoco.MjsBody, r_in: float, r_out: float, h: float, n: int = 48) -> None:
    """A tube wall as n box segments (convex pieces, analytic), axis z, centred at the origin."""
    half_t = (r_out - r_in) / 2
    r_mid = (r_in + r_out) / 2
    half_len = r_out * np.tan(np.pi / n)
    for i in range(n):
        a = 2 * np.pi * i / n
        body.add_geom(
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=[half_t, half_len, h / 2],
            pos=[r_mid * np.cos(a), r_mid * np.sin(a), 0.0],
            quat=[np.cos(a / 2), 0, 0, np.sin(a / 2)],
        )


def _object_geoms(shape: str, body: mujoco.MjsBody) -> None:
    if shape == "box":
        body.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[s / 2 for s in BOX])
    elif shape == "sphere":
        body.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[SPHERE_R, 0, 0])
    elif shape == "torus":  # 48 capsules along the ring: the hole at most 0.1 mm narrower
        big, small = TORUS
        n = 48
        for i in range(n):
            a0, a1 = 2 * np.pi * i / n, 2 * np.pi * (i + 1) / n
            body.add_geom(
                type=mujoco.mjtGeom.mjGEOM_CAPSULE, size=[small, 0, 0],
                fromto=[big * np.cos(a0), big * np.sin(a0), 0.0, big * np.cos(a1), big * np.sin(a1), 0.0],
            )
    elif shape == "mug":  # demo_mesh(): the wall as box segments, the bottom disk, the handle
        r_in, r_out, h = MUG
        _ring(body, r_in, r_out, h)
        body.add_geom(type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[r_out, 0.003, 0], pos=[0, 0, -0.032])
        body.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.003, 0.006, 0.0225], pos=[0.0305, 0, 0])
    else:
        _ring(body, *TUBE)


def _finger_qpos(m: mujoco.MjModel, name: str, per_finger: float) -> dict[str, float]:
    q = {f"g/finger_{s}": per_finger for s in ("left", "right")}
    for s in ("left", "right"):
        eq = f"g/{s}_pad_path"
        if mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_EQUALITY, eq) >= 0:
            c = m.eq(eq).data[:5]
            q[f"g/finger_{s}_path"] = float(np.polyval(c[::-1], per_finger))
    return q


def max_penetration(shape: str, grip: str, cand: Candidate) -> float:
    """Deepest gripper–object penetration [m] with the gripper at the candidate's pose."""
    world = mujoco.MjSpec()
    _object_geoms(shape, world.worldbody)
    pose = cand.gripper_in_object
    frame = world.worldbody.add_frame(pos=list(pose.pos), quat=list(pose.quat))
    gspec = gripper(grip).spec()
    frame.attach_body(gspec.body("g_ref"), "g/", "")
    m = world.compile()
    d = mujoco.MjData(m)
    j = m.joint("g/finger_left")
    per_finger = float(j.range[1]) if cand.mode == "outer" else 0.0
    for name, v in _finger_qpos(m, grip, per_finger).items():
        d.qpos[m.joint(name).qposadr[0]] = v
    mujoco.mj_forward(m, d)
    worst = 0.0
    for c in d.contact[: d.ncon]:
        b1, b2 = m.geom_bodyid[c.geom[0]], m.geom_bodyid[c.geom[1]]
        if (b1 == 0) != (b2 == 0):  # one geom on the object (world body), one on the gripper
            worst = max(worst, -float(c.dist))
    return worst


@pytest.mark.parametrize(
    ("shape", "grip"),
    [
        ("box", "franka_hand"),
        ("sphere", "franka_hand"),
        ("tube", "franka_hand"),
        ("box", "robotiq_2f85"),
        ("tube", "robotiq_2f85"),
    ],
)
def test_no_candidate_penetrates_the_object_in_mujoco(shape: str, grip: str) -> None:
    cands = candidates(shape, grip)
    assert cands
    rng = np.random.default_rng(0)
    pick = rng.choice(len(cands), size=min(60, len(cands)), replace=False)
    depths = {cands[i].id: max_penetration(shape, grip, cands[i]) for i in pick}
    worst = max(depths, key=lambda k: depths[k])
    assert depths[worst] <= 1e-3, (worst, depths[worst])


def test_a_colliding_pose_is_caught_by_the_check() -> None:
    """The checker itself: the hand pushed 2 cm into the box must register penetration."""
    c = candidates("box")[0]
    z = axes(c)[:, 2]
    pushed = Pose.from_arrays(np.asarray(c.gripper_in_object.pos) - 0.03 * z, c.gripper_in_object.quat)
    moved = Candidate(
        id="x", mode="outer", width=c.width, object_in_gripper=pushed.inverse(), gripper_in_object=pushed,
        sample_point=c.sample_point,
    )
    assert max_penetration("box", "franka_hand", moved) > 1e-3


# ---------------------------------------------------------------------------------------------
# Records, determinism, files


def test_poses_are_inverse_of_each_other() -> None:
    for c in candidates("box")[:20]:
        t = c.object_in_gripper.as_matrix() @ c.gripper_in_object.as_matrix()
        np.testing.assert_allclose(t, np.eye(4), atol=1e-9)


def test_deterministic_for_a_seed() -> None:
    mesh = trimesh.creation.box(BOX)
    hand = gripper().geometry
    a = sample_candidates(mesh, hand, SamplerConfig(num_samples=80, seed=5))
    b = sample_candidates(mesh, hand, SamplerConfig(num_samples=80, seed=5))
    assert [c.to_json() for c in a] == [c.to_json() for c in b]
    assert len({c.id for c in a}) == len(a)


def test_no_near_duplicates() -> None:
    cands = candidates("box")
    cfg = SamplerConfig()
    pos = np.array([c.gripper_in_object.pos for c in cands])
    rot = np.array([axes(c) for c in cands])
    for i in range(len(cands)):
        close = np.all(np.abs(pos - pos[i]) < cfg.dedup_pos, axis=1)
        same = np.all(np.abs(rot - rot[i]).reshape(len(cands), -1) < np.deg2rad(cfg.dedup_angle_deg), axis=1)
        assert (close & same).sum() == 1


def test_grasp_mode_selects_the_modes() -> None:
    assert {c.mode for c in candidates("tube", mode="inner")} == {"inner"}
    assert {c.mode for c in candidates("tube", mode="outer")} == {"outer"}


def test_bad_config_names_the_choices() -> None:
    with pytest.raises(ConfigError, match="outer, inner, both"):
        SamplerConfig(grasp_mode="sideways")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="unknown sampler option"):
        SamplerConfig.from_json({"num_sample": 3})


def test_candidates_json_round_trip(tmp_path: Path) -> None:
    cands = list(candidates("tube"))
    out = save_candidates(
        tmp_path / "c" / "candidates.json", cands,
        object_path="tube.obj", gripper_name="franka_hand", scale=1.0, config=SamplerConfig(),
    )
    doc = json.loads(out.read_text())
    assert doc["object"] == "tube.obj" and doc["gripper"] == "franka_hand" and doc["scale"] == 1.0
    first = doc["candidates"][0]
    assert set(first) >= {"id", "mode", "width", "object_in_gripper"}
    assert len(first["object_in_gripper"]["pos"]) == 3 and len(first["object_in_gripper"]["quat"]) == 4
    back = load_candidates(out)
    assert back.candidates == tuple(Candidate.from_json(c.to_json()) for c in cands)
    assert back.config == SamplerConfig()
    assert not list(out.parent.glob(".*.tmp"))
    with pytest.raises(InputError, match="pbss sample"):
        load_candidates(tmp_path / "missing.json")


# ---------------------------------------------------------------------------------------------
# Real meshes


@pytest.mark.parametrize("name", ["A0", "D4", "G2"])
def test_egad_objects_give_several_hundred_candidates(name: str) -> None:
    path = EGAD / f"{name}.obj"
    if not path.is_file():
        pytest.skip(f"EGAD evaluation set not found at {EGAD}")
    hand = gripper().geometry
    obj = load_mesh(path, fit_opening=hand.max_opening)
    res = search_candidates(obj.mesh, hand, SamplerConfig())
    assert res.count("outer") >= 300, res.count("outer")
    assert np.mean(res.off_centre) < 1e-3
