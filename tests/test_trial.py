"""Trials: outcomes on constructed cases, and the batched path against the Python reference."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import mujoco
import numpy as np
import pytest
import trimesh
from reference_stepper import stepwise

from pbss_engine.gripper.registry import load_gripper
from pbss_engine.mesh.load import object_from_trimesh
from pbss_engine.metric import MetricConfig, Outcome, score_poses
from pbss_engine.sampling import Candidate
from pbss_engine.transforms import Pose, axis_angle_quat
from pbss_engine.trials.runner import GRAVITY_SETS, STATE_SPEC, Trajectory, TrialConfig, TrialRunner
from pbss_engine.trials.scene import PhysicsConfig, prepare_scene

BOX = object_from_trimesh(trimesh.creation.box((0.04, 0.04, 0.04)), name="box40")


def cand(cid: str, pos: tuple[float, float, float] = (0.0, 0.0, 0.0), quat: np.ndarray | None = None,
         mode: str = "outer") -> Candidate:
    pose = Pose.from_arrays(pos, [1.0, 0, 0, 0] if quat is None else quat)
    return Candidate(id=cid, mode=mode, width=0.04, object_in_gripper=pose, gripper_in_object=pose.inverse(),  # type: ignore[arg-type]
                     sample_point=(0.0, 0.0, 0.0))


@pytest.fixture(scope="module")
def franka_box(cache_dir: Path):  # type: ignore[no-untyped-def]
    return prepare_scene(BOX, load_gripper("franka_hand"), cache_dir=cache_dir)


def test_centred_box_is_good_and_below_fingertips_falls(franka_box) -> None:  # type: ignore[no-untyped-def]
    runner = TrialRunner(franka_box, TrialConfig())
    good, fall = runner.run([cand("good"), cand("low", (0.0, 0.0, -0.06))])
    assert score_poses(good.poses, good.fell, MetricConfig()).outcome is Outcome.GOOD
    assert fall.fell and fall.steps < TrialConfig().nstep  # stopped early
    assert score_poses(fall.poses, fall.fell, MetricConfig()).outcome is Outcome.FALL


def test_flared_rod_slides_into_a_new_grasp(cache_dir: Path) -> None:
    """Discovered: a slippery rod slides down through the pads until its flare wedges in."""
    rod = trimesh.creation.box((0.016, 0.016, 0.04))
    rod.apply_translation([0, 0, -0.02])
    corners = [[sx * h, sy * h, z] for h, z in ((0.008, 0.0), (0.02, 0.02)) for sx in (-1, 1) for sy in (-1, 1)]
    flared = object_from_trimesh(
        trimesh.boolean.union([rod, trimesh.convex.convex_hull(np.array(corners))], engine="manifold"), name="flared_rod"
    )
    scene = prepare_scene(flared, load_gripper("franka_hand"), cache_dir=cache_dir,
                          physics=PhysicsConfig(friction=0.01, density=20000.0))
    t = TrialRunner(scene, TrialConfig()).run([cand("rod", (0.0, 0.0, 0.012))])[0]
    s = score_poses(t.poses, t.fell, MetricConfig())
    assert s.outcome is Outcome.DISCOVERED, s
    assert t.poses[-1, 2] < t.poses[0, 2] - 0.01  # it slid more than a centimetre, then held
    assert np.linalg.norm(t.poses[-1, :3] - t.poses[-3, :3]) < 1e-4


def test_rollout_matches_python_reference(franka_box) -> None:  # type: ignore[no-untyped-def]
    runner = TrialRunner(franka_box, TrialConfig())
    cs = [cand("a"), cand("b", (0.0, 0.004, 0.005), axis_angle_quat([0, 0, 1], 0.3)), cand("c", (0.0, 0.0, -0.06))]
    fast = runner.run(cs)
    for c, f in zip(cs, fast, strict=True):
        same(stepwise(runner, c), f)
    assert fast[2].fell and not fast[0].fell  # both ways of ending a trial are compared


def same(a: Trajectory, b: Trajectory) -> None:
    assert (a.candidate_id, a.gravity_id, a.mode, a.fell, a.steps, a.unstable) == \
        (b.candidate_id, b.gravity_id, b.mode, b.fell, b.steps, b.unstable)
    for f in ("times", "poses", "contacts", "forces", "qpos", "qpos_times"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)


def watched(runner: TrialRunner, c: Candidate, g: int) -> tuple[Trajectory | None, list[tuple[int, np.ndarray, np.ndarray]]]:
    """run_watched's trajectory and what its watcher saw: (first step, states, controls) per chunk."""
    chunks: list[tuple[int, np.ndarray, np.ndarray]] = []

    def keep(s0: int, states: np.ndarray, controls: np.ndarray) -> None:
        chunks.append((s0, states.copy(), controls.copy()))

    return runner.run_watched(c, g, on_chunk=keep), chunks


def reference_states(runner: TrialRunner, c: Candidate, g: int) -> np.ndarray:
    """(steps, nstate) the reference stepper's state after every step."""
    out: list[np.ndarray] = []

    def grab(m: mujoco.MjModel, d: mujoco.MjData, step: int) -> None:
        full = np.empty(runner.nstate)
        mujoco.mj_getState(m, d, full, STATE_SPEC)
        out.append(full)

    stepwise(runner, c, g, on_step=grab)
    return np.array(out)


