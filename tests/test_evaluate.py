"""``pbss eval`` on constructed cases: Eq. 6, off-centring, perturbations, timings, the report."""

from __future__ import annotations

import json
from dataclasses import replace
from functools import cache
from pathlib import Path

import numpy as np
import pytest
import trimesh

from pbss_engine.cli import main
from pbss_engine.errors import InputError
from pbss_engine.eval.centring import PadBox, extreme_y, off_centring, pad_box
from pbss_engine.eval.evaluate import box_stats, time_per_grasp
from pbss_engine.eval.robustness import (
    DEFAULT_PERTURBATIONS,
    Perturbation,
    noisy_candidate,
    perturbed_physics,
    perturbed_trial,
    robustness,
)
from pbss_engine.eval.similarity import (
    SimilarityConfig,
    analytic_grasps,
    grasp_similarity,
    match_references,
    parse_shape,
    reference_set,
    rotation_distance,
    shape_mesh,
)
from pbss_engine.gripper.registry import Gripper, load_gripper
from pbss_engine.io.grasps import Grasp, GraspKind, read_grasps_xml, write_grasps_xml
from pbss_engine.mesh.decompose import DecompositionConfig
from pbss_engine.mesh.load import object_from_trimesh
from pbss_engine.metric import MetricConfig
from pbss_engine.sampling import Candidate
from pbss_engine.transforms import Pose, axis_angle_quat, quat_mul, quat_to_mat
from pbss_engine.trials.runner import TrialConfig
from pbss_engine.trials.scene import PhysicsConfig

CUBE = "box:0.04x0.04x0.04"


@cache
def franka() -> Gripper:
    return load_gripper("franka_hand")


def pose(pos: tuple[float, float, float] = (0.0, 0.0, 0.0), axis: tuple[float, float, float] = (0, 0, 1),
         angle: float = 0.0) -> Pose:
    return Pose.from_arrays(pos, axis_angle_quat(axis, angle))


def grasp(gio: Pose, *, mode: str = "outer", gid: str = "g") -> Grasp:
    return Grasp(gid, GraspKind.GOOD, mode, 1.0, 0.04, gio.inverse())


def centred_cube_grasp() -> Grasp:
    """The analytic cube grasp with the pads centred on two faces, centred along the third axis."""
    refs = analytic_grasps(parse_shape(CUBE), franka().geometry)
    return next(g for g in refs if abs(g.gripper_in_object.pos[0]) < 1e-9 and abs(g.gripper_in_object.pos[2]) < 1e-9)


# -- similarity (Eq. 6) ---------------------------------------------------------------------------


def test_identical_grasps_have_similarity_one() -> None:
    g = pose((0.01, -0.02, 0.03), (1, 2, 3), 0.7)
    assert grasp_similarity(g, g) == pytest.approx(1.0)


def test_a_grasp_8cm_away_and_opposite_has_similarity_zero() -> None:
    a = pose()
    b = pose((0.08, 0.0, 0.0), (1, 0, 0), np.pi)  # a half turn about X: the approach reversed
    assert grasp_similarity(a, b) == pytest.approx(0.0, abs=1e-12)
    far = pose((0.5, 0.0, 0.0), (1, 0, 0), np.pi)
    assert grasp_similarity(a, far) == pytest.approx(0.0, abs=1e-12)  # clipped, never negative


def test_q_and_minus_q_are_the_same_orientation() -> None:
    q = axis_angle_quat((0.3, -1.0, 0.5), 1.1)
    assert rotation_distance(q, -q) == pytest.approx(0.0, abs=1e-7)
    assert rotation_distance(q, -q, kind="dot") == pytest.approx(0.0, abs=1e-12)
    a = Pose((0.0, 0.0, 0.0), tuple(q))  # type: ignore[arg-type]
    b = Pose((0.0, 0.0, 0.0), tuple(-q))  # type: ignore[arg-type]
    assert grasp_similarity(a, b) == pytest.approx(1.0)


def test_half_turn_about_the_approach_axis_is_the_same_grasp() -> None:
    a = pose((0.0, 0.01, 0.0), (1, 1, 0), 0.4)
    b = Pose.from_arrays(a.pos, quat_mul(a.quat, axis_angle_quat((0, 0, 1), np.pi)))  # about g_ref Z
    assert grasp_similarity(a, b) == pytest.approx(1.0)
    assert grasp_similarity(a, b, SimilarityConfig(symmetric=False)) == pytest.approx(0.7)
    c = Pose.from_arrays(a.pos, quat_mul(a.quat, axis_angle_quat((1, 0, 0), np.pi)))  # about X: not the same
    assert grasp_similarity(a, c) == pytest.approx(0.7)


