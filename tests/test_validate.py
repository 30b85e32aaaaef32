"""`pbss validate` and `pbss export` with real MuJoCo trials on a tiny box.

The box is 40 × 60 × 50 mm (X × Y × Z). ACRONYM Panda grasps from above close on its ±Y faces
(60 mm apart) or its ±X faces (40 mm), inside the Panda hand's 80 mm opening; one grasp is put
beside the box and must fall. The grasps file is built as ACRONYM's loader reads it
(test_interchange.py states the expectations).
"""

from __future__ import annotations

import contextlib
import io
import json
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest
import trimesh
from test_interchange import panda_pose, write_acronym_h5

from pbss_engine.config import load_config
from pbss_engine.errors import InputError
from pbss_engine.io.interchange import export_run, read_grasps
from pbss_engine.orchestration.run_folder import load_run, rescore_run
from pbss_engine.orchestration.stages import run_stages
from pbss_engine.orchestration.validate import validate_poses

ROOT = Path(__file__).resolve().parents[1]
BOX = (0.04, 0.06, 0.05)
DOWN = np.array([0.0, 0.0, -1.0])
Y, X = np.array([0.0, 1.0, 0.0]), np.array([1.0, 0.0, 0.0])

# (ACRONYM pose, the file's label, PBSS's expected outcome)
CASES = [
    (panda_pose(DOWN, Y, np.array([0.0, 0.0, 0.005])), 1, "good"),
    (panda_pose(DOWN, Y, np.array([0.008, 0.0, 0.0])), 1, "good"),
    (panda_pose(DOWN, X, np.array([0.0, 0.0, 0.005])), 0, "good"),  # the file is wrong here
    (panda_pose(DOWN, Y, np.array([0.0, 0.065, 0.0])), 1, "fall"),  # beside the box: nothing to hold
]


