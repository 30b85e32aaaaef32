"""The ROS layer's parts that need no ROS: the pbss.ros/1 request checks, the CLI plugin, the
localhost setting, and that the engine never imports ROS. These run without the ros extra."""

from __future__ import annotations

import base64
import json
import math
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import trimesh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pbss_engine.errors import MissingDependencyError, PbssError
from pbss_ros.protocol import RequestError, parse_request

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def box(tmp_path_factory: pytest.TempPathFactory) -> Path:
    p = tmp_path_factory.mktemp("obj") / "box.stl"
    trimesh.creation.box((0.04, 0.03, 0.05)).export(p)
    return p


def req(box: Path, **over: Any) -> str:
    d: dict[str, Any] = {"version": 1, "object": {"path": str(box)}, "gripper": "franka_hand", **over}
    return json.dumps(d, allow_nan=True)


def test_engine_and_the_ros_layers_plain_parts_never_import_ros() -> None:
    code = ("import sys, pbss_engine, pbss_engine.cli as c, pbss_engine.orchestration.run_folder, pbss_engine.orchestration.validate, "
            "pbss_engine.orchestration.batch, pbss_engine.gripper.parallel_jaw; c.build_parser(c._plugins()); "
            "import pbss_ros.commands, pbss_ros.protocol, pbss_ros.jobs, pbss_ros.network; "
            "bad = sorted(m for m in sys.modules if m.split('.')[0] in "
            "('rclpy', 'rosidl_parser', 'std_msgs', 'geometry_msgs', 'visualization_msgs', 'action_msgs')); "
            "print(bad); sys.exit(1 if bad else 0)")
    r = subprocess.run([sys.executable, "-c", code], check=False, cwd=ROOT, capture_output=True, text=True,
                       timeout=120, env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert r.returncode == 0, r.stdout + r.stderr


def test_generate_request_becomes_run_options(box: Path, tmp_path: Path) -> None:
    job = parse_request("generate_grasps", req(box, units="mm", grasp_mode="inner", fit=True,
                                               options={"max_candidates": 5, "seed": 3, "gravity": "five",
                                                        "config": {"trial.hold_steps": 300}}), inbox=tmp_path)
    assert job.object_path == box and job.gripper == "franka_hand" and len(job.goal_id) == 32
    assert job.overrides == {"scale": 0.001, "fit_to_gripper": True, "max_candidates": 5, "seed": 3,
                             "trial.gravity": "five", "trial.hold_steps": 300, "sampler.grasp_mode": "inner"}


def test_mesh_bytes_are_stored_by_content(box: Path, tmp_path: Path) -> None:
    data = base64.b64encode(box.read_bytes()).decode()
    a = parse_request("generate_grasps", req(box, object={"data": data, "format": "stl", "name": "part 1"}),
                      inbox=tmp_path)
    b = parse_request("generate_grasps", req(box, object={"data": data, "format": "STL"}), inbox=tmp_path)
    assert a.object_path.read_bytes() == box.read_bytes() == b.object_path.read_bytes()
    assert a.object_path.name.startswith("part1-") and a.object_path.suffix == ".stl"


def test_validate_request_poses_and_transforms_agree(box: Path, tmp_path: Path) -> None:
    q = [math.cos(0.3), 0.0, math.sin(0.3), 0.0]
    a = parse_request("validate_grasps", req(box, poses=[{"pos": [0.01, 0.0, 0.02], "quat": q}]), inbox=tmp_path)
    assert a.transforms is not None
    b = parse_request("validate_grasps", req(box, transforms=a.transforms.tolist(), frame="acronym",
                                             grasp_mode="inner"), inbox=tmp_path)
    assert b.transforms is not None and b.frame == "acronym" and b.mode == "inner"
    np.testing.assert_allclose(a.transforms, b.transforms)
    np.testing.assert_allclose(a.transforms[0, :3, 3], [0.01, 0.0, 0.02])


@pytest.mark.parametrize(("kind", "over", "says"), [
    ("generate_grasps", {"object": {"path": "/no/such.stl"}}, "does not exist on the node's machine"),
    ("generate_grasps", {"object": {"path": "relative.stl"}}, "is relative: give an absolute path"),
    ("generate_grasps", {"object": {"data": "%%%", "format": "stl"}}, "not valid base64"),
    ("generate_grasps", {"object": {"data": "AAAA", "format": "ply"}}, "object.format must be 'stl' or 'obj'"),
    ("generate_grasps", {"object": None}, "'object' is missing"),
    ("generate_grasps", {"gripper": "robotiq_2f58"}, "did you mean 'robotiq_2f85'"),
    ("generate_grasps", {"gripper": {"finger_height": 0.02}}, "need finger_height, finger_width, finger_depth"),
    ("generate_grasps", {"gripper": {"finger_height": 0.02, "finger_width": 0.01, "finger_depth": 0.05,
                                     "opening": math.inf}}, "gripper.opening must be a finite number"),
    ("generate_grasps", {"options": {"config": {"mode": "interactive"}}}, "may not set mode 'interactive'"),
    ("generate_grasps", {"options": {"max_candidates": -1}}, "max_candidates must be ≥ 0"),
    ("generate_grasps", {"version": 2}, "payload version 2 is not supported"),
    ("generate_grasps", {"goal_id": "abc"}, "is not a UUID"),
    ("generate_grasps", {"colour": "red"}, "unknown request field(s) colour"),
    ("generate_grasps", {"max_grasps": -2}, "max_grasps must be an integer"),
    ("validate_grasps", {"poses": [{"pos": [0, 0, 0], "quat": [math.nan, 0, 0, 1]}]}, "poses[0].quat must be a finite"),
    ("validate_grasps", {"poses": [{"pos": [0, 0], "quat": [1, 0, 0, 0]}]}, "needs 3 position values"),
    ("validate_grasps", {"transforms": [(np.eye(4) * 2).tolist()]}, "not orthonormal"),
    ("validate_grasps", {"transforms": [[1, 2, 3]]}, "must be a list of 4x4 matrices"),
    ("validate_grasps", {"poses": [{"pos": [0, 0, 0], "quat": [1, 0, 0, 0]}], "grasp_mode": "both"},
     "grasp_mode must be 'outer'"),
])
def test_bad_requests_name_the_problem(box: Path, tmp_path: Path, kind: str, over: dict[str, Any], says: str) -> None:
    with pytest.raises(PbssError) as e:  # RequestError, or the config's own ConfigError for option values
        parse_request(kind, req(box, **over), inbox=tmp_path)  # type: ignore[arg-type]
    assert says in str(e.value) and "\n" not in str(e.value)


def test_not_json(tmp_path: Path) -> None:
    with pytest.raises(RequestError, match="not JSON"):
        parse_request("generate_grasps", "{oops", inbox=tmp_path)


def test_cli_plugin_flags_have_help_and_the_entry_point_is_declared() -> None:
    import argparse

    from pbss_engine.cli import build_parser
    from pbss_ros import commands

    parser = build_parser([commands])
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    ros = sub.choices["ros"]
    for a in ros._actions:
        if a.dest != "help":
            assert a.help and ("default" in a.help), a.dest
    assert 'ros = "pbss_ros.commands"' in (ROOT / "pyproject.toml").read_text()


def test_pbss_ros_without_the_extra_says_how_to_install(monkeypatch: pytest.MonkeyPatch) -> None:
    from pbss_ros import commands

    monkeypatch.setitem(sys.modules, "rclpy", None)  # import rclpy now raises ImportError
    monkeypatch.setenv("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
    args = commands.argparse.Namespace(network=True, root=Path("x"), cache=None, domain_id=None)
    with pytest.raises(MissingDependencyError, match=r"pip install -e '\.\[ros\]'"):
        commands.cmd_ros(args)


def test_localhost_by_default(monkeypatch: pytest.MonkeyPatch) -> None:
    from pbss_ros.network import LOCALHOST_PROFILE, configure_middleware

    monkeypatch.setenv("FASTDDS_DEFAULT_PROFILES_FILE", "mine.xml")  # recorded, so restored afterwards
    monkeypatch.delenv("FASTDDS_DEFAULT_PROFILES_FILE")
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "SUBNET")
    assert configure_middleware(network=True) == {}
    assert "FASTDDS_DEFAULT_PROFILES_FILE" not in os.environ
    assert configure_middleware() == {"FASTDDS_DEFAULT_PROFILES_FILE": str(LOCALHOST_PROFILE)}
    assert "ROS_AUTOMATIC_DISCOVERY_RANGE" not in os.environ and LOCALHOST_PROFILE.is_file()
    monkeypatch.setenv("RMW_IMPLEMENTATION", "rmw_cyclonedds_cpp")
    assert configure_middleware() == {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}


json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-10**6, 10**6) | st.floats(allow_nan=True) | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=4),
    max_leaves=12)
FIELDS = ["object", "scale", "units", "fit", "gripper", "grasp_mode", "options", "max_grasps", "force", "poses",
          "transforms", "frame", "goal_id", "version"]


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(kind=st.sampled_from(["generate_grasps", "validate_grasps"]),
       fields=st.dictionaries(st.sampled_from(FIELDS), json_values, max_size=6))
def test_any_json_request_is_a_job_or_one_clear_error(box: Path, tmp_path: Path, kind: str,
                                                      fields: dict[str, Any]) -> None:
    """Whatever a client sends, the node's check answers with a job or a PbssError, never a crash."""
    d = {"object": {"path": str(box)}, "gripper": "franka_hand", **fields}
    try:
        parse_request(kind, json.dumps(d, allow_nan=True), inbox=tmp_path)  # type: ignore[arg-type]
    except PbssError as e:
        assert str(e) and "\n" not in str(e)
