"""pbss_engine.io: each file format written and read in its own module.

Two kinds of test: write → read gives the same object (small records built here), and, on a real
run of the demo mug, read → write gives back the bytes the run wrote (run.json, the trajectories)
or, where reading normalises a quaternion (candidates), the same file to 1e-15.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from pbss_engine.config import load_config
from pbss_engine.errors import InputError
from pbss_engine.io.candidates import candidate_records, load_candidates, save_candidates
from pbss_engine.io.confirmations import load_confirmations, save_confirmations
from pbss_engine.io.grasps import (
    Grasp,
    GraspKind,
    GraspSet,
    read_grasps_h5,
    read_grasps_npz,
    read_grasps_xml,
    write_grasps_h5,
    write_grasps_npz,
    write_grasps_xml,
)
from pbss_engine.io.results import CONFIRM_SUFFIX, CandidateResult, Confirmation, read_results, write_results
from pbss_engine.io.run_record import (
    GripperRecord,
    MachineRecord,
    ObjectRecord,
    RunRecord,
    SceneRecord,
    read_run_record,
    write_run_record,
)
from pbss_engine.io.trajectories import load_trajectories, save_trajectories
from pbss_engine.mesh.demo import demo_object
from pbss_engine.metric import Explanation, MetricConfig, Outcome, Reason, Score
from pbss_engine.orchestration import run_folder as pipeline
from pbss_engine.orchestration import stages
from pbss_engine.sampling import Candidate, SamplerConfig
from pbss_engine.transforms import Pose
from pbss_engine.trials.runner import Trajectory

RNG_SEED = 7


def _pose(rng: np.random.Generator) -> Pose:
    return Pose.from_arrays(rng.normal(scale=0.01, size=3), rng.normal(size=4))


def _candidates(n: int = 4) -> list[Candidate]:
    rng = np.random.default_rng(RNG_SEED)
    out = []
    for i in range(n):
        p = _pose(rng)
        out.append(Candidate(f"o{i:09d}", "outer" if i % 2 == 0 else "inner", 0.01 + 0.001 * i, p, p.inverse(),
                             (0.001 * i, 0.002, 0.003)))
    return out


def _trajectories(cands: list[Candidate], nq: int = 5) -> list[Trajectory]:
    rng = np.random.default_rng(RNG_SEED)
    out = []
    for c in cands:
        for g in range(2):
            n, k = int(rng.integers(1, 6)), int(rng.integers(1, 4))
            poses = np.concatenate([rng.normal(size=(n, 3)), np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))], axis=1)
            out.append(Trajectory(c.id, g, c.mode, times=np.arange(n) * 0.01, poses=poses,
                                  contacts=rng.integers(0, 4, size=(n, 3)).astype(np.int16),
                                  forces=rng.random((n, 3)).astype(np.float32).astype(float),
                                  qpos=rng.random((k, nq)).astype(np.float32), qpos_times=np.arange(k) * 0.1,
                                  fell=bool(g), steps=100 + g, unstable="non-finite state" if g and c.mode == "inner" else ""))
    return out


def _same_candidates(a: list[Candidate], b: list[Candidate]) -> None:
    """Equal, poses to the last bits a quaternion's normalisation on reading may change."""
    assert [(c.id, c.mode, c.width, c.sample_point) for c in a] == [(c.id, c.mode, c.width, c.sample_point) for c in b]
    for x, y in zip(a, b, strict=True):
        for p, q in ((x.object_in_gripper, y.object_in_gripper), (x.gripper_in_object, y.gripper_in_object)):
            np.testing.assert_allclose(p.as_array7(), q.as_array7(), rtol=0.0, atol=1e-15)


def _same_trajectories(a: list[Trajectory], b: list[Trajectory]) -> None:
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        assert (x.candidate_id, x.gravity_id, x.mode, x.fell, x.steps, x.unstable) == \
            (y.candidate_id, y.gravity_id, y.mode, y.fell, y.steps, y.unstable)
        for name in ("times", "poses", "contacts", "forces", "qpos", "qpos_times"):
            np.testing.assert_array_equal(getattr(x, name), getattr(y, name), err_msg=name)


