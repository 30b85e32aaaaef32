"""End to end on small real runs: outputs, hst == hmt, re-scoring, resume, config errors."""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
import trimesh

from pbss_engine.config import load_config
from pbss_engine.errors import Cancelled, ConfigError, InputError
from pbss_engine.io.grasps import read_grasps_xml
from pbss_engine.io.trajectories import load_trajectories
from pbss_engine.metric import MetricConfig
from pbss_engine.orchestration import run_folder as pipeline
from pbss_engine.orchestration import stages
from pbss_engine.progress import ProgressReporter


@pytest.fixture(scope="module")
def box_obj(tmp_path_factory: pytest.TempPathFactory) -> Path:
    p = tmp_path_factory.mktemp("obj") / "box.obj"
    trimesh.creation.box((0.04, 0.03, 0.05)).export(p)
    return p


def small(obj: Path, **over: object) -> dict[str, object]:
    d: dict[str, object] = {"object": str(obj), "gripper": "franka_hand", "max_candidates": 10,
                            "sampler.num_samples": 40, "trial.batch_size": 4}
    d.update(over)
    return d


@pytest.fixture(scope="module")
def hst_run(box_obj: Path, cache_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("runs") / "hst"
    stages.run_pipeline(load_config(None, small(box_obj, mode="hst")), out=out, cache_dir=cache_dir)
    return out


def test_outputs(hst_run: Path) -> None:
    run = json.loads((hst_run / "run.json").read_text())
    assert run["counts"]["good"] > 0
    assert set(run["timings_s"]) >= {"sampling", "scene", "simulation", "export", "per_valid_grasp"}
    assert run["config"]["mode"] == "hst" and run["versions"]["mujoco"] == "4.0.1"
    root = ET.parse(hst_run / "grasps.xml").getroot()
    assert root.get("units") == "m" and root.get("gripper") == "franka_hand"
    assert "g_ref" in (root.get("frame") or "") and root.get("generator", "").startswith("pbss")
    gs = read_grasps_xml(hst_run / "grasps.xml")
    assert len(gs.grasps) == run["grasps"] > 0
    for g in gs.grasps:
        assert g.kind in ("good", "discovered") and g.mode in ("outer", "inner")
        np.testing.assert_allclose((g.object_in_gripper @ g.gripper_in_object).as_matrix(), np.eye(4), atol=1e-6)
    z = np.load(hst_run / "grasps.npz")
    assert z["gripper_in_object"].shape == (len(gs.grasps), 4, 4)
    assert not (hst_run / "parts").exists()


def test_hmt_equals_hst(hst_run: Path, box_obj: Path, cache_dir: Path, tmp_path: Path) -> None:
    stages.run_pipeline(load_config(None, small(box_obj, mode="hmt", workers=2)), out=tmp_path / "hmt", cache_dir=cache_dir)
    a = load_trajectories(hst_run / "trajectories.npz")
    b = load_trajectories(tmp_path / "hmt" / "trajectories.npz")
    assert [t.candidate_id for t in a] == [t.candidate_id for t in b]
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x.poses, y.poses)
        assert x.fell == y.fell
    assert (hst_run / "grasps.xml").read_text() == (tmp_path / "hmt" / "grasps.xml").read_text()


def test_processes_backend_equals_threads(hst_run: Path, box_obj: Path, cache_dir: Path, tmp_path: Path) -> None:
    cfg = load_config(None, small(box_obj, backend="processes", workers=2))
    stages.run_pipeline(cfg, out=tmp_path / "proc", cache_dir=cache_dir)
    assert (hst_run / "grasps.xml").read_text() == (tmp_path / "proc" / "grasps.xml").read_text()


def test_rescore_reproduces_and_relabels(hst_run: Path) -> None:
    run = pipeline.load_run(hst_run)
    results, changes, _ = pipeline.rescore_run(hst_run, run.config.metric, write=False)
    assert changes == {}
    saved = json.loads((hst_run / "results.json").read_text())
    assert [r.outcome.value for r in results] == [c["outcome"] for c in saved["candidates"]]
    strict = MetricConfig(pos_th=1e-9, rot_th=1e-9, threshold=1.0, discovered_threshold=1.0)
    results2, changes2, _ = pipeline.rescore_run(hst_run, strict, write=True)
    assert sum(changes2.values()) > 0
    assert (hst_run / "rescored" / "grasps.xml").is_file()


