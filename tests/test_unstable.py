"""Simulation instability: NaN, MuJoCo warnings and exploding contacts end a trial ``unstable``."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import trimesh
from reference_stepper import stepwise

from pbss_engine.gripper.registry import load_gripper
from pbss_engine.io.results import count_outcomes
from pbss_engine.io.trajectories import load_trajectories, save_trajectories
from pbss_engine.mesh.load import object_from_trimesh
from pbss_engine.metric import OUTCOME_RANK, MetricConfig, Outcome, score_poses
from pbss_engine.orchestration.run_folder import grasp_set, score_candidates
from pbss_engine.sampling import Candidate
from pbss_engine.transforms import Pose
from pbss_engine.trials.runner import MAX_OBJECT_SPEED, Trajectory, TrialConfig, TrialRunner
from pbss_engine.trials.scene import PhysicsConfig, Scene, prepare_scene

BOX = object_from_trimesh(trimesh.creation.box((0.04, 0.04, 0.04)), name="box40")
NAN_CTRL_STEP = 130  # after the release (100), inside the first record interval (100-150]


def cand(cid: str, pos: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> Candidate:
    pose = Pose.from_arrays(pos, [1.0, 0, 0, 0])
    return Candidate(id=cid, mode="outer", width=0.04, object_in_gripper=pose, gripper_in_object=pose.inverse(),  # type: ignore[arg-type]
                     sample_point=(0.0, 0.0, 0.0))


class Injecting(TrialRunner):
    """Candidates named ``nanvel*`` start with a NaN object velocity, ``nanctrl*`` get a NaN
    finger control from step NAN_CTRL_STEP on; the others run as usual."""

    def initial_state(self, candidate: Candidate) -> tuple[np.ndarray, Pose]:
        state, anchor = super().initial_state(candidate)
        if candidate.id.startswith("nanvel"):
            state[1 + self.model.nq + self.ids.object_dof] = np.nan
        return state, anchor

    def control_sequence(self, candidate: Candidate, anchor: Pose) -> np.ndarray:
        ctl = super().control_sequence(candidate, anchor)
        if candidate.id.startswith("nanctrl"):
            ctl[NAN_CTRL_STEP - 1 :, self.ids.finger_actuator] = np.nan
        return ctl


@pytest.fixture(scope="module")
def normal(cache_dir: Path) -> Scene:
    return prepare_scene(BOX, load_gripper("franka_hand"), cache_dir=cache_dir)


def same(a: Trajectory, b: Trajectory) -> None:
    assert (a.candidate_id, a.fell, a.steps, a.unstable) == (b.candidate_id, b.fell, b.steps, b.unstable)
    for f in ("times", "poses", "contacts", "forces", "qpos", "qpos_times"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)


def test_injected_nan_is_unstable_and_leaves_batch_mates_alone(normal: Scene) -> None:
    cs = [cand("good"), cand("nanvel"), cand("nanctrl"), cand("good2", (0.0, 0.003, 0.0))]
    runner = Injecting(normal, TrialConfig())
    one = runner.run(cs)
    many = Injecting(normal, TrialConfig(batch_size=4), nthread=2).run(cs)
    for a, b, c in zip(one, many, cs, strict=True):
        same(a, b)  # hst == hmt
        same(a, stepwise(runner, c))  # the Python path sees the same
        shown: list[int] = []
        w = runner.run_watched(c, on_chunk=lambda s0, st, ct: shown.append(s0))  # noqa: B023 - called at once
        assert w is not None
        same(a, w)  # the interactive viewer's path too
        tc = TrialConfig()  # the chunks that ran to their end are shown, the one that went bad is not
        assert shown == ([0] if a.steps else []) + list(range(tc.close_steps, a.steps, tc.record_every))
    good, nanvel, nanctrl, good2 = one
    assert nanvel.unstable.startswith("NaN, Inf or huge value in qvel") and "mjWARN_BADQVEL" in nanvel.unstable
    assert nanvel.unstable.endswith("at step 1")
    assert nanvel.fell and nanvel.steps == 0 and len(nanvel.poses) == 0  # nothing was recorded
    assert "mjWARN_BADCTRL" in nanctrl.unstable and nanctrl.unstable.endswith(f"at step {NAN_CTRL_STEP}")
    assert nanctrl.steps == 100 and len(nanctrl.poses) == 1  # ends at the last good record (the release)
    assert np.isfinite(nanctrl.qpos).all() and len(nanctrl.qpos) == 100 // TrialConfig().qpos_every + 1
    for t in (good, good2):
        assert t.unstable == "" and not t.fell
        same(t, TrialRunner(normal, TrialConfig()).run([cs[one.index(t)]])[0])  # as if run alone
    m = MetricConfig()
    assert score_poses(good.poses, good.fell, m, unstable=bool(good.unstable)).outcome is Outcome.GOOD
    assert score_poses(nanctrl.poses, nanctrl.fell, m, unstable=bool(nanctrl.unstable)).outcome is Outcome.UNSTABLE


def test_stiff_light_object_blows_up(cache_dir: Path) -> None:
    """A physically bad setup: a 64 mg box with 1e8 N/m contacts. MuJoCo finds a huge qacc,
    resets the data to qpos0 (a teleport back to the model's start) and warns."""
    scene = prepare_scene(BOX, load_gripper("franka_hand"), cache_dir=cache_dir,
                          physics=PhysicsConfig(density=1e-3, solref=(-1e8, -1.0)))
    runner = TrialRunner(scene, TrialConfig(), nthread=2)
    t = runner.run([cand("c")])[0]
    assert "mjWARN_BADQACC" in t.unstable and "reset" in t.unstable, t.unstable
    assert t.fell and t.steps == 0
    same(t, stepwise(runner, cand("c")))


def test_exploding_contact_is_caught_by_the_speed_check(cache_dir: Path) -> None:
    """No MuJoCo warning, but the object leaves at metres per record interval: not physics."""
    scene = prepare_scene(BOX, load_gripper("franka_hand"), cache_dir=cache_dir,
                          physics=PhysicsConfig(density=1e-4, solref=(-1e6, -1.0), impratio=10.0))
    runner = TrialRunner(scene, TrialConfig())
    t = runner.run([cand("c")])[0]
    assert t.unstable.startswith("object moved") and f"faster than {MAX_OBJECT_SPEED:g} m/s" in t.unstable
    moved = float(t.unstable.split()[2])
    assert moved > MAX_OBJECT_SPEED * TrialConfig().record_every * scene.model.opt.timestep
    same(t, stepwise(runner, cand("c")))


def test_rescoring_keeps_unstable_trials_unstable(normal: Scene, tmp_path: Path) -> None:
    cs = [cand("good"), cand("nanctrl"), cand("nanvel")]
    trajs = Injecting(normal, TrialConfig()).run(cs)
    lax = MetricConfig(pos_th=1.0, rot_th=1.0, threshold=0.0, discovered_threshold=0.0)  # everything else is good
    for metric in (MetricConfig(), lax):
        res = score_candidates(cs, trajs, metric)
        assert [r.outcome for r in res] == [Outcome.GOOD, Outcome.UNSTABLE, Outcome.UNSTABLE]
        assert count_outcomes(res)["unstable"] == 2
        assert [g.id for g in grasp_set(res, obj="box", scale=1.0, gripper="franka_hand").grasps] == ["good"]
    res = score_candidates(cs, trajs, MetricConfig())
    j = json.loads(json.dumps(res[1].to_json()))
    assert j["outcome"] == "unstable" and "mjWARN_BADCTRL" in j["unstable"]
    assert "mjWARN_BADCTRL" in j["per_gravity"][0]["unstable"]
    assert "unstable" not in res[0].to_json() and "unstable" not in res[0].to_json()["per_gravity"][0]
    assert res[2].final_pose == cs[2].object_in_gripper  # no pose was recorded: the candidate's

    path = tmp_path / "t.npz"
    save_trajectories(path, trajs)
    back = load_trajectories(path)
    assert [t.unstable for t in back] == [t.unstable for t in trajs]
    assert [r.outcome for r in score_candidates(cs, back, lax)] == [Outcome.GOOD, Outcome.UNSTABLE, Outcome.UNSTABLE]


def test_old_trajectory_files_load_as_stable(normal: Scene, tmp_path: Path) -> None:
    trajs = TrialRunner(normal, TrialConfig()).run([cand("good")])
    path = tmp_path / "t.npz"
    save_trajectories(path, trajs)
    with np.load(path) as z:
        old = {k: z[k] for k in z.files if k != "unstable"}
    old["version"] = np.array(1)
    np.savez_compressed(tmp_path / "old.npz", **old)  # type: ignore[arg-type]
    (t,) = load_trajectories(tmp_path / "old.npz")
    assert t.unstable == ""
    same(t, replace(trajs[0], forces=trajs[0].forces.astype(np.float32).astype(float)))


def test_unstable_is_the_worst_outcome_and_has_its_own_colour() -> None:
    from pbss_viz.palette import FAILED, outcome_group, outcome_rgb

    assert min(OUTCOME_RANK, key=OUTCOME_RANK.__getitem__) is Outcome.UNSTABLE
    assert not Outcome.UNSTABLE.kept
    assert outcome_group(Outcome.UNSTABLE) == "failed"
    assert outcome_rgb(Outcome.UNSTABLE) not in (FAILED, outcome_rgb(Outcome.GOOD), outcome_rgb(Outcome.DISCOVERED))
