"""``pbss batch``: local and Ray give the same dataset, a SIGKILLed batch resumes to the same
dataset, bad objects are reported and skipped, and the HDF5/table exports match grasps.xml."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import trimesh

from pbss_engine.config import load_config
from pbss_engine.errors import InputError, MissingDependencyError
from pbss_engine.io.grasps import read_grasps_h5, read_grasps_xml
from pbss_engine.io.trajectories import load_trajectories
from pbss_engine.orchestration import batch
from pbss_engine.orchestration.executors import ThreadExecutor, make_executor

pytestmark = pytest.mark.slow  # whole batches, Ray, SIGKILL: ~60 s

SMALL = {"max_candidates": 24, "sampler.num_samples": 50, "trial.batch_size": 16, "chunk_size": 8}
OBJECTS = ("box", "cylinder", "capsule")


def _meshes(folder: Path) -> list[Path]:
    folder.mkdir(parents=True, exist_ok=True)
    shapes = {
        "box.obj": trimesh.creation.box((0.04, 0.03, 0.05)),
        "cylinder.stl": trimesh.creation.cylinder(radius=0.02, height=0.06, sections=32),
        "capsule.obj": trimesh.creation.capsule(height=0.04, radius=0.015),
    }
    paths = []
    for name, m in shapes.items():
        m.export(folder / name)
        paths.append(folder / name)
    return paths


@pytest.fixture(scope="module")
def meshes(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    folder = tmp_path_factory.mktemp("objects")
    paths = _meshes(folder)
    (folder / "broken.obj").write_text("this is not a mesh\n")
    return [*paths, folder / "broken.obj"]


@pytest.fixture(scope="module")
def local_batch(meshes: list[Path], cache_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("batch") / "local"
    summary = batch.run_batch(load_config(None, SMALL), batch.collect_objects(meshes), out=out,
                              executor=ThreadExecutor(workers=2), cache_dir=cache_dir)
    assert [o.name for o in summary.failures] == ["broken"]
    return out


def _dataset(out: Path) -> dict[str, object]:
    """What a learner gets from a dataset folder, without timings."""
    d: dict[str, object] = {}
    for name in OBJECTS:
        d[f"{name}/grasps.xml"] = (out / name / "grasps.xml").read_bytes()
        d[f"{name}/results.json"] = json.loads((out / name / "results.json").read_text())
        h5 = read_grasps_h5(out / name / "grasps.h5")
        d[f"{name}/h5"] = (h5.ids, h5.kinds, h5.transforms.tobytes(), h5.object_in_gripper.tobytes(), h5.score.tobytes())
        trajs = load_trajectories(out / name / "trajectories.npz")
        d[f"{name}/trajectories"] = [(t.candidate_id, t.gravity_id, t.fell, t.steps, t.poses.tobytes()) for t in trajs]
    d["table"] = (out / "grasps.csv").read_text()
    index = json.loads((out / "dataset.json").read_text())
    d["index"] = [{k: v for k, v in o.items()} for o in index["objects"]]
    return d


def test_local_batch_outputs(local_batch: Path) -> None:
    index = json.loads((local_batch / "dataset.json").read_text())
    assert [o["name"] for o in index["objects"]] == ["box", "broken", "capsule", "cylinder"]
    broken = next(o for o in index["objects"] if o["name"] == "broken")
    assert broken["status"] == "failed" and "broken.obj" in broken["error"] and "OBJ or STL" in broken["error"]
    assert index["totals"] == {"objects": 4, "done": 3, "failed": 1,
                               "grasps": sum(o["grasps"] for o in index["objects"]),
                               "trials": 3 * SMALL["max_candidates"]}
    for name in OBJECTS:
        run = json.loads((local_batch / name / "run.json").read_text())
        assert run["candidates"] == SMALL["max_candidates"] and run["trials"] == SMALL["max_candidates"]
        assert not (local_batch / name / "parts").exists()


def test_hdf5_matches_xml(local_batch: Path) -> None:
    import h5py

    for name in OBJECTS:
        xml = read_grasps_xml(local_batch / name / "grasps.xml")
        with h5py.File(local_batch / name / "grasps.h5", "r") as f:  # ACRONYM's layout, read with plain h5py
            transforms = f["grasps/transforms"][()]
            label = f["grasps/qualities/pbss/object_in_gripper"][()]
            assert f["gripper/type"][()].decode() == "franka_hand"
            assert f["object/file"][()].decode().endswith(Path(xml.object).name)
            for key in ("scale", "density", "friction", "mass"):
                assert float(f[f"object/{key}"][()]) > 0
            assert f["gripper/configuration"].shape == (1,)
        h5 = read_grasps_h5(local_batch / name / "grasps.h5")
        results = json.loads((local_batch / name / "results.json").read_text())
        # every candidate is a row, plus one per discovered grasp's settled pose
        n_disc = sum(c["outcome"] == "discovered" for c in results["candidates"])
        assert len(label) == len(results["candidates"]) + n_disc
        keep = label == 1
        assert [h5.ids[i] for i in np.flatnonzero(keep)] == [g.id for g in xml.grasps]
        expected = np.array([g.gripper_in_object.as_matrix() for g in xml.grasps]).reshape(-1, 4, 4)
        np.testing.assert_allclose(transforms[keep], expected, atol=1e-7)
        assert set(np.array(h5.kinds)[~keep]) <= {"bad", "fall", "unstable", "unsettled", "unconfirmed"}


def test_table_has_every_row(local_batch: Path) -> None:
    with open(local_batch / "grasps.csv") as f:
        rows = list(csv.DictReader(f))
    for name in OBJECTS:
        h5 = read_grasps_h5(local_batch / name / "grasps.h5")
        mine = [r for r in rows if r["object"] == name]
        assert [r["grasp_id"] for r in mine] == h5.ids
        for r, t in zip(mine, h5.transforms, strict=True):
            np.testing.assert_allclose([float(r["pos_x"]), float(r["pos_y"]), float(r["pos_z"])], t[:3, 3], atol=1e-8)
            q = np.array([float(r[k]) for k in ("quat_w", "quat_x", "quat_y", "quat_z")])
            assert abs(np.linalg.norm(q) - 1) < 1e-6


def test_ray_gives_the_same_dataset(local_batch: Path, meshes: list[Path], cache_dir: Path, tmp_path: Path) -> None:
    pytest.importorskip("ray")
    out = tmp_path / "ray"
    summary = batch.run_batch(load_config(None, SMALL), batch.collect_objects(meshes), out=out,
                              executor=make_executor("ray", workers=2), cache_dir=cache_dir)
    assert summary.executor == "ray" and [o.name for o in summary.failures] == ["broken"]
    # the failing object is named by the user's path, not the worker's copy
    assert str(meshes[-1]) in summary.failures[0].error
    a, b = _dataset(local_batch), _dataset(out)
    assert a.keys() == b.keys()
    for k in a:
        assert a[k] == b[k], k



def test_existing_cluster_via_address(local_batch: Path, meshes: list[Path], tmp_path: Path) -> None:
    """``--address``: a Ray cluster started apart (``ray start --head``) whose workers keep their own
    cache; the driver's cache stays untouched and the dataset is the same."""
    pytest.importorskip("ray")
    import shutil
    import socket

    ray_cli = shutil.which("ray") or str(Path(sys.executable).with_name("ray"))
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    worker_cache = tmp_path / "worker-cache"
    env = {**os.environ, "PBSS_CACHE": str(worker_cache), "RAY_USAGE_STATS_ENABLED": "0"}
    subprocess.run([ray_cli, "start", "--head", "--port", str(port), "--num-cpus", "2", "--node-ip-address",
                    "127.0.0.1", "--include-dashboard", "false", "--disable-usage-stats"],
                   check=True, env=env, capture_output=True, timeout=120)
    try:
        out, driver_cache = tmp_path / "cluster", tmp_path / "driver-cache"
        summary = batch.run_batch(load_config(None, SMALL), batch.collect_objects(meshes), out=out,
                                  executor=make_executor("ray", address=f"127.0.0.1:{port}"), cache_dir=driver_cache)
        assert [o.name for o in summary.failures] == ["broken"]
    finally:
        subprocess.run([ray_cli, "stop", "--force"], check=False, capture_output=True, timeout=120)
    assert list((worker_cache / "hulls").glob("*.npz")) and not driver_cache.exists()
    a, b = _dataset(local_batch), _dataset(out)
    for k in a:
        assert a[k] == b[k], k