def _run_record() -> RunRecord:
    return RunRecord(
        generator="pbss 0.1.0", config={"object": "mug.obj", "trial": {"gravity": [[0, 0, -1]]}}, config_digest="ab12",
        versions={"pbss": "0.1.0", "mujoco": "3.3"}, machine=MachineRecord(cpus=2, platform="Linux", workers=2),
        object=ObjectRecord(path="/data/mug.obj", scale=0.001, scale_reason="read as millimetres", digest="d1",
                            watertight=False, extents_m=[0.08, 0.09, 0.1], mass_method="capped",
                            mass_method_note="the open mesh's holes are capped", cap_fraction=0.02),
        gripper=GripperRecord(name="franka_hand", source="grippers/franka_hand.xml", digest="g1",
                              max_opening_m=0.08, force_n=70.0),
        scene=SceneRecord(hulls=12, mass_kg=0.3, cached=True, decomposition_seconds=4.5, decomposition_cached=True),
        counts={"good": 1, "bad": 2}, candidates=3, trials=15, grasps=1, scene_cache_xml="/cache/scene.xml",
        confirmation={"discovered": 0, "confirmed": 0, "unconfirmed": 0, "unconfirmed_by_reason": {}},
        candidates_by_mode={"outer": 3, "inner": 0}, resumed_candidates=1, timings_s={"sampling": 1.5, "total": 9.0},
        source={"kind": "validate", "frame": "acronym"},
    )


# -- write → read: the same object -----------------------------------------------------------------

def test_candidates_round_trip(tmp_path: Path) -> None:
    cands = _candidates()
    p = save_candidates(tmp_path / "c.json", cands, object_path="/o.obj", gripper_name="robotiq_2f85", scale=0.5,
                        config=SamplerConfig(seed=3))
    cf = load_candidates(p)
    _same_candidates(list(cf.candidates), cands)
    assert (cf.object, cf.gripper, cf.scale, cf.config) == ("/o.obj", "robotiq_2f85", 0.5, SamplerConfig(seed=3))
    assert json.loads(p.read_text())["counts"] == {"outer": 2, "inner": 2}



def test_candidate_records_are_the_files_rows_checked(tmp_path: Path) -> None:
    cands = _candidates()
    p = save_candidates(tmp_path / "c.json", cands, object_path="/o.obj", gripper_name="franka_hand", scale=1.0)
    assert candidate_records(p) == [c.to_json() for c in cands]
    doc = json.loads(p.read_text())
    doc["candidates"][1]["mode"] = "sideways"
    p.write_text(json.dumps(doc))
    with pytest.raises(ValueError, match="'o000000001' has mode 'sideways'"):
        candidate_records(p)

def test_trajectories_round_trip_and_without_replay_states(tmp_path: Path) -> None:
    trajs = _trajectories(_candidates())
    save_trajectories(tmp_path / "t.npz", trajs)
    _same_trajectories(load_trajectories(tmp_path / "t.npz"), trajs)
    light = load_trajectories(tmp_path / "t.npz", with_qpos=False)
    assert all(t.qpos.shape == (0, 0) and len(t.qpos_times) == 0 for t in light)
    np.testing.assert_array_equal(light[3].poses, trajs[3].poses)


def test_trajectories_with_an_unknown_mode_are_refused(tmp_path: Path) -> None:
    trajs = _trajectories(_candidates(1))
    bad = [Trajectory(t.candidate_id, t.gravity_id, "sideways", t.times, t.poses, t.contacts, t.forces,  # type: ignore[arg-type]
                      t.qpos, t.qpos_times, t.fell, t.steps) for t in trajs]
    save_trajectories(tmp_path / "t.npz", bad)
    with pytest.raises(InputError, match="mode 'sideways': expected one of outer, inner"):
        load_trajectories(tmp_path / "t.npz")