def test_a_watched_trial_is_the_batched_one_and_shows_every_step(franka_box) -> None:  # type: ignore[no-untyped-def]
    """run_watched (the interactive viewer's path) records what run records, and the states it
    shows are the reference stepper's after every step, bit for bit."""
    cfg = TrialConfig(gravity=GRAVITY_SETS["six"][:2])
    runner = TrialRunner(franka_box, cfg)
    cs = [cand("a", (0.0, 0.003, 0.002)), cand("low", (0.0, 0.0, -0.06))]
    batched = runner.run(cs)
    for k, (c, g) in enumerate((c, g) for c in cs for g in range(2)):
        t, chunks = watched(runner, c, g)
        assert t is not None
        same(t, batched[k])
        firsts = [s0 for s0, _, _ in chunks]
        assert firsts == [0, cfg.close_steps, *range(cfg.close_steps + cfg.record_every, t.steps, cfg.record_every)]
        shown = np.concatenate([st for _, st, _ in chunks])
        assert len(shown) == t.steps and (np.diff(shown[:, 0]) > 0).all()  # every step once, in order
        _, anchor = runner.initial_state(c)
        np.testing.assert_array_equal(np.concatenate([ct for _, _, ct in chunks]),
                                      runner.control_sequence(c, anchor)[: t.steps])
        np.testing.assert_array_equal(shown, reference_states(runner, c, g)[: t.steps])
    assert batched[2].fell and not batched[0].fell


def test_a_watcher_can_stop_a_trial(franka_box) -> None:  # type: ignore[no-untyped-def]
    runner = TrialRunner(franka_box, TrialConfig())
    seen: list[int] = []

    def stop_in_the_lift(s0: int, states: np.ndarray, controls: np.ndarray) -> bool:
        seen.append(s0)
        return s0 > TrialConfig().close_steps

    assert runner.run_watched(cand("a"), on_chunk=stop_in_the_lift) is None
    assert seen == [0, 100, 150]
    # the runner is not left half-way: the next trial is the batched one
    t = runner.run_watched(cand("a"), on_chunk=lambda *a: False)
    assert t is not None
    same(t, runner.run([cand("a")])[0])


def test_threads_and_batching_do_not_change_results(franka_box) -> None:  # type: ignore[no-untyped-def]
    cs = [cand(f"c{i}", (0.0, 0.002 * (i % 3), 0.004 * (i % 4) - 0.006), axis_angle_quat([0, 1, 0], 0.2 * i))
          for i in range(8)]
    one = TrialRunner(franka_box, TrialConfig(batch_size=3), nthread=1).run(cs)
    many = TrialRunner(franka_box, TrialConfig(batch_size=8), nthread=2).run(cs)
    for a, b in zip(one, many, strict=True):
        assert a.candidate_id == b.candidate_id
        np.testing.assert_array_equal(a.poses, b.poses)
        assert a.fell == b.fell


def test_gravity_directions(franka_box) -> None:  # type: ignore[no-untyped-def]
    cfg = TrialConfig(gravity=GRAVITY_SETS["six"])
    trajs = TrialRunner(franka_box, cfg, nthread=2).run([cand("g")])
    assert [t.gravity_id for t in trajs] == list(range(6))
    assert all(not t.fell for t in trajs)  # a centred 70 N grip holds a 26 g box every way


def test_trial_config_errors() -> None:
    from pbss_engine.errors import ConfigError

    with pytest.raises(ConfigError, match="record_every"):
        TrialConfig(lift_steps=201)
    with pytest.raises(ConfigError, match="lift_height"):
        TrialConfig(lift_height=0.5)
    with pytest.raises(ConfigError, match="gravity"):
        TrialConfig(gravity=((0.0, 0.0, 0.0),))
    assert replace(TrialConfig(), hold_steps=300).nstep == 600


def test_decided_trials_stop_with_the_label_of_the_whole_trial(franka_box) -> None:  # type: ignore[no-untyped-def]
    """stop_when_decided: a still, good grasp stops at the end of the lift, a grasp that slides
    out stops as a fall as before; what was recorded is the full trial's prefix, bit for bit, and
    the Python reference stops at the same record."""
    full_cfg = TrialConfig()
    stop_cfg = replace(full_cfg, stop_when_decided=MetricConfig())
    cs = [cand("good"), cand("b", (0.0, 0.004, 0.005), axis_angle_quat([0, 0, 1], 0.3)), cand("low", (0.0, 0.0, -0.06))]
    full = TrialRunner(franka_box, full_cfg).run(cs)
    runner = TrialRunner(franka_box, stop_cfg)
    cut = runner.run(cs)
    good = cut[0]
    assert not good.fell and good.steps == full_cfg.close_steps + full_cfg.lift_steps < full_cfg.nstep
    for f, c, cd in zip(full, cut, cs, strict=True):
        r = len(c.poses)
        np.testing.assert_array_equal(f.poses[:r], c.poses)
        np.testing.assert_array_equal(f.qpos[: len(c.qpos)], c.qpos)
        assert score_poses(c.poses, c.fell, MetricConfig()).outcome is score_poses(f.poses, f.fell, MetricConfig()).outcome
        ref = stepwise(runner, cd)
        assert (ref.steps, ref.fell) == (c.steps, c.fell)
        np.testing.assert_array_equal(ref.poses, c.poses)
    assert cut[2].fell and cut[2].steps == full[2].steps  # a fall is a fall


def test_no_stop_before_a_shake() -> None:
    cfg = TrialConfig(shake_steps=100, stop_when_decided=MetricConfig())
    still = np.tile([0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0], (1, cfg.nrecord - 1, 1))
    assert not cfg.decided(still)[0]
    assert TrialConfig(stop_when_decided=MetricConfig()).decided(still[:, :6])[0]
