"""Labels that hold on real objects: outcome reasons, confirmed discovered grasps, mass of hollow and
open meshes, and the sampler deciding what is too large (docs/labels.md)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh

from pbss_engine import cli
from pbss_engine.config import load_config
from pbss_engine.errors import MeshError
from pbss_engine.gripper.registry import load_gripper
from pbss_engine.io.grasps import read_grasps_h5, read_grasps_xml
from pbss_engine.mesh.demo import demo_mesh, demo_object, real_mug_mesh
from pbss_engine.mesh.load import object_from_trimesh
from pbss_engine.mesh.mass import mass_properties, mass_trust
from pbss_engine.metric import HELD_M, HELD_RAD, Outcome, Reason, explain
from pbss_engine.orchestration import run_folder as pipeline
from pbss_engine.orchestration import stages
from pbss_engine.transforms import axis_angle_quat

# -- outcome reasons ------------------------------------------------------------------------------


def _poses(dp: float, angle: float, n: int = 9) -> np.ndarray:
    """(n, 7) poses moving linearly to ``dp`` [m] along X and turning to ``angle`` [rad] about Y."""
    out = np.zeros((n, 7))
    for i, s in enumerate(np.linspace(0.0, 1.0, n)):
        out[i, :3] = [s * dp, 0.0, 0.0]
        out[i, 3:] = axis_angle_quat(np.array([0.0, 1.0, 0.0]), s * angle)
    return out


@pytest.mark.parametrize(
    ("dp", "angle", "contacts", "outcome", "reason"),
    [
        (0.0, 0.0, (1, 1, 0), Outcome.GOOD, Reason.NONE),
        (0.05, 0.0, (0, 0, 0), Outcome.FALL, Reason.DROPPED),
        (0.05, 0.0, (1, 0, 0), Outcome.FALL, Reason.DROPPED),  # one finger is no grasp
        (0.05, np.deg2rad(25.0), (1, 1, 0), Outcome.FALL, Reason.PIVOTED),  # the rim pinch of issue 13
        (0.05, 0.0, (1, 1, 0), Outcome.FALL, Reason.SLID),
        (2 * HELD_M, 0.5 * HELD_RAD, (1, 1, 0), Outcome.BAD, Reason.SLID),
        (0.5 * HELD_M, 2 * HELD_RAD, (1, 1, 0), Outcome.DISCOVERED, Reason.PIVOTED),
        (0.5 * HELD_M, 0.5 * HELD_RAD, (1, 1, 0), Outcome.BAD, Reason.CREPT),
        (0.0, 0.0, (1, 1, 0), Outcome.UNSTABLE, Reason.UNSTABLE),
    ],
)
def test_every_trial_that_is_not_good_says_why(dp: float, angle: float, contacts: tuple[int, int, int],
                                               outcome: Outcome, reason: Reason) -> None:
    poses = _poses(dp, angle)
    c = np.tile(np.array(contacts, np.int16), (len(poses), 1))
    e = explain(poses, c, outcome)
    assert e.reason is reason
    assert e.translation == pytest.approx(dp, abs=1e-12)
    assert e.rotation == pytest.approx(angle, abs=1e-7)
    assert e.contacts_end == contacts
    j = e.to_json()
    assert j["reason"] == reason.value and j["finger_contacts_end"] == list(contacts)


# -- mass of what is really there -----------------------------------------------------------------

SECTIONS = 64


def _polygon_area(r: float) -> float:
    return 0.5 * SECTIONS * r * r * np.sin(2 * np.pi / SECTIONS)


def open_cup() -> tuple[trimesh.Trimesh, float, np.ndarray]:
    """A 76 mm cup with 3 mm walls and half its lip (the rim's top faces where x > 0) missing: not
    watertight (without any lip its inner and outer walls would be two bodies).
    Returns the mesh, its wall volume [m³] and its COM [m] (exact, for the polygonal sections)."""
    r_in, r_out, height, bottom = 0.035, 0.038, 0.09, 0.004
    wall = trimesh.creation.annulus(r_min=r_in, r_max=r_out, height=height, sections=SECTIONS)
    base = trimesh.creation.cylinder(radius=r_out, height=bottom, sections=SECTIONS)
    base.apply_translation([0.0, 0.0, -height / 2 + bottom / 2])
    cup = trimesh.boolean.union([wall, base], engine="manifold")
    lip = (np.isclose(cup.triangles[:, :, 2], height / 2).all(axis=1) & (cup.face_normals[:, 2] > 0.99)
           & (cup.triangles[:, :, 0] > -1e-9).all(axis=1))
    cup.update_faces(~lip)
    cup.remove_unreferenced_vertices()
    v_wall = (_polygon_area(r_out) - _polygon_area(r_in)) * height
    v_base = _polygon_area(r_in) * bottom
    com_z = v_base * (-height / 2 + bottom / 2) / (v_wall + v_base)
    return cup, v_wall + v_base, np.array([0.0, 0.0, com_z])


def hollow_box() -> tuple[trimesh.Trimesh, float, np.ndarray]:
    """A closed 60 × 50 × 40 mm box with 3 mm walls (an inner, inverted shell) whose top face is
    split at its edge midpoints, as CAD exports do: T-junctions, so not watertight."""
    outer, wall = np.array([0.06, 0.05, 0.04]), 0.003
    box = trimesh.creation.box(outer)
    top = box.face_normals[:, 2] > 0.99
    hx, hy, hz = outer / 2
    v = [*box.vertices, [0, 0, hz], [hx, 0, hz], [-hx, 0, hz], [0, hy, hz], [0, -hy, hz]]
    corner = {tuple(np.sign(box.vertices[i, :2]).astype(int)): int(i) for i in np.unique(box.faces[top])}
    a, b, c, d = corner[(1, 1)], corner[(-1, 1)], corner[(-1, -1)], corner[(1, -1)]
    mid, xp, xm, yp, ym = range(len(box.vertices), len(box.vertices) + 5)
    quads = [(a, yp, mid, xp), (yp, b, xm, mid), (mid, xm, c, ym), (xp, mid, ym, d)]
    tris = [t for q in quads for t in ((q[0], q[1], q[2]), (q[0], q[2], q[3]))]
    shell = trimesh.Trimesh(np.array(v), np.vstack([box.faces[~top], tris]), process=False)
    shell.fix_normals()
    inner = trimesh.creation.box(outer - 2 * wall)
    inner.invert()
    return trimesh.util.concatenate([shell, inner]), float(np.prod(outer) - np.prod(outer - 2 * wall)), np.zeros(3)


@pytest.mark.parametrize("shape", [open_cup, hollow_box])
def test_hollow_and_open_meshes_weigh_their_walls(shape) -> None:  # type: ignore[no-untyped-def]
    mesh, volume, com = shape()
    obj = object_from_trimesh(mesh, name=shape.__name__)
    assert not obj.watertight
    props = mass_properties(obj, 1000.0)
    assert props.method == "capped"
    assert props.mass == pytest.approx(1000.0 * volume, rel=0.10)
    assert np.linalg.norm(np.asarray(props.com) - com) < 0.002
    hull = obj.mesh.convex_hull.volume * 1000.0
    assert hull > 3 * props.mass  # what PBSS used to simulate: the solid hull, 3-5x too heavy


def test_a_watertight_mesh_keeps_its_mass_properties() -> None:
    obj = object_from_trimesh(demo_mesh(), name="mug")
    assert obj.watertight
    props = mass_properties(obj, 400.0)
    solid = obj.mesh.copy()
    solid.density = 400.0
    assert props.method == "mesh"
    assert props.mass == float(solid.mass)
    assert props.com == tuple(float(x) for x in solid.center_mass)
    assert props.inertia == tuple(float(x) for x in np.asarray(solid.moment_inertia).ravel())


def test_a_given_mass_scales_the_inertia() -> None:
    obj = object_from_trimesh(demo_mesh(), name="mug")
    a = mass_properties(obj, 400.0)
    b = mass_properties(obj, 400.0, mass=0.2)
    assert b.mass == 0.2 and b.com == a.com
    np.testing.assert_allclose(b.inertia, np.asarray(a.inertia) * 0.2 / a.mass, rtol=1e-12)


def _sheet_cup() -> trimesh.Trimesh:
    cyl = trimesh.creation.cylinder(radius=0.04, height=0.1, sections=SECTIONS)
    cyl.update_faces(~(cyl.face_normals[:, 2] > 0.99))
    cyl.remove_unreferenced_vertices()
    return cyl


def test_an_open_surface_without_thickness_is_refused_naming_mass_and_density(tmp_path: Path) -> None:
    obj = object_from_trimesh(_sheet_cup(), name="sheet")
    assert mass_trust(obj)[0] == "open"
    with pytest.raises(MeshError, match="--mass KG.*--density"):
        mass_properties(obj, 400.0)
    shell = mass_properties(obj, 400.0, mass=0.05)
    assert shell.method == "shell" and shell.mass == 0.05
    # a thin cylindrical shell of radius R: I_zz = m R² for the wall, m R² / 2 for the bottom
    izz = np.asarray(shell.inertia).reshape(3, 3)[2, 2]
    wall, bottom = 2 * np.pi * 0.04 * 0.1, np.pi * 0.04**2
    expected = 0.05 * (wall * 0.04**2 + bottom * 0.04**2 / 2) / (wall + bottom)
    assert izz == pytest.approx(expected, rel=0.02)
    assert mass_properties(obj, 400.0, density_given=True).method == "capped"
    # through the CLI: one line, exit 2, naming both ways out
    p = tmp_path / "sheet.obj"
    _sheet_cup().export(p)
    rc = cli.main(["prepare", str(p), "--cache", str(tmp_path / "cache")])
    assert rc == 2


def test_the_run_records_its_mass_method(tmp_path: Path, cache_dir: Path) -> None:
    p = tmp_path / "cup.obj"
    open_cup()[0].export(p)
    cfg = load_config(None, {"object": str(p), "max_candidates": 2, "physics.mass": 0.1})
    stages.run_pipeline(cfg, out=tmp_path / "run", cache_dir=cache_dir)
    run = json.loads((tmp_path / "run" / "run.json").read_text())
    assert run["object"]["mass_method"] == "capped"
    assert run["object"]["mass_given_kg"] == 0.1
    assert run["scene"]["mass_kg"] == pytest.approx(0.1)


# -- refuse only what cannot be grasped -----------------------------------------------------------


def test_a_real_size_mug_wider_than_the_opening_is_sampled_not_refused(tmp_path: Path) -> None:
    p = tmp_path / "mug82.obj"
    real_mug_mesh().export(p)
    franka = load_gripper("franka_hand")
    cfg = load_config(None, {"object": str(p), "gripper": "franka_hand"})
    gripper, obj = pipeline.load_inputs(cfg)
    assert min(obj.extents) > franka.geometry.max_opening  # the old hull-width check refused it
    cands, _ = pipeline.sampled_candidates(cfg, obj, gripper)
    modes = {c.mode for c in cands}
    assert modes == {"outer", "inner"}
    top = max(c.sample_point[2] for c in cands if c.mode == "outer")
    assert top > 0.04  # rim pinches


# -- confirmed discovered grasps ------------------------------------------------------------------


@pytest.fixture(scope="module")
def slippery_run(tmp_path_factory: pytest.TempPathFactory, cache_dir: Path) -> Path:
    """The demo mug, heavy and slippery: most candidates move and settle (discovered)."""
    base = tmp_path_factory.mktemp("confirm")
    cfg = load_config(None, {"object": str(demo_object(base)), "max_candidates": 10, "workers": 2,
                             "physics.friction": 0.05, "physics.density": 3000.0})
    stages.run_pipeline(cfg, out=base / "run", cache_dir=cache_dir)
    return base / "run"


def test_discovered_grasps_are_written_only_when_their_confirmation_is_good(slippery_run: Path) -> None:
    res = json.loads((slippery_run / "results.json").read_text())
    run = json.loads((slippery_run / "run.json").read_text())
    discovered = [c for c in res["candidates"] if c["outcome"] == "discovered"]
    assert discovered, res["counts"]
    conf = json.loads((slippery_run / "confirmations.json").read_text())["candidates"]
    assert [c["id"] for c in conf] == [c["id"] + "d" for c in discovered]
    for d, c in zip(discovered, conf, strict=True):  # tried from the pose it settled in
        assert c["object_in_gripper"] == d["final_pose"]
        assert d["confirmation"]["id"] == d["id"] + "d"
        assert d["confirmation"]["result"]["confirms"] == d["id"]
        assert d["confirmation"]["confirmed"] == (d["confirmation"]["result"]["outcome"] == "good")
    confirmed = {d["id"] + "d" for d in discovered if d["confirmation"]["confirmed"]}
    gs = read_grasps_xml(slippery_run / "grasps.xml")
    assert {g.id for g in gs.grasps if g.kind == "discovered"} == confirmed
    assert run["confirmation"]["discovered"] == len(discovered)
    assert run["confirmation"]["confirmed"] == len(confirmed)
    assert res["confirmation"] == run["confirmation"]
    h5 = read_grasps_h5(slippery_run / "grasps.h5")
    assert h5.reasons is not None and h5.confirms is not None
    rows = dict(zip(h5.ids, zip(h5.kinds, h5.object_in_gripper, h5.reasons, h5.confirms, strict=True), strict=True))
    for d in discovered:
        kind, label, why, link = rows[d["id"] + "d"]
        assert link == d["id"]
        if d["id"] + "d" in confirmed:
            assert (kind, label, why) == ("discovered", 1, "")
        else:
            assert kind == "unconfirmed" and label == 0 and why.startswith("confirmation ")
    assert h5.finger_contacts_end is not None and h5.finger_contacts_end.shape == (len(h5.ids), 3)
    ends = dict(zip(h5.ids, h5.finger_contacts_end.tolist(), strict=True))
    for c in res["candidates"]:
        assert ends[c["id"]] == c["reason"]["finger_contacts_end"]
    for c in res["candidates"]:  # every rejected attempt says why
        if c["outcome"] in ("bad", "fall"):
            assert rows[c["id"]][2] in ("dropped", "pivoted", "slid", "crept")


def test_rescore_stays_pure_and_confirms_only_when_asked(slippery_run: Path, tmp_path: Path,
                                                         capsys: pytest.CaptureFixture[str]) -> None:
    """A run without its confirmations (as a rescore under new thresholds discovers poses never
    tried again): rescore says so and simulates nothing; --confirm simulates exactly what the run did."""
    import shutil

    run = tmp_path / "run"
    shutil.copytree(slippery_run, run)
    for name in ("confirmations.json", "confirmations.npz"):
        (run / name).unlink()
    discovered = json.loads((slippery_run / "run.json").read_text())["confirmation"]
    assert cli.main(["rescore", str(run), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)["confirmation"]
    assert out["missing"] == discovered["discovered"] > 0
    assert out["confirmed"] == 0
    assert not (run / "confirmations.npz").exists()  # rescoring simulated nothing
    assert cli.main(["rescore", str(run)]) == 0
    assert "add --confirm" in capsys.readouterr().out
    rescored = read_grasps_xml(run / "rescored" / "grasps.xml")
    assert not [g for g in rescored.grasps if g.kind == "discovered"]  # unconfirmed: not written
    assert cli.main(["rescore", str(run), "--confirm", "--json"]) == 0
    after = json.loads(capsys.readouterr().out)["confirmation"]
    assert after["missing"] == 0
    assert {k: after[k] for k in discovered} == discovered
    for name in ("confirmations.json", "confirmations.npz"):  # the same trials the run simulated
        assert (run / name).read_bytes() == (slippery_run / name).read_bytes(), name
    assert (run / "rescored" / "grasps.xml").read_bytes() == (slippery_run / "grasps.xml").read_bytes()


def test_rescore_confirm_simulates_with_the_runs_physics_engine(slippery_run: Path, tmp_path: Path,
                                                              monkeypatch: pytest.MonkeyPatch) -> None:
    """The confirmations a rescore adds run on the engine the run's own trials used (run.json's
    physics_backend), not always MuJoCo C."""
    import shutil

    from pbss_engine.orchestration import run_folder

    run = tmp_path / "run"
    shutil.copytree(slippery_run, run)
    for name in ("confirmations.json", "confirmations.npz"):
        (run / name).unlink()
    record = json.loads((run / "run.json").read_text())
    record["config"]["physics_backend"] = "warp"  # as a run made with --physics warp records it
    (run / "run.json").write_text(json.dumps(record))
    engines: list[object] = []
    real = run_folder.simulate

    def watched(*args: object, physics: object = "mujoco", **kw: object) -> object:
        engines.append(physics)
        return real(*args, **kw)  # simulated on MuJoCo C here: the Warp kernels take minutes to compile

    monkeypatch.setattr(run_folder, "simulate", watched)
    loaded = run_folder.load_run(run)
    assert loaded.config.physics_backend == "warp"
    run_folder.rescore_run(loaded, loaded.config.metric, simulate_missing=True, workers=1)
    assert engines == ["warp"]


# -- a tug after the lift (off by default) --------------------------------------------------------


def test_a_shake_after_the_hold_dips_the_hand_and_records_it(cache_dir: Path) -> None:
    from dataclasses import replace

    from pbss_engine.sampling import Candidate
    from pbss_engine.transforms import Pose
    from pbss_engine.trials.runner import TrialConfig, TrialRunner
    from pbss_engine.trials.scene import prepare_scene

    gripper = load_gripper("franka_hand")
    obj = object_from_trimesh(trimesh.creation.box((0.04, 0.04, 0.04)), name="box40")
    scene = prepare_scene(obj, gripper, cache_dir=cache_dir)
    base = TrialConfig()
    shaken = replace(base, shake_steps=200, shake_amplitude=0.01, shake_hz=5.0)
    pose = Pose((0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))
    cand = Candidate("box", "outer", 0.04, pose, pose.inverse(), (0.0, 0.0, 0.0))
    plain_runner, shake_runner = TrialRunner(scene, base), TrialRunner(scene, shaken)
    state, anchor = shake_runner.initial_state(cand)
    lift = shake_runner.control_sequence(cand, anchor)[:, scene.ids.lift_actuator]
    assert len(lift) == base.nstep + 200
    np.testing.assert_array_equal(lift[: base.nstep], plain_runner.control_sequence(cand, anchor)[:, scene.ids.lift_actuator])
    assert lift[base.nstep:].min() == pytest.approx(base.lift_height - 0.02, abs=1e-4)  # a 2 × 10 mm dip
    t_plain, t_shake = plain_runner.run([cand])[0], shake_runner.run([cand])[0]
    assert len(t_shake.poses) == len(t_plain.poses) + 4
    np.testing.assert_array_equal(t_shake.poses[: len(t_plain.poses)], t_plain.poses)  # same trial until the shake
    assert score_ok(t_shake)  # a 40 mm box held with 70 N survives the tug (peak 0.01 m × (2π·5 Hz)² ≈ 1 g)


def score_ok(t) -> bool:  # type: ignore[no-untyped-def]
    from pbss_engine.metric import MetricConfig, score_poses

    return score_poses(t.poses, t.fell, MetricConfig()).outcome is Outcome.GOOD


# -- rescoring a run made with early stop ---------------------------------------------------------


@pytest.fixture(scope="module")
def stopped_and_whole(tmp_path_factory: pytest.TempPathFactory, cache_dir: Path) -> tuple[Path, Path]:
    """The slippery mug twice: trials stopped once decided (early_stop), and whole trials."""
    base = tmp_path_factory.mktemp("early")
    obj = demo_object(base)
    out = []
    for stop in (True, False):
        cfg = load_config(None, {"object": str(obj), "max_candidates": 16, "workers": 2, "early_stop": stop,
                                 "physics.friction": 0.05, "physics.density": 3000.0})
        stages.run_pipeline(cfg, out=base / f"run{int(stop)}", cache_dir=cache_dir)
        out.append(base / f"run{int(stop)}")
    return out[0], out[1]


def test_rescore_finishes_the_stopped_trials_new_thresholds_do_not_decide(
        stopped_and_whole: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Under stricter thresholds a trial stopped as still and good may not be: rescore says how many
    such labels are approximate, and --finish simulates exactly those trials to the end, after which the
    run holds (there) the whole run's trials and labels them as the whole run does."""
    import shutil
    from dataclasses import replace

    from pbss_engine.io.results import read_results
    from pbss_engine.io.trajectories import load_trajectories

    stopped, whole = stopped_and_whole
    run = tmp_path / "run"
    shutil.copytree(stopped, run)
    strict = ["--threshold", "0.99", "--discovered-threshold", "0.99", "--json"]
    assert cli.main(["rescore", str(run), *strict]) == 0
    before = json.loads(capsys.readouterr().out)
    assert before["undecided"] > 0 and before["finished"] == 0
    loaded = pipeline.load_run(run)
    ids = pipeline.undecided_trials(loaded, replace(loaded.config.metric, threshold=0.99, discovered_threshold=0.99))
    assert len(ids) == before["undecided"]
    assert cli.main(["rescore", str(run), *strict[:4]]) == 0
    assert "add --finish" in capsys.readouterr().out

    assert cli.main(["rescore", str(run), *strict, "--finish"]) == 0
    after = json.loads(capsys.readouterr().out)
    assert after["finished"] == before["undecided"] and after["undecided"] == 0
    mine = {(t.candidate_id, t.gravity_id): t for t in load_trajectories(run / "trajectories.npz")}
    ref = {(t.candidate_id, t.gravity_id): t for t in load_trajectories(whole / "trajectories.npz")}
    for key, t in mine.items():
        if key[0] in ids:  # finished: the whole trial, bit for bit
            assert t.steps == ref[key].steps and np.array_equal(t.poses, ref[key].poses)
            assert np.array_equal(t.qpos, ref[key].qpos)
    assert cli.main(["rescore", str(whole), *strict[:4]]) == 0
    capsys.readouterr()
    a = read_results(run / "rescored" / "results.json").outcomes
    b = read_results(whole / "rescored" / "results.json").outcomes
    assert {i: a[i] for i in ids} == {i: b[i] for i in ids}
    assert cli.main(["rescore", str(run), *strict]) == 0  # nothing left to finish
    assert json.loads(capsys.readouterr().out)["undecided"] == 0
