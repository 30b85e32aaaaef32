"""The simulator interface (pbss_engine.sim): backends, the runner cache, settling, MuJoCo Warp."""

from __future__ import annotations

import os
from pathlib import Path

import mujoco
import numpy as np
import pytest
import trimesh

from pbss_engine.config import RunConfig, load_config
from pbss_engine.errors import ConfigError
from pbss_engine.gripper.registry import load_gripper
from pbss_engine.mesh.demo import demo_object
from pbss_engine.mesh.load import object_from_trimesh
from pbss_engine.orchestration.run_folder import load_inputs, run_candidates, score_candidates
from pbss_engine.sampling import Candidate
from pbss_engine.sim.backends import make_simulator
from pbss_engine.sim.interface import PhysicsBackend
from pbss_engine.sim.mujoco_backend import MujocoSimulator
from pbss_engine.sim.settle import settle
from pbss_engine.transforms import Pose
from pbss_engine.trials.runner import GRAVITY_SETS, RunnerCache, TrialConfig, TrialRunner
from pbss_engine.trials.scene import Scene, prepare_scene

BOX = object_from_trimesh(trimesh.creation.box((0.04, 0.04, 0.04)), name="box40")
WARP_OPT_IN = "PBSS_WARP_TESTS"  # the Warp kernels compile for minutes on a clean machine


@pytest.fixture(scope="module")
def franka_box(cache_dir: Path) -> Scene:
    return prepare_scene(BOX, load_gripper("franka_hand"), cache_dir=cache_dir)


def test_backend_is_an_enum_and_unknown_names_list_the_choices() -> None:
    assert PhysicsBackend.parse("warp") is PhysicsBackend.WARP
    with pytest.raises(ConfigError, match="mujoco, warp"):
        PhysicsBackend.parse("bullet")
    with pytest.raises(ConfigError, match="physics_backend must be one of mujoco, warp"):
        RunConfig(physics_backend="bullet")  # type: ignore[arg-type]
    assert isinstance(make_simulator("mujoco", mujoco.MjModel.from_xml_string("<mujoco/>")), MujocoSimulator)


def test_runner_and_settle_leave_the_callers_model_alone(franka_box: Scene) -> None:
    before = franka_box.model.opt.gravity.copy()
    runner = TrialRunner(franka_box, TrialConfig(gravity=GRAVITY_SETS["six"], gravity_magnitude=3.0))
    np.testing.assert_array_equal(franka_box.model.opt.gravity, before)
    assert runner.models[1].opt.gravity[2] == pytest.approx(3.0)  # each direction simulates a copy
    d = settle(franka_box.model, actuator=runner.ids.finger_actuator, ctrl=0.0, steps=5)
    np.testing.assert_array_equal(franka_box.model.opt.gravity, before)
    assert d.time > 0


def test_settle_is_stepping_without_gravity() -> None:
    free = mujoco.MjModel.from_xml_string("""<mujoco><worldbody><body><joint type="slide" name="s"/>
        <geom size="0.1"/></body></worldbody><actuator><motor joint="s"/></actuator></mujoco>""")
    d = settle(free, actuator=0, ctrl=0.0, steps=100)
    assert d.qpos[0] == 0.0  # gravity off: a free slide stays put
    d = mujoco.MjData(free)
    for _ in range(100):
        mujoco.mj_step(free, d)
    assert d.qpos[0] < 0.0  # with gravity it falls


def test_runner_cache_reuses_runners_and_drops_a_scene(franka_box: Scene) -> None:
    cache = RunnerCache(size=2)
    a = cache.get(franka_box.xml_path, TrialConfig())
    assert cache.get(franka_box.xml_path, TrialConfig()) is a
    assert cache.get(franka_box.xml_path, TrialConfig(), nthread=2) is not a
    cache.drop(franka_box.xml_path)
    assert cache.get(franka_box.xml_path, TrialConfig()) is not a