def test_confirmations_round_trip_and_absent(tmp_path: Path) -> None:
    cands = [Candidate(c.id + CONFIRM_SUFFIX, c.mode, c.width, c.object_in_gripper, c.gripper_in_object,
                       c.sample_point) for c in _candidates(2)]
    trajs = _trajectories(cands)
    assert load_confirmations(tmp_path) == ([], [])
    obj = _run_record().object
    save_confirmations(tmp_path, cands, list(reversed(trajs)), obj=obj, gripper="franka_hand")
    got_c, got_t = load_confirmations(tmp_path, with_qpos=True)
    _same_candidates(got_c, cands)
    _same_trajectories(got_t, trajs)  # written in candidate order whatever order they came in
    assert load_candidates(tmp_path / "confirmations.json").object == obj.path


def test_run_record_round_trip(tmp_path: Path) -> None:
    rec = _run_record()
    write_run_record(tmp_path, rec)
    assert read_run_record(tmp_path) == rec
    doc = json.loads((tmp_path / "run.json").read_text())
    assert list(doc) == ["generator", "config", "config_digest", "versions", "machine", "object", "gripper", "scene",
                         "counts", "confirmation", "candidates", "candidates_by_mode", "trials", "grasps",
                         "resumed_candidates", "timings_s", "source"]
    assert list(doc["scene"]) == ["xml", "cache_xml", "hulls", "mass_kg", "cached", "decomposition_seconds",
                                  "decomposition_cached"]
    assert "mass_given_kg" not in doc["object"] and doc["object"]["cap_fraction"] == 0.02


def test_run_record_of_an_older_run_reads_with_defaults(tmp_path: Path) -> None:
    doc = _run_record().to_json()
    for key in ("confirmation", "candidates_by_mode", "resumed_candidates", "source"):
        doc.pop(key)
    for key in ("mass_method", "mass_method_note", "cap_fraction"):
        doc["object"].pop(key)
    (tmp_path / "run.json").write_text(json.dumps(doc))
    rec = read_run_record(tmp_path)
    assert (rec.confirmation, rec.candidates_by_mode, rec.resumed_candidates, rec.source) == ({}, {}, 0, None)
    assert rec.object.mass_method == "" and rec.object.cap_fraction is None


def test_run_record_refuses_what_is_not_one(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="not a finished PBSS run"):
        read_run_record(tmp_path)
    (tmp_path / "run.json").write_text('{"generator": "x"}')
    with pytest.raises(InputError, match="cannot be read as a run record .KeyError"):
        read_run_record(tmp_path)


def _results() -> tuple[list[CandidateResult], dict[str, Confirmation]]:
    cands = _candidates(3)
    good = Score(0.97, 0.98, 0.96, 1e-5, 1e-6, 0.99, Outcome.GOOD)
    disc = Score(0.4, 0.3, 0.5, 2e-3, 1e-3, 0.98, Outcome.DISCOVERED)
    bad = Score(0.1, 0.1, 0.1, 5e-3, 5e-3, 0.2, Outcome.BAD)
    ex = Explanation(Reason.NONE, 1e-4, 1e-3, (2, 2, 0))
    moved = Explanation(Reason.SLID, 0.012, 0.2, (1, 1, 0))
    res = [
        CandidateResult(cands[0].id, cands[0].mode, cands[0].width, cands[0].object_in_gripper, (good, good), 0,
                        cands[0].object_in_gripper, ("", ""), (ex, ex)),
        CandidateResult(cands[1].id, cands[1].mode, cands[1].width, cands[1].object_in_gripper, (good, disc), 1,
                        cands[2].object_in_gripper, ("", ""), (ex, moved)),
        CandidateResult(cands[2].id, cands[2].mode, cands[2].width, cands[2].object_in_gripper, (bad, good), 0,
                        cands[2].object_in_gripper, ("", ""), (moved, ex)),
    ]
    conf = CandidateResult(cands[1].id + CONFIRM_SUFFIX, cands[1].mode, cands[1].width, cands[2].object_in_gripper,
                           (good, good), 0, cands[2].object_in_gripper, ("", ""), (ex, ex))
    return res, {cands[1].id: Confirmation(cands[1].id, conf)}