def test_partial_distances_follow_eq6() -> None:
    a = pose()
    assert grasp_similarity(a, pose((0.02, 0, 0))) == pytest.approx(0.7 * 0.75 + 0.3)
    quarter = pose((0, 0, 0), (1, 0, 0), np.pi / 2)
    assert grasp_similarity(a, quarter) == pytest.approx(0.7 + 0.3 * 0.5)  # angle / π
    dot = SimilarityConfig(rotation_distance="dot")
    assert grasp_similarity(a, quarter, dot) == pytest.approx(0.7 + 0.3 * np.cos(np.pi / 4))


def test_each_reference_takes_its_most_similar_grasp_of_the_same_mode() -> None:
    refs = [grasp(pose(), gid="r0"), grasp(pose((0.04, 0, 0)), gid="r1"), grasp(pose(), mode="inner", gid="r2")]
    run = [grasp(pose((0.039, 0, 0)), gid="a"), grasp(pose((0.001, 0, 0)), gid="b")]
    r = match_references(refs, run)
    assert list(r.match) == [1, 0, -1]
    assert r.best[0] == pytest.approx(0.7 * (1 - 0.001 / 0.08) + 0.3)
    assert r.best[2] == 0.0  # no inner grasp in the run
    assert r.mean == pytest.approx(r.best.mean())
    assert match_references(refs, []).best.tolist() == [0.0, 0.0, 0.0]


def test_similarity_weights_are_checked() -> None:
    with pytest.raises(InputError, match="sum to 1"):
        SimilarityConfig(w_t=0.7, w_r=0.7)


# -- analytic references ------------------------------------------------------------------------


@pytest.mark.parametrize("spec", ["box:0.04x0.04x0.04", "box:0.05x0.03x0.1", "cylinder:0.02x0.06",
                                  "ring:0.025x0.035x0.03"])
def test_analytic_references_are_centred_and_clear_of_the_palm(spec: str) -> None:
    shape = parse_shape(spec)
    hand = franka().geometry
    refs = analytic_grasps(shape, hand, pad_half_width=pad_box(franka()).half_x)
    assert refs
    mesh = shape_mesh(shape, sections=512)
    oc = off_centring(mesh, refs, hand, pads=pad_box(franka()))
    assert np.all(np.isfinite(oc.off_centring))
    assert np.nanmax(oc.off_centring_mm) < 0.05  # pads centred on what lies between them
    for g in refs:
        z = g.object_in_gripper.apply(mesh.vertices)[:, 2]
        assert z.max() <= hand.palm_z - 0.001 + 1e-6  # the object stays below the palm face


def test_analytic_reference_counts_and_modes() -> None:
    hand = franka().geometry
    cube = analytic_grasps(parse_shape(CUBE), hand)
    assert len(cube) == 3 * 2 * 2 * 3  # closing axis × approach axis × side × positions
    ring = analytic_grasps(parse_shape("ring:0.025x0.035x0.03"), hand)
    assert {g.mode for g in ring} == {"outer", "inner"}
    wide = analytic_grasps(parse_shape("box:0.09x0.09x0.02"), hand)  # only the 2 cm thickness fits
    assert wide and all(abs(quat_to_mat(g.gripper_in_object.quat)[2, 1]) > 0.999 for g in wide)  # Y along z


def test_reference_xml_round_trip(tmp_path: Path) -> None:
    gs = reference_set(parse_shape("cylinder:0.02x0.06"), franka().geometry, gripper="franka_hand")
    write_grasps_xml(tmp_path / "ref.xml", gs)
    back = read_grasps_xml(tmp_path / "ref.xml")
    assert back.object == "cylinder:0.02x0.06" and len(back.grasps) == len(gs.grasps)
    r = match_references(back.grasps, gs.grasps)
    assert np.allclose(r.best, 1.0)


@pytest.mark.parametrize("bad", ["sphere:0.02", "box:0.04x0.04", "box:axbxc", "ring:0.04x0.03x0.02", "box"])
def test_bad_shapes_are_input_errors(bad: str) -> None:
    with pytest.raises(InputError):
        parse_shape(bad)


# -- off-centring -------------------------------------------------------------------------------


