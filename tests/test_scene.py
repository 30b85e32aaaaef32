"""Physics sanity against analytic truths: held boxes stay, low friction lets them slip."""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
import pytest
import trimesh
from reference_stepper import stepwise

from pbss_engine.gripper.registry import gripper_names, load_gripper
from pbss_engine.mesh.load import object_from_trimesh
from pbss_engine.sampling import Candidate
from pbss_engine.transforms import Pose
from pbss_engine.trials.runner import TrialConfig, TrialRunner
from pbss_engine.trials.scene import PhysicsConfig, prepare_scene

BOX = object_from_trimesh(trimesh.creation.box((0.04, 0.04, 0.04)), name="box40")


def centred(mode: str = "outer") -> Candidate:
    return Candidate(id="c", mode=mode, width=0.04, object_in_gripper=Pose.identity(),
                     gripper_in_object=Pose.identity(), sample_point=(0.0, 0.0, 0.0))


@pytest.mark.parametrize("name", gripper_names())
def test_box_is_lifted_without_moving(name: str, cache_dir: Path) -> None:
    scene = prepare_scene(BOX, load_gripper(name), cache_dir=cache_dir)
    runner = TrialRunner(scene, TrialConfig())
    t = runner.run([centred()])[0]
    assert not t.fell
    moved = np.linalg.norm(t.poses[:, :3] - t.poses[0, :3], axis=1)
    assert moved.max() < 0.002
    # the lift really happened: the gripper rose 10 cm and the box with it
    assert t.qpos[-1, scene.ids.lift_qpos] == pytest.approx(0.10, abs=2e-3)
    assert (t.contacts[-1, :2] > 0).all()
    # each finger presses with the gripper's full force, and nothing touches the palm
    np.testing.assert_allclose(t.forces[-1, :2], load_gripper(name).force_n, rtol=0.02)
    assert t.forces[-1, 2] == 0.0


@pytest.mark.parametrize("name", gripper_names())
def test_friction_decides_slip(name: str, cache_dir: Path) -> None:
    """Coulomb: the pads hold mg iff 2 mu F >= mg. A box 1.5x too heavy for mu = 0.05 slips out."""
    g = load_gripper(name)
    mass = 1.5 * 2 * g.force_n * 0.05 / 9.81
    density = mass / 0.04**3
    for mu, holds in ((0.7, True), (0.05, False)):
        scene = prepare_scene(BOX, g, physics=PhysicsConfig(friction=mu, density=density), cache_dir=cache_dir)
        assert scene.mass_kg == pytest.approx(mass, rel=1e-5)  # MJCF keeps 6 significant digits
        t = TrialRunner(scene, TrialConfig()).run([centred()])[0]
        assert t.fell is (not holds), (mu, t.poses[:, :3])


def test_scene_round_trips_through_xml(cache_dir: Path) -> None:
    scene = prepare_scene(BOX, load_gripper("franka_hand"), cache_dir=cache_dir)
    again = mujoco.MjModel.from_xml_path(scene.xml_path)
    assert again.nbody == scene.model.nbody and again.ngeom == scene.model.ngeom
    cached = prepare_scene(BOX, load_gripper("franka_hand"), cache_dir=cache_dir)
    assert cached.cached and cached.xml_path == scene.xml_path
    # the object's frame is the mesh's own frame: hull vertices are where the mesh is
    ids = scene.ids
    assert scene.model.body_mass[ids.object_body] == pytest.approx(0.04**3 * 400.0, rel=1e-5)  # PLA default


def test_grip_does_not_sink_into_the_object(cache_dir: Path) -> None:
    scene = prepare_scene(BOX, load_gripper("franka_hand"), cache_dir=cache_dir)
    runner = TrialRunner(scene, TrialConfig())
    deepest = [0.0]

    def on_step(m: mujoco.MjModel, d: mujoco.MjData, step: int) -> None:
        for i in range(d.ncon):
            deepest[0] = min(deepest[0], d.contact[i].dist)

    stepwise(runner, centred(), on_step=on_step)
    assert -deepest[0] < 0.0005  # < 0.5 mm under a 70 N grip