def test_results_round_trip(tmp_path: Path) -> None:
    res, confirmed = _results()
    metric = MetricConfig(pos_th=0.002)
    write_results(tmp_path / "results.json", res, metric, confirmed=confirmed)
    saved = read_results(tmp_path / "results.json")
    assert saved.metric == metric
    assert saved.counts == {"fall": 0, "bad": 1, "good": 1, "discovered": 1, "unstable": 0}
    assert saved.confirmation is not None and saved.confirmation["confirmed"] == 1
    for r, s in zip(res, saved.candidates, strict=True):
        assert (s.id, s.mode, s.width, s.outcome, s.score, s.worst_gravity, s.reason) == \
            (r.candidate_id, r.mode, r.width, r.outcome, r.score, r.worst, r.reason)
        for x, y in ((s.object_in_gripper, r.object_in_gripper), (s.final_pose, r.final_pose)):
            np.testing.assert_allclose(x.as_array7(), y.as_array7(), rtol=0.0, atol=1e-15)
        assert s.row == json.loads(json.dumps(r.to_json() | ({"confirmation": s.row["confirmation"]}
                                                             if s.confirmation else {})))
    link = saved.candidates[1].confirmation
    assert link is not None and link.id == res[1].candidate_id + CONFIRM_SUFFIX and link.confirmed
    assert link.result is not None and link.result["confirms"] == res[1].candidate_id
    assert saved.candidates[0].confirmation is None
    assert saved.outcomes == {r.candidate_id: r.outcome.value for r in res}


def test_results_refuses_what_is_not_one(tmp_path: Path) -> None:
    (tmp_path / "results.json").write_text('{"metric": {}}')
    with pytest.raises(InputError, match="not a PBSS results file"):
        read_results(tmp_path / "results.json")


def _grasp_set() -> GraspSet:
    cands = _candidates(4)
    kinds = (GraspKind.GOOD, GraspKind.DISCOVERED, GraspKind.GOOD, GraspKind.DISCOVERED)
    grasps = [Grasp(c.id, k, c.mode, 0.9 + 0.01 * i, c.width, c.object_in_gripper)
              for i, (c, k) in enumerate(zip(cands, kinds, strict=True))]
    return GraspSet(object="/data/mug.obj", scale=0.001, gripper="franka_hand", generator="pbss 0.1.0", grasps=grasps)


def test_grasps_xml_and_npz_round_trip(tmp_path: Path) -> None:
    gs = _grasp_set()
    write_grasps_xml(tmp_path / "g.xml", gs)
    back = read_grasps_xml(tmp_path / "g.xml")
    assert (back.object, back.scale, back.gripper, back.generator) == (gs.object, gs.scale, gs.gripper, gs.generator)
    for a, b in zip(gs.grasps, back.grasps, strict=True):
        assert (a.id, a.kind, a.mode, a.width) == (b.id, b.kind, b.mode, pytest.approx(b.width, abs=1e-6))
        assert isinstance(b.kind, GraspKind)
        np.testing.assert_allclose(a.object_in_gripper.as_matrix(), b.object_in_gripper.as_matrix(), atol=1e-8)
    # poses are written to 9 significant digits, so a file read back is the grasps to 1e-8, not to the bit

    write_grasps_npz(tmp_path / "g.npz", gs)
    z = read_grasps_npz(tmp_path / "g.npz")
    assert len(z) == 4 and list(z.kind) == [g.kind.value for g in gs.grasps] and z.gripper == "franka_hand"
    np.testing.assert_array_equal(z.object_in_gripper, [g.object_in_gripper.as_matrix() for g in gs.grasps])
    np.testing.assert_array_equal(z.score, [g.score for g in gs.grasps])