def test_off_centring_of_a_centred_and_a_shifted_grasp() -> None:
    hand = franka().geometry
    mesh = trimesh.creation.box((0.04, 0.04, 0.04))
    g = centred_cube_grasp()
    shifted = Grasp("s", GraspKind.GOOD, "outer", 1.0, 0.04, Pose((0.0, 0.005, 0.0), (1.0, 0.0, 0.0, 0.0)) @ g.object_in_gripper)
    along_x = Grasp("x", GraspKind.GOOD, "outer", 1.0, 0.04, Pose((0.004, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0)) @ g.object_in_gripper)
    r = off_centring(mesh, [g, shifted, along_x], hand)
    # centred: each open pad travels (80 - 40) / 2 = 20 mm; shifted 5 mm: 15 and 25 mm -> 10 mm
    assert r.d_left[0] * 1000 == pytest.approx(hand.max_opening * 500 - 20.0)
    assert r.d_left[0] == pytest.approx(r.d_right[0])
    assert r.off_centring_mm[0] == pytest.approx(0.0, abs=1e-9)
    assert r.off_centring_mm[1] == pytest.approx(10.0)
    assert r.d_left[1] < r.d_right[1]
    assert r.off_centring_mm[2] == pytest.approx(0.0, abs=1e-9)  # along the pad: still centred


def test_off_centring_of_an_inner_grasp_in_a_ring() -> None:
    hand = franka().geometry
    mesh = shape_mesh(parse_shape("ring:0.025x0.035x0.03"), sections=512)
    inner = next(g for g in analytic_grasps(parse_shape("ring:0.025x0.035x0.03"), hand) if g.mode == "inner")
    shifted = Grasp("s", GraspKind.GOOD, "inner", 1.0, 0.05, Pose((0.0, 0.003, 0.0), (1.0, 0.0, 0.0, 0.0)) @ inner.object_in_gripper)
    r = off_centring(mesh, [inner, shifted], hand, pads=pad_box(franka()))
    # the curved wall is nearest to the fingers at the ends of the pads, 8.5 mm either side
    assert r.d_left[0] == pytest.approx(np.sqrt(0.025**2 - 0.0085**2), abs=1e-5)
    assert r.off_centring_mm[0] == pytest.approx(0.0, abs=0.01)
    assert r.off_centring_mm[1] == pytest.approx(6.0, abs=0.01)


def test_off_centring_without_object_in_the_box_is_nan() -> None:
    mesh = trimesh.creation.box((0.04, 0.04, 0.04))
    away = grasp(pose((0.0, 0.0, 0.5)))
    assert np.isnan(off_centring(mesh, [away], franka().geometry).off_centring[0])


def test_extreme_y_finds_a_triangle_crossing_the_box_with_no_vertex_inside() -> None:
    lo, hi = np.array([-0.01, -0.04, -0.01]), np.array([0.01, 0.04, 0.01])
    # the plane y = 0.3 x + 0.01, as one big triangle around the box
    tri = np.array([[[-1.0, -0.29, -1.0], [1.0, 0.31, -1.0], [0.0, 0.01, 2.0]]])
    ymin, ymax = extreme_y(tri, lo, hi)
    assert ymax == pytest.approx(0.3 * 0.01 + 0.01)
    assert ymin == pytest.approx(-0.3 * 0.01 + 0.01)
    assert np.isnan(extreme_y(tri + [0.0, 0.0, 5.0], lo, hi)[0])


def test_pad_box_is_measured_from_the_pads() -> None:
    pads = pad_box(franka())
    assert pads == PadBox(pytest.approx(0.0085), pytest.approx(-0.0085), pytest.approx(0.0085))  # type: ignore[arg-type]


# -- robustness ---------------------------------------------------------------------------------


def test_perturbed_physics_and_protocol() -> None:
    ph = PhysicsConfig()
    f, m, _, dt = DEFAULT_PERTURBATIONS
    assert perturbed_physics(ph, f).object_friction == pytest.approx(0.7 * ph.object_friction)
    assert perturbed_physics(ph, m).object_density == pytest.approx(1.5 * ph.object_density)
    small = perturbed_physics(ph, dt)
    assert small.timestep == pytest.approx(ph.timestep / 2)
    assert small.solref[0] == pytest.approx(2 * small.timestep)
    tr = TrialConfig()
    t2 = perturbed_trial(tr, dt)
    assert t2.nstep * small.timestep == pytest.approx(tr.nstep * ph.timestep)
    assert t2.record_every * small.timestep == pytest.approx(tr.record_every * ph.timestep)
    assert t2.nrecord == tr.nrecord
    with pytest.raises(InputError, match="1/n"):
        Perturbation("bad", timestep_scale=0.4)