def _batch_cmd(objects: list[Path], out: Path, cache: Path) -> list[str]:
    flags = ["--max-candidates", "60", "--samples", "80", "--chunk", "4", "--workers", "2", "--prepare-workers", "1"]
    return [sys.executable, "-m", "pbss_engine.cli", "batch", *map(str, objects), "--out", str(out),
            "--cache", str(cache), "--quiet", *flags]


def test_sigkilled_batch_resumes_to_the_same_dataset(tmp_path: Path, cache_dir: Path) -> None:
    objects = _meshes(tmp_path / "objs")
    env = {**os.environ, "PBSS_CACHE": str(cache_dir)}
    whole = tmp_path / "whole"
    subprocess.run(_batch_cmd(objects, whole, cache_dir), check=True, env=env, capture_output=True, timeout=600)

    cut = tmp_path / "cut"
    proc = subprocess.Popen(_batch_cmd(objects, cut, cache_dir), env=env, start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 300
    try:  # kill it once some chunks of an object are saved and before the batch ends
        while time.monotonic() < deadline and proc.poll() is None:
            if len(list(cut.glob("*/parts/part_*.npz"))) >= 3:
                break
            time.sleep(0.02)
        assert proc.poll() is None, "the batch ended before it could be killed: make it longer"
        os.killpg(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(timeout=60)
    assert not (cut / "dataset.json").exists()
    saved = {p.name for p in cut.glob("*/parts/part_*.npz")}
    assert saved
    leftovers = [p for p in cut.rglob("*") if p.is_file() and p.name.endswith(".tmp")]
    for p in leftovers:  # a write cut by the kill leaves only a hidden temporary, never a half file
        assert p.name.startswith(".")

    resumed = subprocess.run(_batch_cmd(objects, cut, cache_dir), env=env, check=False, capture_output=True, text=True, timeout=600)
    assert resumed.returncode == 0, resumed.stderr
    runs = {name: json.loads((cut / name / "run.json").read_text()) for name in OBJECTS}
    assert sum(r["resumed_candidates"] for r in runs.values()) > 0  # chunks saved before the kill were kept
    a, b = _dataset(whole), _dataset(cut)
    for k in a:
        assert a[k] == b[k], k
    for name in OBJECTS:  # no trial lost or done twice
        ids = [(t.candidate_id, t.gravity_id) for t in load_trajectories(cut / name / "trajectories.npz")]
        assert len(ids) == len(set(ids)) == runs[name]["candidates"]

    index = (cut / "dataset.json").read_bytes()
    again = subprocess.run(_batch_cmd(objects, cut, cache_dir), env=env, check=False, capture_output=True, text=True, timeout=600)
    assert again.returncode == 0 and "nothing to do" in again.stdout  # a finished batch redoes nothing
    assert (cut / "dataset.json").read_bytes() == index


def test_cli_reports_failures_and_exits_nonzero(meshes: list[Path], cache_dir: Path, tmp_path: Path) -> None:
    missing = tmp_path / "nowhere.stl"
    cmd = [sys.executable, "-m", "pbss_engine.cli", "batch", str(meshes[0]), str(meshes[-1]), str(missing),
           "--out", str(tmp_path / "ds"), "--cache", str(cache_dir), "--quiet",
           "--max-candidates", "8", "--samples", "30"]
    r = subprocess.run(cmd, check=False, capture_output=True, text=True, timeout=300)
    assert r.returncode == 1, r.stderr
    assert "Traceback" not in r.stderr
    assert "1/3 objects done" in r.stdout
    assert "failed: broken:" in r.stdout and "failed: nowhere:" in r.stdout and "does not exist" in r.stdout
    assert (tmp_path / "ds" / "box" / "grasps.h5").is_file()


def test_collect_objects(tmp_path: Path) -> None:
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    for p in (tmp_path / "a" / "mug.obj", tmp_path / "b" / "mug.obj", tmp_path / "b" / "cup.STL"):
        p.write_text("x")
    (tmp_path / "b" / "notes.txt").write_text("x")
    items = batch.collect_objects([tmp_path])
    assert [i.path for i in items] == sorted(str(p.resolve()) for p in
                                              (tmp_path / "a" / "mug.obj", tmp_path / "b" / "mug.obj",
                                               tmp_path / "b" / "cup.STL"))
    names = [i.name for i in items]
    assert len(set(names)) == 3 and "cup" in names and all(n.startswith("mug-") for n in names if n != "cup")
    lst = tmp_path / "list.txt"
    lst.write_text("# objects\na/mug.obj\n\nb/cup.STL  # the cup\n")
    assert [i.path for i in batch.collect_objects([], list_file=lst)] == [
        str((tmp_path / "a" / "mug.obj").resolve()), str((tmp_path / "b" / "cup.STL").resolve())]
    with pytest.raises(InputError, match="no objects"):
        batch.collect_objects([])
    with pytest.raises(InputError, match="holds no OBJ or STL"):
        (tmp_path / "empty").mkdir()
        batch.collect_objects([tmp_path / "empty"])


def test_ray_missing_says_how_to_install(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray now fails as if it were not installed
    with pytest.raises(MissingDependencyError, match=r"pip install -e '\.\[ray\]'"):
        make_executor("ray")
    with pytest.raises(InputError, match="--address is for --executor ray"):
        make_executor("local", address="head:6379")


def test_parquet_table_and_an_object_where_nothing_holds(meshes: list[Path], cache_dir: Path, tmp_path: Path) -> None:
    pq = pytest.importorskip("pyarrow.parquet")
    # without friction nothing holds: the object finishes, is reported failed, and the batch goes on
    cfg = load_config(None, {**SMALL, "max_candidates": 6, "physics.friction": 0.0})
    summary = batch.run_batch(cfg, batch.collect_objects(meshes[:1]), out=tmp_path / "ice",
                              executor=ThreadExecutor(workers=2), cache_dir=cache_dir, table_format="parquet")
    [box] = summary.objects
    assert box.status is batch.ObjectState.FAILED and box.error.startswith("no candidate held (6 tried")
    assert (tmp_path / "ice" / "box" / "run.json").is_file()  # finished: a resume does not redo it
    table = pq.read_table(tmp_path / "ice" / "grasps.parquet")
    assert table.num_rows == 6 and set(table.column("object_in_gripper").to_pylist()) == {0}
    assert table.column_names[:4] == ["object", "grasp_id", "kind", "mode"]
    index = json.loads((tmp_path / "ice" / "dataset.json").read_text())
    assert index["table"] == "grasps.parquet" and index["totals"]["failed"] == 1


def test_unreachable_cluster_fails_fast() -> None:
    pytest.importorskip("ray")
    import socket

    with socket.socket() as s:  # a port nothing listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    t0 = time.monotonic()
    with pytest.raises(InputError, match="nothing answers at the Ray address"):
        make_executor("ray", address=f"127.0.0.1:{port}")
    assert time.monotonic() - t0 < 30  # not ray.init's minutes of retries
    with pytest.raises(InputError, match="is not host:port"):
        make_executor("ray", address="head-without-port")


def test_ray_workers_log_mujoco_warnings_where_the_driver_does(tmp_path: Path, cache_dir: Path,
                                                                monkeypatch: pytest.MonkeyPatch) -> None:
    """A Ray worker runs in the driver's working folder: its MuJoCo warnings (here a 64 mg box on
    1e8 N/m contacts blows up) go to $PBSS_MUJOCO_LOG as the driver's do, not to MUJOCO_LOG.TXT there."""
    pytest.importorskip("ray")
    from pbss_engine.sim.mujoco_log import ENV

    work = tmp_path / "work"
    work.mkdir()
    log = tmp_path / "log" / "MUJOCO_LOG.TXT"
    monkeypatch.chdir(work)
    monkeypatch.setenv(ENV, str(log))  # what `pbss batch` sets before it starts Ray
    mesh = _meshes(tmp_path / "objects")[0]
    cfg = load_config(None, {**SMALL, "max_candidates": 4, "physics.density": 1e-3, "physics.solref": [-1e8, -1.0]})
    summary = batch.run_batch(cfg, batch.collect_objects([mesh]), out=tmp_path / "out",
                              executor=make_executor("ray", workers=1), cache_dir=cache_dir)
    (box,) = summary.objects
    assert box.trials == 4 and box.counts["unstable"] == 4, box  # the workers did warn (no grasp: a "failure")
    assert not list(work.rglob("MUJOCO_LOG.TXT"))
    assert "Nan, Inf or huge value in QACC" in log.read_text()