def test_simulator_chunks_equal_one_rollout(franka_box: Scene) -> None:
    """The interface's chunks are a partition: two chunks give the states of one."""
    runner = TrialRunner(franka_box, TrialConfig())
    sim = MujocoSimulator(franka_box.model)
    pose = Pose.from_arrays((0.0, 0.0, 0.0), [1.0, 0, 0, 0])
    c = Candidate(id="c", mode="outer", width=0.04, object_in_gripper=pose, gripper_in_object=pose.inverse(),  # type: ignore[arg-type]
                  sample_point=(0.0, 0.0, 0.0))
    state, anchor = runner.initial_state(c)
    ctl = runner.control_sequence(c, anchor)[None, :100]
    g = runner.gravity[:1]
    whole = sim.rollout(state[None], ctl, g, every=10)
    assert whole.states.shape == (1, 10, runner.nstate) and whole.faults == ("",)
    first = sim.rollout(state[None], ctl[:, :50], g, every=10)
    assert first.states.shape[1] == 5
    np.testing.assert_array_equal(first.states[0], whole.states[0, :5])


# -- MuJoCo Warp ------------------------------------------------------------------------------


def test_warp_state_layout_matches_mujoco(franka_box: Scene) -> None:
    pytest.importorskip("mujoco_warp", reason="the warp extra is not installed")
    from pbss_engine.sim.warp_backend import state_layout

    m = franka_box.model
    layout = state_layout(m)
    d = mujoco.MjData(m)
    d.time = 1.5
    d.qpos[:] = np.arange(m.nq)
    d.qvel[:] = -np.arange(m.nv)
    s = np.empty(mujoco.mj_stateSize(m, mujoco.mjtState.mjSTATE_FULLPHYSICS))
    mujoco.mj_getState(m, d, s, mujoco.mjtState.mjSTATE_FULLPHYSICS)
    for name, (offset, size) in layout.items():
        np.testing.assert_array_equal(s[offset : offset + size], np.atleast_1d(getattr(d, name)).ravel(), err_msg=name)


@pytest.mark.slow
@pytest.mark.warp
def test_warp_agrees_with_mujoco_on_outcome_labels(tmp_path: Path, cache_dir: Path) -> None:
    """≥ 95 % of the demo mug's candidates get the same label from MuJoCo Warp (CPU) as from MuJoCo C.

    Opt-in (PBSS_WARP_TESTS=1): the first run compiles MuJoCo Warp's kernels, 2–4 minutes on 2
    cores (then cached in ~/.cache/warp), and the CPU steps 20 trials in ~30 s.
    """
    pytest.importorskip("mujoco_warp", reason="the warp extra is not installed")
    if not os.environ.get(WARP_OPT_IN):
        pytest.skip(f"set {WARP_OPT_IN}=1 to run the MuJoCo Warp agreement test (compiles kernels for minutes)")
    import warp as wp

    wp.config.quiet = True
    cfg = load_config(None, {"object": str(demo_object(tmp_path)), "max_candidates": 20})
    gripper, obj = load_inputs(cfg)
    scene = prepare_scene(obj, gripper, physics=cfg.physics, decomposition=cfg.decomposition, cache_dir=cache_dir)
    cands = run_candidates(cfg, obj, gripper)
    ref = TrialRunner(scene, cfg.trial, nthread=2).run(cands)
    got = TrialRunner(scene, cfg.trial, simulator=make_simulator("warp", scene.model, device="cpu")).run(cands)
    assert [t.candidate_id for t in got] == [t.candidate_id for t in ref]
    a = score_candidates(cands, ref, cfg.metric)
    b = score_candidates(cands, got, cfg.metric)
    same = sum(x.outcome is y.outcome for x, y in zip(a, b, strict=True))
    assert same >= 0.95 * len(a), [(x.candidate_id, x.outcome, y.outcome) for x, y in zip(a, b, strict=True)]
    assert not any(t.unstable for t in got)