def test_pose_noise_has_the_stated_size_and_is_seeded() -> None:
    g = centred_cube_grasp()
    c = Candidate("c", "outer", 0.04, g.object_in_gripper, g.gripper_in_object, (0.0, 0.0, 0.0))
    p = DEFAULT_PERTURBATIONS[2]
    a = noisy_candidate(c, p, np.random.default_rng(3))
    b = noisy_candidate(c, p, np.random.default_rng(3))
    assert a == b
    delta = a.object_in_gripper @ c.object_in_gripper.inverse()
    assert np.linalg.norm(delta.pos) == pytest.approx(0.002)
    assert rotation_distance(delta.quat, (1, 0, 0, 0)) * 180.0 == pytest.approx(2.0, rel=1e-6)
    assert a.gripper_in_object.as_matrix() == pytest.approx(a.object_in_gripper.inverse().as_matrix())


def _robust(density: float | None, friction: float | None, cache_dir: Path) -> np.ndarray:
    g = centred_cube_grasp()
    c = Candidate("c", "outer", 0.04, g.object_in_gripper, g.gripper_in_object, (0.0, 0.0, 0.0))
    obj = object_from_trimesh(trimesh.creation.box((0.04, 0.04, 0.04)), name="cube")
    r = robustness(obj, franka(), [c], physics=PhysicsConfig(density=density, friction=friction),
                   decomposition=DecompositionConfig(), trial=TrialConfig(), metric=MetricConfig(),
                   perturbations=(Perturbation("none"), *DEFAULT_PERTURBATIONS), workers=1, cache_dir=cache_dir)
    assert r.perturbations[0] == "none" and r.held.shape == (5, 1)
    return r.held[:, 0]


def test_a_secure_grasp_survives_every_perturbation(tmp_path: Path) -> None:
    held = _robust(None, None, tmp_path)  # 26 g of PLA, friction 0.7: ~100x the weight
    assert held.all()


def test_a_marginal_grasp_is_dropped(tmp_path: Path) -> None:
    # 0.45 kg held by 2 x 70 N x 0.05 = 7 N against ~6 N of weight and lift: holds, but not +50 % mass
    held = _robust(7000.0, 0.05, tmp_path)
    assert held[0]
    assert not held.all()
    assert not held[2]  # mass +50 %


# -- time per grasp -----------------------------------------------------------------------------


def test_time_per_grasp_follows_table1() -> None:
    run = {
        "counts": {"good": 30, "discovered": 10, "bad": 5, "fall": 5},
        "timings_s": {"sampling": 1.0, "scene": 5.0, "decomposition": 4.0, "simulation": 6.0, "scoring": 0.1,
                      "export": 0.2, "total": 12.3},
        "scene": {"decomposition_seconds": 4.0, "cached": False},
        "machine": {"cpus": 2, "workers": 2},
    }
    t = time_per_grasp(run)
    assert t.valid == 40
    assert t.per_valid_grasp == pytest.approx((1.0 + 5.0 - 4.0 + 6.0) / 40)
    assert t.core_seconds_per_valid_grasp == pytest.approx(2 * t.per_valid_grasp)
    assert t.per_stage["simulation"] == pytest.approx(6.0 / 40)
    assert t.coacd_s == 4.0


def test_box_stats() -> None:
    s = box_stats(np.array([1.0, 2.0, 3.0, 4.0, 100.0, np.nan]))
    assert s["n"] == 5 and s["median"] == 3.0 and s["whisker_high"] == 4.0 and s["max"] == 100.0
    assert box_stats(np.array([np.nan]))["mean"] is None


# -- end to end ---------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def cube_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    from pbss_engine.config import load_config
    from pbss_engine.orchestration.stages import run_pipeline

    root = tmp_path_factory.mktemp("eval")
    p = root / "cube.obj"
    trimesh.creation.box((0.04, 0.04, 0.04)).export(p)
    cfg = load_config(None, {"object": str(p), "gripper": "franka_hand", "max_candidates": 16, "sampler.num_samples": 60})
    run_pipeline(cfg, out=root / "run", cache_dir=root / "cache", force=True)
    return root / "run", root / "cache"