def test_grasps_h5_round_trip_with_every_rejected_kind(tmp_path: Path) -> None:
    pytest.importorskip("h5py")
    gs = _grasp_set()
    p = _pose(np.random.default_rng(1))
    rejected = [Grasp("o1", GraspKind.UNSETTLED, "outer", 0.4, 0.02, p),
                Grasp("o1d", GraspKind.UNCONFIRMED, "outer", 0.0, 0.02, p),
                Grasp("o2", GraspKind.BAD, "inner", 0.1, 0.03, p), Grasp("o3", GraspKind.FALL, "outer", 0.0, 0.02, p),
                Grasp("o4", GraspKind.UNSTABLE, "outer", 0.0, 0.02, p)]
    reasons = ["moved", "not simulated", "slid", "dropped", "unstable"]
    write_grasps_h5(tmp_path / "g.h5", gs, rejected=rejected, reasons=reasons, obj={"file": gs.object, "scale": 0.001},
                    gripper={"type": "franka_hand"}, contacts=[(1, 1, 0)] * 9)
    h = read_grasps_h5(tmp_path / "g.h5")
    assert h.kinds == [g.kind.value for g in [*gs.grasps, *rejected]]
    assert h.confirms == ["", gs.grasps[1].id[:-1], "", gs.grasps[3].id[:-1], "", "o1", "", "", ""]
    assert h.reasons == ["", "", "", "", *reasons] and list(h.object_in_gripper) == [1] * 4 + [0] * 5


def test_grasps_xml_refuses_an_unknown_kind(tmp_path: Path) -> None:
    gs = _grasp_set()
    write_grasps_xml(tmp_path / "g.xml", gs)
    text = (tmp_path / "g.xml").read_text().replace('kind="good"', 'kind="great"', 1)
    (tmp_path / "g.xml").write_text(text)
    with pytest.raises(InputError, match="kind 'great': expected one of good, discovered, unsettled"):
        read_grasps_xml(tmp_path / "g.xml")


# -- a real run: read → write gives the bytes the run wrote ------------------------------------------

@pytest.fixture(scope="module")
def mug_run(tmp_path_factory: pytest.TempPathFactory, cache_dir: Path) -> Path:
    """The demo mug, heavy and slippery (so that some grasps are discovered and confirmed)."""
    base = tmp_path_factory.mktemp("io_run")
    cfg = load_config(None, {"object": str(demo_object(base)), "max_candidates": 8, "mode": "hst",
                             "trial.gravity": "five", "physics.friction": 0.05, "physics.density": 3000.0})
    stages.run_pipeline(cfg, out=base / "run", cache_dir=cache_dir)
    return base / "run"


@pytest.mark.slow
def test_every_file_of_a_run_reads_back_into_the_same_bytes(mug_run: Path, tmp_path: Path) -> None:
    rec = read_run_record(mug_run)
    write_run_record(tmp_path, rec)
    assert (tmp_path / "run.json").read_bytes() == (mug_run / "run.json").read_bytes()

    save_trajectories(tmp_path / "trajectories.npz", load_trajectories(mug_run / "trajectories.npz"))
    assert (tmp_path / "trajectories.npz").read_bytes() == (mug_run / "trajectories.npz").read_bytes()

    conf, conf_trajs = load_confirmations(mug_run, with_qpos=True)
    assert conf, "the heavy, slippery mug discovers grasps: they are confirmed"
    save_confirmations(tmp_path, conf, conf_trajs, obj=rec.object, gripper=rec.gripper.name)
    assert (tmp_path / "confirmations.npz").read_bytes() == (mug_run / "confirmations.npz").read_bytes()

    # Candidate.from_json normalises each quaternion, which may move its last bit (again at every
    # reading): a candidates file read back is its candidates to 1e-15, not to the bit
    for name in ("candidates.json", "confirmations.json"):
        cf = load_candidates(mug_run / name)
        again = tmp_path / "again" / name
        save_candidates(again, cf.candidates, object_path=cf.object, gripper_name=cf.gripper, scale=cf.scale)
        a, b = json.loads(again.read_text()), json.loads((mug_run / name).read_text())
        assert {k: v for k, v in a.items() if k != "candidates"} == {k: v for k, v in b.items() if k != "candidates"}
        _same_candidates(list(load_candidates(again).candidates), list(cf.candidates))