def test_resume_after_interruption(box_obj: Path, cache_dir: Path, tmp_path: Path) -> None:
    cfg = load_config(None, small(box_obj, mode="hst", chunk_size=2))
    out = tmp_path / "resumed"
    calls = {"n": 0}

    def stop_after_two(done: int, total: int, counts: dict[str, int], elapsed: float) -> None:
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        stages.run_pipeline(cfg, out=out, cache_dir=cache_dir, reporter=ProgressReporter(stop_after_two))
    assert list((out / "parts").glob("part_*.npz"))
    assert not (out / "run.json").exists()
    summary = stages.run_pipeline(cfg, out=out, cache_dir=cache_dir)
    assert summary.resumed_candidates >= 4
    ref = tmp_path / "fresh"
    stages.run_pipeline(cfg, out=ref, cache_dir=cache_dir)
    assert (out / "grasps.xml").read_text() == (ref / "grasps.xml").read_text()


def test_a_finished_run_again_is_a_no_op_and_another_config_is_refused(hst_run: Path, box_obj: Path,
                                                                        cache_dir: Path) -> None:
    before = {p.name: (p.stat().st_mtime_ns, p.read_bytes()) for p in hst_run.iterdir() if p.is_file()}
    again = stages.run_pipeline(load_config(None, small(box_obj, mode="hst")), out=hst_run, cache_dir=cache_dir)
    assert again.finished_before and again.out == hst_run
    run = json.loads((hst_run / "run.json").read_text())
    assert again.grasps == run["grasps"] and again.counts == run["counts"]
    after = {p.name: (p.stat().st_mtime_ns, p.read_bytes()) for p in hst_run.iterdir() if p.is_file()}
    assert after == before  # nothing rewritten
    with pytest.raises(InputError, match="another config: pass --force"):
        stages.run_pipeline(load_config(None, small(box_obj, mode="hst", seed=5)), out=hst_run, cache_dir=cache_dir)
    assert json.loads((hst_run / "run.json").read_text()) == run


@pytest.mark.parametrize("backend", ["threads", "processes"])
def test_cancel_keeps_finished_batches_and_resumes(backend: str, box_obj: Path, cache_dir: Path,
                                                    tmp_path: Path) -> None:
    """A cancel set while simulating stops after the batch in progress, saves every finished trial
    (fewer than a chunk here) and runs no further batch; the same run resumes to the same dataset.
    Worker processes take the next unit as soon as they are free, so on a loaded machine the
    units after the first may all be done before this process hands the first one on: they
    arrive together, in candidate order, and are kept; nothing is simulated after the cancel."""
    import threading

    cfg = load_config(None, small(box_obj, backend=backend, workers=2))  # 10 candidates, batches of 4
    out = tmp_path / "cancelled"
    cancel = threading.Event()
    seen: list[int] = []

    def cancel_at_first_batch(done: int, total: int, counts: dict[str, int], elapsed: float) -> None:
        seen.append(done)
        cancel.set()

    with pytest.raises(Cancelled, match="start the same run again to resume"):
        stages.run_pipeline(cfg, out=out, cache_dir=cache_dir, reporter=ProgressReporter(cancel_at_first_batch),
                            cancel=cancel)
    in_flight = [4] if backend == "threads" else [4, 8, 10]
    assert len(seen) == 1 and seen[0] in in_flight  # no batch after the cancel
    saved = [t for p in sorted((out / "parts").glob("part_*.npz")) for t in load_trajectories(p)]
    assert len(saved) == seen[0] and not (out / "run.json").exists()
    summary = stages.run_pipeline(cfg, out=out, cache_dir=cache_dir)
    assert summary.resumed_candidates == seen[0] and summary.trials == 10
    ref = tmp_path / "fresh"
    stages.run_pipeline(cfg, out=ref, cache_dir=cache_dir)
    assert (out / "grasps.xml").read_text() == (ref / "grasps.xml").read_text()