def test_pbss_eval_writes_the_report(cube_run: tuple[Path, Path], tmp_path: Path) -> None:
    run, cache_dir = cube_run
    out = tmp_path / "report"
    rc = main(["eval", str(run), "--analytic", CUBE, "--out", str(out), "--cache", str(cache_dir),
               "--robust-max", "6"])
    assert rc == 0
    data = json.loads((out / "report.json").read_text())
    assert set(data) == {"similarity", "off_centring_mm", "robustness", "time_per_grasp_s"}
    for key in data:
        assert "objects" in data[key] and "overall" in data[key]
    sim = data["similarity"]["objects"]["cube"]
    assert sim["references"] == 36 and 0.0 < sim["mean"] <= 1.0
    oc = data["off_centring_mm"]["objects"]["cube"]
    assert oc["n"] == oc["grasps"] > 0 and oc["mean"] < 0.5  # the sampler centres outer grasps
    rb = data["robustness"]["objects"]["cube"]
    assert rb["grasps"] <= 2 * 6 and set(rb["per_perturbation"]) == {p.name for p in DEFAULT_PERTURBATIONS}
    run_json = json.loads((run / "run.json").read_text())
    tp = data["time_per_grasp_s"]["objects"]["cube"]
    assert tp["per_valid_grasp"] == pytest.approx(run_json["timings_s"]["per_valid_grasp"])
    md = (out / "report.md").read_text()
    assert "| cube |" in md and "Off-centring" in md
    for png in ("scores.png", "off_centring.png", "off_centring_box.png", "similarity.png", "objects.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert f"]({png})" in md
    refs = read_grasps_xml(out / "references_cube.xml")
    assert len(refs.grasps) == 36


def test_pbss_eval_with_an_xml_reference_and_no_robustness(cube_run: tuple[Path, Path], tmp_path: Path) -> None:
    run, _ = cube_run
    own = read_grasps_xml(run / "grasps.xml")
    write_grasps_xml(tmp_path / "ref.xml", replace(own, grasps=own.grasps[:3]))
    out = tmp_path / "r"
    assert main(["eval", str(run), "--reference", str(tmp_path / "ref.xml"), "--out", str(out),
                 "--no-robustness", "--no-plots"]) == 0
    data = json.loads((out / "report.json").read_text())
    assert data["similarity"]["objects"]["cube"]["mean"] == pytest.approx(1.0)  # its own grasps
    assert data["robustness"]["objects"] == {}
    assert not list(out.glob("*.png"))


def test_pbss_eval_input_errors(cube_run: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    run, _ = cube_run
    assert main(["eval", str(tmp_path), "--out", str(tmp_path / "o")]) == 2
    assert "not a finished PBSS run" in capsys.readouterr().err
    assert main(["eval", str(run), "--analytic", CUBE, "--analytic", CUBE, "--out", str(tmp_path / "o")]) == 2
    assert "one --reference/--analytic per run" in capsys.readouterr().err
    assert main(["eval", str(run), "--reference", str(tmp_path / "missing.xml"), "--out", str(tmp_path / "o"),
                 "--no-robustness"]) == 2
    assert "neither a grasps XML" in capsys.readouterr().err


def test_in_hand_is_a_physical_criterion() -> None:
    from pbss_engine.eval.robustness import in_hand
    from pbss_engine.trials.runner import Trajectory

    def traj(dz: float, angle_deg: float, fell: bool = False) -> Trajectory:
        q = np.array([np.cos(np.radians(angle_deg) / 2), np.sin(np.radians(angle_deg) / 2), 0.0, 0.0])
        poses = np.array([[0, 0, 0, 1, 0, 0, 0], [0, 0, dz, *q]], float)
        z = np.zeros((2, 3))
        return Trajectory("c", 0, "outer", np.zeros(2), poses, z.astype(np.int16), z, np.zeros((1, 1), np.float32),
                          np.zeros(1), fell, 100)

    assert in_hand(traj(-0.004, 4.0))
    assert not in_hand(traj(-0.006, 0.0))
    assert not in_hand(traj(0.0, 6.0))
    assert not in_hand(traj(0.0, 0.0, fell=True))


def test_a_report_of_no_object_is_written_without_plots_failing(tmp_path: Path) -> None:
    """A benchmark whose every object was refused still writes its (empty) report: no box plot of nothing."""
    pytest.importorskip("matplotlib")
    from pbss_engine.eval.report import write_report

    data = write_report(tmp_path / "report", [])
    assert (tmp_path / "report" / "report.md").is_file() and json.loads((tmp_path / "report" / "report.json").read_text()) == data
    assert not list((tmp_path / "report").glob("*.png"))