def _close(a: object, b: object, where: str = "") -> None:
    """Equal JSON documents, floats to 1e-15 (keys in the same order)."""
    if isinstance(a, dict) and isinstance(b, dict):
        assert list(a) == list(b), where
        for k in a:
            _close(a[k], b[k], f"{where}/{k}")
    elif isinstance(a, list) and isinstance(b, list):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _close(x, y, f"{where}[{i}]")
    elif isinstance(a, float) and isinstance(b, float):
        assert a == pytest.approx(b, rel=0.0, abs=1e-15), where
    else:
        assert a == b, where


@pytest.mark.slow
def test_results_and_grasps_rewritten_from_the_saved_trials_are_the_run_files(mug_run: Path, tmp_path: Path) -> None:
    """Re-scoring the saved trajectories under the run's thresholds and writing results.json,
    grasps.xml and grasps.npz again gives the run's files (the candidates' poses to 1e-15: reading
    candidates.json normalises their quaternions)."""
    run = pipeline.load_run(mug_run)
    metric = read_results(mug_run / "results.json").metric
    results = pipeline.score_candidates(run.candidates, run.trajectories, metric)
    confirmed = pipeline.confirm(results, run.candidates, run.confirmations, run.confirmation_trajectories, metric)
    write_results(tmp_path / "results.json", results, metric, confirmed=confirmed)
    _close(json.loads((tmp_path / "results.json").read_text()), json.loads((mug_run / "results.json").read_text()))
    gs = pipeline.grasp_set(results, obj=run.run.object.path, scale=run.run.object.scale,
                            gripper=run.run.gripper.name, confirmed=confirmed)
    write_grasps_xml(tmp_path / "grasps.xml", gs)
    assert (tmp_path / "grasps.xml").read_bytes() == (mug_run / "grasps.xml").read_bytes()  # 9 digits
    write_grasps_npz(tmp_path / "grasps.npz", gs)
    a, b = read_grasps_npz(tmp_path / "grasps.npz"), read_grasps_npz(mug_run / "grasps.npz")
    assert list(a.id) == list(b.id) and list(a.kind) == list(b.kind) and list(a.mode) == list(b.mode)
    np.testing.assert_array_equal(a.score, b.score)
    np.testing.assert_allclose(a.object_in_gripper, b.object_in_gripper, rtol=0.0, atol=1e-15)
    saved = read_results(mug_run / "results.json")
    assert saved.counts == run.run.counts
    assert [s.id for s in saved.candidates] == [c.id for c in run.candidates]


@pytest.mark.slow
def test_rescore_confirm_rewrites_confirmations_with_their_replay_states(mug_run: Path, tmp_path: Path) -> None:
    """``pbss rescore --confirm`` on a run that already has confirmations: the new confirmation
    trials are written beside the earlier ones (before, loading the run without replay states made
    the rewrite of confirmations.npz fail on mismatched qpos widths)."""
    import shutil

    run_dir = tmp_path / "run"
    shutil.copytree(mug_run, run_dir)
    metric = MetricConfig(pos_th=0.003, threshold=0.8)
    before = pipeline.rescore_confirmations(run_dir, metric)
    assert before["missing"] > 0 and load_confirmations(run_dir)[0], before  # the case this test is about
    pipeline.rescore_run(pipeline.load_run(run_dir), metric, simulate_missing=True, workers=1)
    assert pipeline.rescore_confirmations(run_dir, metric)["missing"] == 0
    conf, trajs = load_confirmations(run_dir, with_qpos=True)
    assert len({t.qpos.shape[1] for t in trajs}) == 1 and all(len(t.qpos) for t in trajs)