@pytest.fixture(scope="module")
def box_files(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("box")
    (d / "meshes").mkdir()
    trimesh.creation.box(BOX).export(d / "meshes" / "box.obj")
    t = np.array([c[0] for c in CASES])
    write_acronym_h5(d / "box.h5", t, np.array([c[1] for c in CASES], float), mesh="meshes/box.obj")
    return d


@pytest.fixture(scope="module")
def validated(box_files: Path, cache_dir: Path) -> Path:
    g = read_grasps(box_files / "box.h5")
    out = box_files / "run"
    validate_poses(g.raw_transforms, object_path=box_files / "meshes" / "box.obj", gripper="franka_hand",
                   frame="acronym", out=out, labels=g.labels, cache_dir=cache_dir)
    return out


def test_validate_writes_a_normal_run(validated: Path) -> None:
    run = load_run(validated)
    assert [c.id for c in run.candidates] == [f"v{i:05d}" for i in range(len(CASES))]
    res = json.loads((validated / "results.json").read_text())["candidates"]
    assert [r["outcome"] for r in res] == [c[2] for c in CASES]
    assert run.run.source is not None
    assert run.run.source["kind"] == "validate" and run.run.source["frame"] == "acronym"
    for name in ("grasps.xml", "grasps.h5", "grasps.npz", "trajectories.npz", "candidates.json", "scene/scene.xml"):
        assert (validated / name).is_file(), name
    # the closing width is measured from the mesh: 60 mm across ±Y, 40 mm across ±X
    assert [round(c.width, 3) for c in run.candidates[:3]] == [0.06, 0.06, 0.04]
    results, changes, _ = rescore_run(validated, run.config.metric, write=False)  # rescore works on it
    assert len(results) == len(CASES) and not changes


def test_agreement_with_the_files_labels(validated: Path) -> None:
    a = json.loads((validated / "agreement.json").read_text())
    assert a["n"] == a["compared"] == 4
    assert a["confusion"]["good"] == {"file_success": 2, "file_failure": 1}
    assert a["confusion"]["fall"] == {"file_success": 1, "file_failure": 0}
    assert a["agreement"] == pytest.approx(0.5)
    assert a["labels"] == {f"v{i:05d}": bool(c[1]) for i, c in enumerate(CASES)}  # what `pbss app` shows
    why = {d["id"]: d for d in a["disagreements"]}
    assert set(why) == {"v00002", "v00003"}
    assert "fell" in why["v00003"]["why"] and why["v00003"]["file"] == "success"
    assert "held" in why["v00002"]["why"] and why["v00002"]["file"] == "failure"


def test_validate_is_pbss_runs_simulator_path(tmp_path: Path, cache_dir: Path) -> None:
    """A run's own sampled candidates, validated as outside poses, get the run's trajectories."""
    mesh = tmp_path / "box.obj"
    trimesh.creation.box(BOX).export(mesh)
    cfg = load_config(None, {"object": str(mesh), "gripper": "franka_hand", "max_candidates": 6,
                             "sampler.num_samples": 40, "sampler.grasp_mode": "outer"})
    _, ran = run_stages(cfg, out=tmp_path / "run", cache_dir=cache_dir)
    cands = load_run(tmp_path / "run").candidates
    poses = np.array([c.gripper_in_object.as_matrix() for c in cands])
    v = validate_poses(poses, object_path=mesh, gripper="franka_hand", out=tmp_path / "val", cfg=cfg,
                       cache_dir=cache_dir)
    assert [r.outcome for r in v.results] == [r.outcome for r in ran]
    for a, b in zip(v.results, ran, strict=True):
        assert a.score == pytest.approx(b.score, abs=1e-6)
    ta = load_run(tmp_path / "val").trajectories
    tb = load_run(tmp_path / "run").trajectories
    for a, b in zip(ta, tb, strict=True):
        np.testing.assert_allclose(a.poses, b.poses, atol=1e-6)


def pbss(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    env = {"PBSS_CACHE": str(cwd / "cache"), "PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin", "MUJOCO_GL": "egl"}
    return subprocess.run([sys.executable, "-m", "pbss_engine.cli", *args], capture_output=True, text=True,
                          env=env, cwd=cwd, check=False, timeout=300)


def test_round_trip_acronym_validate_export(box_files: Path, validated: Path, tmp_path: Path) -> None:
    """ACRONYM file → pbss validate → export as ACRONYM: the same transforms (1e-9), read the way
    ACRONYM's loader reads them, with PBSS's labels and a record of where they come from."""
    src = box_files / "box.h5"
    with h5py.File(src, "r") as f:
        t_in = np.array(f["grasps/transforms"])
    out_h5 = export_run(validated, "acronym", tmp_path / "box.h5", mesh_root=box_files)
    with h5py.File(out_h5, "r") as f:
        t = np.array(f["grasps/transforms"])
        success = np.array(f["grasps/qualities/flex/object_in_gripper"])
        mesh = f["object/file"][()]
        mesh = mesh.decode() if isinstance(mesh, bytes) else mesh
        scale = f["object/scale"][()]
        assert "PBSS" in f.attrs["label_source"] and "not FleX" in f.attrs["label_source"]
        assert "PBSS" in f["grasps/qualities/flex/object_in_gripper"].attrs["label_source"]
        gref = np.array(f["grasps/pbss/g_ref"])
        assert f["gripper/type"][()].decode() == "panda"
    assert t.shape == t_in.shape and t.dtype == np.float64
    np.testing.assert_allclose(t, t_in, atol=1e-9, rtol=0)
    assert success.tolist() == [1.0, 1.0, 1.0, 0.0]
    assert mesh == "meshes/box.obj" and Path(box_files, mesh).is_file() and scale == 1.0
    np.testing.assert_allclose(gref, read_grasps(src).transforms, atol=1e-9)

    out_json = export_run(validated, "acronym", tmp_path / "box.json", mesh_root=box_files)
    doc = json.loads(out_json.read_text())
    np.testing.assert_allclose(np.array(doc["transforms"]), t_in, atol=1e-9, rtol=0)
    assert np.array(doc["quality_flex_object_in_gripper"]).tolist() == [1, 1, 1, 0]
    assert doc["object"] == "meshes/box.obj" and doc["object_scale"] == 1.0


def test_graspgen_and_mgg_exports_load_as_documented(validated: Path, box_files: Path, tmp_path: Path) -> None:
    gg = json.loads(export_run(validated, "graspgen", tmp_path / "gg.json", mesh_root=box_files).read_text())
    grasps = np.array(gg["grasps"]["transforms"])
    mask = np.array(gg["grasps"]["object_in_gripper"])
    assert mask.dtype == bool  # GraspGen indexes grasps[mask] and grasps[~mask]
    assert len(grasps[mask]) == 3 and len(grasps[~mask]) == 1
    assert gg["object"] == {"file": "meshes/box.obj", "scale": 1.0}
    assert "PBSS" in gg["pbss"]["label_source"]
    m = json.loads(export_run(validated, "mgg", tmp_path / "m.json").read_text())
    pose = np.asarray(m["pose"])
    assert pose.shape == (4, 7) and m["gripper"] == "franka_panda" and m["object_id"] == "box"
    np.testing.assert_allclose(np.linalg.norm(pose[:, 3:], axis=1), 1.0)
    assert m["result"] == [1, 1, 1, 0]
    # each export read back by PBSS gives the validated g_ref poses
    ref = read_grasps(box_files / "box.h5").transforms
    for p in (tmp_path / "gg.json", tmp_path / "m.json"):
        np.testing.assert_allclose(read_grasps(p).transforms, ref, atol=1e-9)


def test_discovered_rows_only_on_request(validated: Path, tmp_path: Path) -> None:
    """A discovered candidate is label 0 at its tried pose; --discovered appends its settled pose as
    a success after the attempts."""
    import shutil

    from pbss_engine.transforms import Pose

    run = tmp_path / "run"
    shutil.copytree(validated, run)
    doc = json.loads((run / "results.json").read_text())
    settled = Pose((0.001, 0.0, -0.002), (1.0, 0.0, 0.0, 0.0))  # the object in g_ref where it settled
    doc["candidates"][1].update(outcome="discovered", final_pose=settled.to_json())
    (run / "results.json").write_text(json.dumps(doc))
    plain = json.loads(export_run(run, "graspgen", tmp_path / "a.json").read_text())
    assert len(plain["grasps"]["transforms"]) == len(CASES)
    assert plain["grasps"]["object_in_gripper"] == [True, False, True, False]
    more = json.loads(export_run(run, "graspgen", tmp_path / "b.json", with_discovered=True).read_text())
    assert more["grasps"]["object_in_gripper"] == [True, False, True, False, True]
    assert more["pbss"]["kind"][-1] == "discovered" and more["pbss"]["id"][-1] == "v00001d"
    np.testing.assert_allclose(np.array(more["pbss"]["g_ref"][-1]), settled.inverse().as_matrix(), atol=1e-12)


def test_reading_the_file_in_the_wrong_frame_is_caught(box_files: Path, cache_dir: Path) -> None:
    """Taken as g_ref, ACRONYM's hand origins put the pads 10 cm off the box: refused, not simulated."""
    g = read_grasps(box_files / "box.h5", frame="g_ref")
    with pytest.raises(InputError, match="mesh does not match"):
        validate_poses(g.transforms, object_path=box_files / "meshes" / "box.obj", gripper="franka_hand",
                       out=box_files / "wrong", cache_dir=cache_dir)
    assert not (box_files / "wrong").exists()


def test_cli_validate_and_export(box_files: Path, tmp_path: Path) -> None:
    import shutil

    # ACRONYM's layout: grasps/*.h5 beside meshes/, object/file relative to their parent
    (tmp_path / "grasps").mkdir()
    shutil.copy(box_files / "box.h5", tmp_path / "grasps" / "box.h5")
    shutil.copytree(box_files / "meshes", tmp_path / "meshes")
    r = pbss("validate", "grasps/box.h5", "--out", str(tmp_path / "run"), "--quiet", "--json", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert doc["format"] == "acronym" and doc["frame"] == "acronym" and doc["grasps"] == 4
    assert doc["agreement"]["confusion"]["fall"]["file_success"] == 1
    r = pbss("export", str(tmp_path / "run"), "--format", "acronym", "--mesh-root", str(tmp_path), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    with h5py.File(tmp_path / "run" / "export" / "box.h5", "r") as f:
        np.testing.assert_allclose(np.array(f["grasps/transforms"]), np.array([c[0] for c in CASES]), atol=1e-9)
        assert f["object/file"][()].decode() == "meshes/box.obj"


def _one_line(r: subprocess.CompletedProcess[str], *needles: str) -> None:
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert "Traceback" not in r.stderr and len(lines) == 1 and r.returncode == 2, (r.returncode, r.stderr)
    assert lines[0].startswith("pbss: error: ")
    for n in needles:
        assert n in lines[0], (n, lines[0])


def test_bad_input_is_one_line(box_files: Path, tmp_path: Path) -> None:
    from pbss_engine import cli

    obj = str(box_files / "meshes" / "box.obj")
    t = np.array([c[0] for c in CASES])
    (tmp_path / "g.txt").write_text("x")
    with h5py.File(tmp_path / "nokeys.h5", "w") as f:
        f["something"] = np.zeros(3)
    (tmp_path / "nokeys.json").write_text(json.dumps({"grasps": {"object_in_gripper": [True]}}))
    scaled = t.copy()
    scaled[0, :3, :3] *= 1.5
    write_acronym_h5(tmp_path / "scaled.h5", scaled, np.ones(4))
    nan = t.copy()
    nan[2, 1, 3] = np.nan
    write_acronym_h5(tmp_path / "nan.h5", nan, np.ones(4))
    np.save(tmp_path / "p.npy", t)
    write_acronym_h5(tmp_path / "robotiq.h5", t, np.ones(4), gripper="robotiq_2f85")
    # same name, another object: its origin is 30 cm from the box's
    trimesh.creation.box(BOX, transform=trimesh.transformations.translation_matrix([0.3, 0, 0])).export(tmp_path / "box.obj")
    trimesh.creation.box(BOX).export(tmp_path / "other.obj")
    cases = [
        (["validate", str(tmp_path / "g.txt"), "--object", obj], ["unknown grasp file format", "--format"]),
        (["validate", str(tmp_path / "nokeys.h5"), "--object", obj], ["no grasps/transforms"]),
        (["validate", str(tmp_path / "nokeys.json"), "--object", obj, "--gripper", "franka_hand"],
         ["grasps.transforms"]),
        (["validate", str(tmp_path / "scaled.h5"), "--object", obj], ["transform 0 is not a rigid transform"]),
        (["validate", str(tmp_path / "nan.h5"), "--object", obj], ["transform 2 holds NaN"]),
        (["validate", str(tmp_path / "p.npy"), "--object", obj, "--gripper", "franka_hand"], ["--frame"]),
        (["validate", str(tmp_path / "robotiq.h5"), "--object", obj], ["cannot be inferred", "--frame"]),
        (["validate", str(box_files / "box.h5"), "--object", str(tmp_path / "other.obj")], ["box.obj", "other.obj"]),
        (["validate", str(box_files / "box.h5"), "--object", str(tmp_path / "box.obj"), "--scale", "1"],
         ["mesh does not match"]),
        (["validate", str(box_files / "box.h5"), "--object", obj, "--frame", "tcp"], ["no frame 'tcp'", "--frame"]),
        (["export", str(box_files / "nothing"), "--format", "acronym"], ["not a finished PBSS run"]),
    ]
    real = pbss(*cases[0][0], cwd=tmp_path)  # one as a real process: no stray log line or traceback
    _one_line(real, *cases[0][1])
    for args, needles in cases:
        out = tmp_path / "o"
        err = io.StringIO()
        with contextlib.redirect_stderr(err):
            rc = cli.main([*args, *(["--out", str(out)] if args[0] == "validate" else [])])
        _one_line(subprocess.CompletedProcess(args, rc, "", err.getvalue()), *needles)
        assert not out.exists()


def test_every_new_flag_has_help_with_its_default() -> None:
    import argparse

    from pbss_engine import cli

    parser = cli.build_parser([])
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    for name in ("validate", "export"):
        for a in sub.choices[name]._actions:
            if isinstance(a, argparse._HelpAction):
                continue
            assert a.help, (name, a.dest)
            if a.option_strings and not a.required:
                assert "default" in a.help, (name, a.dest, a.help)


def test_pbss_own_files_read_back_in_g_ref(validated: Path, box_files: Path) -> None:
    """A run's candidates.json, grasps.xml and grasps.h5 are g_ref already, and name their gripper."""
    ref = read_grasps(box_files / "box.h5").transforms
    c = read_grasps(validated / "candidates.json")
    assert (c.format, c.frame, c.gripper, c.labels) == ("pbss-candidates", "g_ref", "franka_hand", None)
    np.testing.assert_allclose(c.transforms, ref, atol=1e-9)
    x = read_grasps(validated / "grasps.xml")  # the kept grasps only: v00000..v00002 held
    assert x.format == "pbss-xml" and x.labels is not None and x.labels.all()
    np.testing.assert_allclose(x.transforms, ref[:3], atol=1e-9)
    h = read_grasps(validated / "grasps.h5")  # kept rows (label 1) then the rejected attempt (label 0)
    assert h.format == "pbss-h5" and h.labels is not None and h.labels.tolist() == [True, True, True, False]
    np.testing.assert_allclose(h.transforms, ref, atol=1e-9)
    assert h.object_file is not None and Path(h.object_file).name == "box.obj" and h.scale == 1.0


def test_export_a_dataset_folder(validated: Path, box_files: Path, tmp_path: Path) -> None:
    """A `pbss batch` dataset (one run folder per object) exports as a folder of per-object files."""
    import shutil

    from pbss_engine import cli

    for name in ("box_a", "box_b"):
        shutil.copytree(validated, tmp_path / "ds" / name)
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        rc = cli.main(["export", str(tmp_path / "ds"), "--format", "acronym", "--mesh-root", str(box_files)])
    assert rc == 0, err.getvalue()
    files = sorted((tmp_path / "ds" / "export" / "acronym").iterdir())
    assert [f.name for f in files] == ["box_a.h5", "box_b.h5"]
    for f in files:
        with h5py.File(f, "r") as h:
            assert np.array(h["grasps/transforms"]).shape == (len(CASES), 4, 4)


def test_robotiq_tcp_and_base_frames_hold_the_box(box_files: Path, cache_dir: Path, tmp_path: Path) -> None:
    """The 2F-85's declared frames, on real trials: a TCP-frame grasp from above (+Z the approach,
    closing along Y) holds the box, and the same grasp given in the base frame holds it too."""
    tcp = np.eye(4)
    tcp[:3, :3] = np.diag([-1.0, 1.0, -1.0])  # +Z down into the box, closing along the box's Y
    tcp[:3, 3] = [0.0, 0.0, 0.0]
    base = tcp.copy()
    base[:3, 3] = tcp[:3, 3] - 0.1479 * tcp[:3, 2]  # the coupling face, 0.1479 m behind the pads
    obj = box_files / "meshes" / "box.obj"
    for frame, t in (("tcp", tcp), ("base", base)):
        v = validate_poses(t[None], object_path=obj, gripper="robotiq_2f85", frame=frame, out=tmp_path / frame,
                           cache_dir=cache_dir)
        assert [r.outcome.value for r in v.results] == ["good"], frame
        np.testing.assert_allclose(v.results[0].object_in_gripper.pos, [0, 0, 0], atol=1e-9)