def test_cancel_before_simulation_writes_no_trial(box_obj: Path, cache_dir: Path, tmp_path: Path) -> None:
    import threading

    cancel = threading.Event()
    cancel.set()
    out = tmp_path / "early"
    with pytest.raises(Cancelled, match="after 0 of 10 trials"):
        stages.run_pipeline(load_config(None, small(box_obj)), out=out, cache_dir=cache_dir, cancel=cancel)
    assert not list((out / "parts").glob("part_*.npz")) and not (out / "run.json").exists()



def test_config_errors_name_the_key(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="sampler.num_sample'"):
        load_config(None, {"sampler.num_sample": 3})
    with pytest.raises(ConfigError, match="trial.close_steps"):
        load_config(None, {"trial.close_steps": "many"})
    with pytest.raises(ConfigError, match="mode"):
        load_config(None, {"mode": "fast"})
    p = tmp_path / "cfg.json"
    p.write_text(json.dumps({"metric": {"threshold": 0.7}, "trial": {"gravity": "six"}}))
    cfg = load_config(p, {"seed": 3})
    assert cfg.metric.threshold == 0.7 and len(cfg.trial.gravity) == 6 and cfg.seed == 3
    # the saved config loads back to the same tree
    saved = tmp_path / "saved.json"
    saved.write_text(json.dumps(cfg.to_json()))
    assert load_config(saved) == cfg


@pytest.mark.slow
@pytest.mark.parametrize("gripper", ["franka_hand", "robotiq_2f85"])
def test_egad_run_writes_good_grasps(gripper: str, cache_dir: Path, tmp_path: Path) -> None:
    from conftest import data_path

    mesh = data_path("egad_eval", "G2.obj")
    cfg = load_config(None, {"object": str(mesh), "gripper": gripper, "fit_to_gripper": True, "max_candidates": 24})
    s = stages.run_pipeline(cfg, out=tmp_path / "egad", cache_dir=cache_dir)
    gs = read_grasps_xml(tmp_path / "egad" / "grasps.xml")
    assert s.counts["good"] > 0 and any(g.kind == "good" for g in gs.grasps)
    assert gs.gripper == gripper and gs.scale == pytest.approx(s.scene and json.loads((tmp_path / "egad" / "run.json").read_text())["object"]["scale"])


def test_demo_mug_has_inner_and_outer_grasps(cache_dir: Path, tmp_path: Path) -> None:
    from pbss_engine.mesh.demo import demo_object

    path = demo_object(tmp_path)
    cfg = load_config(None, {"object": str(path), "gripper": "franka_hand", "max_candidates": 60, "seed": 1})
    s = stages.run_pipeline(cfg, out=tmp_path / "demo", cache_dir=cache_dir)
    run = json.loads((tmp_path / "demo" / "run.json").read_text())
    assert run["candidates_by_mode"]["inner"] > 0 and run["candidates_by_mode"]["outer"] > 0
    modes = {g.mode for g in read_grasps_xml(tmp_path / "demo" / "grasps.xml").grasps}
    assert s.grasps > 0 and "outer" in modes


def test_force_never_deletes_before_inputs_are_valid_or_foreign_folders(hst_run: Path, box_obj: Path, cache_dir: Path,
                                                                         tmp_path: Path) -> None:
    bad = load_config(None, small(box_obj, object=str(tmp_path / "missing.obj")))
    with pytest.raises(InputError, match="does not exist"):
        stages.run_pipeline(bad, out=hst_run, cache_dir=cache_dir, force=True)
    assert (hst_run / "run.json").exists()  # the finished run survived
    foreign = tmp_path / "my_documents"
    foreign.mkdir()
    (foreign / "thesis.tex").write_text("precious")
    with pytest.raises(InputError, match="not a PBSS run folder"):
        stages.run_pipeline(load_config(None, small(box_obj)), out=foreign, cache_dir=cache_dir, force=True)
    assert (foreign / "thesis.tex").read_text() == "precious"
