"""The ROS 2 node with real rclpy and the real middleware: a server and clients in two ROS
contexts (two DDS participants, talking over Fast DDS on the loopback), no mocks.

Skipped, with the reason, where the ``ros`` extra is not installed.
"""

from __future__ import annotations

import json
import math
import os
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import trimesh

rclpy = pytest.importorskip("rclpy", reason="the ros extra is not installed (pip install -e '.[ros]')")

from pbss_ros.network import configure_middleware  # noqa: E402

configure_middleware()  # localhost only, as `pbss ros` does; before any context starts

from action_msgs.msg import GoalStatus, GoalStatusArray  # noqa: E402
from geometry_msgs.msg import PoseArray  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from visualization_msgs.msg import Marker, MarkerArray  # noqa: E402

from pbss_engine.gripper.frames import from_gref, gripper_frames  # noqa: E402
from pbss_engine.gripper.registry import load_gripper  # noqa: E402
from pbss_engine.transforms import Pose  # noqa: E402
from pbss_ros.client import PbssClient  # noqa: E402
from pbss_ros.node import LATCHED_QOS, PbssNode  # noqa: E402
from pbss_ros.protocol import new_goal_id  # noqa: E402

DOMAIN = 120 + os.getpid() % 100  # away from other test runs on this machine
SMALL = {"max_candidates": 10, "samples": 40}


@pytest.fixture(scope="module")
def box(tmp_path_factory: pytest.TempPathFactory) -> Path:
    p = tmp_path_factory.mktemp("obj") / "box.stl"
    trimesh.creation.box((0.04, 0.03, 0.05)).export(p)
    return p


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory, cache_dir: Path) -> Iterator[PbssNode]:
    ctx = Context()
    rclpy.init(context=ctx, domain_id=DOMAIN)
    node = PbssNode(root=tmp_path_factory.mktemp("ros_root"), cache_dir=cache_dir, context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node.node)
    spin = threading.Thread(target=ex.spin, daemon=True)
    spin.start()
    yield node
    node.destroy()
    ex.shutdown()
    spin.join(timeout=10)
    rclpy.shutdown(context=ctx)


@pytest.fixture(scope="module")
def client(server: PbssNode) -> Iterator[PbssClient]:
    with PbssClient(domain_id=DOMAIN) as c:  # its own context: a second participant
        c.wait_for_node(timeout=30)
        yield c


@pytest.fixture(scope="module")
def generated(client: PbssClient, box: Path) -> dict[str, Any]:
    fb: list[dict[str, Any]] = []
    reply = client.generate_grasps(object_path=box, gripper="franka_hand", options=SMALL, timeout=300,
                                   feedback=fb.append)
    reply["_feedback"] = fb
    return reply


class Listener:
    """A third participant that records one latched topic, as RViz or Foxglove would."""

    def __init__(self, msg_type: Any, topic: str) -> None:
        self.ctx = Context()
        rclpy.init(context=self.ctx, domain_id=DOMAIN)
        self.node = rclpy.create_node("pbss_test_listener", context=self.ctx)
        self.got: list[Any] = []
        self.node.create_subscription(msg_type, topic, self.got.append, LATCHED_QOS)
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)

    def wait(self, timeout: float = 20.0) -> Any:
        end = time.monotonic() + timeout
        while not self.got and time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.1)
        settle = time.monotonic() + 1.0  # the rest of the kept history arrives right after the first
        while time.monotonic() < settle:
            self.executor.spin_once(timeout_sec=0.1)
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.ctx)
        assert self.got, "nothing arrived"
        return self.got[-1]


def test_node_is_named_pbss_and_describes_itself(client: PbssClient) -> None:
    end = time.monotonic() + 20
    while "pbss" not in client.node.get_node_names() and time.monotonic() < end:
        time.sleep(0.1)
    assert "pbss" in client.node.get_node_names()
    d = client.describe()
    assert d["version"] == 1 and "franka_hand" in d["grippers"]
    assert d["jobs"] == ["generate_grasps", "validate_grasps"]


def test_generate_grasps_for_a_small_object(generated: dict[str, Any]) -> None:
    r = generated
    assert r["status"] == "succeeded" and r["error"] == "" and not r["cached"]
    run = Path(r["run_dir"])
    assert (run / "run.json").is_file() and (run / "grasps.xml").is_file()
    z = np.load(run / "grasps.npz")
    assert r["grasps_total"] == len(z["score"]) == len(r["grasps"]) > 0
    assert r["counts"]["good"] + r["counts"]["discovered"] == r["grasps_total"]
    assert [g["score"] for g in r["grasps"]] == sorted((g["score"] for g in r["grasps"]), reverse=True)
    by_id = {str(i): k for k, i in enumerate(z["id"])}
    frame = gripper_frames(load_gripper("franka_hand")).get("acronym")
    for g in r["grasps"]:
        k = by_id[g["id"]]
        assert g["outcome"] in ("good", "discovered") and g["mode"] in ("outer", "inner")
        assert g["score"] == pytest.approx(float(z["score"][k])) and g["width"] == pytest.approx(float(z["width"][k]))
        gio = Pose.from_json(g["gripper_in_object"]).as_matrix()
        np.testing.assert_allclose(gio, z["gripper_in_object"][k], atol=1e-9)
        np.testing.assert_allclose(Pose.from_json(g["object_in_gripper"]).as_matrix() @ gio, np.eye(4), atol=1e-9)
        np.testing.assert_allclose(Pose.from_json(g["gripper_in_object_frames"]["acronym"]).as_matrix(),
                                   from_gref(gio[None], frame)[0], atol=1e-9)
    stages = [f["stage"] for f in r["_feedback"]]
    assert stages[0] == "preparing" and "simulating" in stages
    assert r["_feedback"][-1]["trials_done"] == r["trials"] == 10


def test_topics_show_the_last_run(generated: dict[str, Any]) -> None:
    """What RViz or Foxglove see: the valid grasps as poses (ROS's xyzw), the object mesh and every
    tried grasp coloured by outcome."""
    arr = Listener(PoseArray, "/pbss/grasps").wait()
    markers = Listener(MarkerArray, "/pbss/markers").wait()
    assert arr.header.frame_id == "pbss_object" and len(arr.poses) == len(generated["grasps"])
    g = generated["grasps"][0]["gripper_in_object"]
    p = arr.poses[0]
    assert [p.position.x, p.position.y, p.position.z] == pytest.approx(g["pos"])
    assert [p.orientation.w, p.orientation.x, p.orientation.y, p.orientation.z] == pytest.approx(g["quat"])
    ms = markers.markers
    assert ms[0].action == Marker.DELETEALL
    obj = [m for m in ms if m.ns == "object"]
    assert len(obj) == 1 and obj[0].type == Marker.TRIANGLE_LIST and len(obj[0].points) == 12 * 3  # a box
    grasps = [m for m in ms if m.ns.startswith("grasps/")]
    assert len(grasps) == generated["candidates"]
    for m in grasps:
        assert m.type == Marker.LINE_LIST and len(m.points) == 8
        colour = (round(m.color.r, 2), round(m.color.g, 2), round(m.color.b, 2))
        assert colour == {"grasps/good": (0.1, 0.8, 0.2), "grasps/discovered": (0.95, 0.85, 0.1)}.get(m.ns, (0.9, 0.15, 0.1))


def test_same_request_answers_from_its_run(client: PbssClient, generated: dict[str, Any], box: Path) -> None:
    again = client.generate_grasps(object_path=box, gripper="franka_hand", options=SMALL, timeout=60)
    assert again["status"] == "succeeded" and again["cached"]
    assert again["run_dir"] == generated["run_dir"] and again["grasps"] == generated["grasps"]
    other = client.generate_grasps(object_path=box, gripper="franka_hand", options={**SMALL, "seed": 1}, timeout=300)
    assert other["status"] == "succeeded" and not other["cached"] and other["run_dir"] != generated["run_dir"]


def test_mesh_bytes_with_units_and_the_papers_gripper_dimensions(client: PbssClient, tmp_path: Path) -> None:
    mm = tmp_path / "box_mm.stl"
    trimesh.creation.box((40.0, 30.0, 50.0)).export(mm)
    jaw = {"finger_height": 0.02, "finger_width": 0.01, "finger_depth": 0.05, "opening": 0.08, "force_n": 70.0}
    r = client.generate_grasps(mesh=mm.read_bytes(), mesh_format="stl", units="mm", gripper=jaw, options=SMALL,
                               grasp_mode="outer", max_grasps=3, timeout=300)
    assert r["status"] == "succeeded", r["error"]
    assert r["object"]["scale"] == 0.001 and r["gripper"]["name"].startswith("parallel_jaw_")
    assert r["gripper"]["max_opening_m"] == pytest.approx(0.08, abs=2e-4)
    assert len(r["grasps"]) == 3 <= r["grasps_total"] and {g["mode"] for g in r["grasps"]} == {"outer"}
    assert set(r["grasps"][0]["gripper_in_object_frames"]) == {"tcp", "flange"}


def test_validate_five_given_poses(client: PbssClient, generated: dict[str, Any], box: Path, tmp_path: Path,
                                   cache_dir: Path) -> None:
    """Three poses PBSS found good, one lowered 4 cm (the object below the fingertips) and one
    pushed sideways out of the hand: outcome and score per pose, in order, as `pbss validate` gives."""
    good = [g["gripper_in_object"] for g in generated["grasps"][:3]]
    lowered = Pose.from_json(good[0]).as_matrix()
    lowered[:3, 3] += lowered[:3, 2] * 0.04  # g_ref +Z is towards the palm: the hand backs off the object
    aside = Pose.from_json(good[1]).as_matrix()
    aside[:3, 3] += aside[:3, 0] * 0.045  # along X, beside the pads
    poses = [*good, Pose.from_matrix(lowered).to_json(), Pose.from_matrix(aside).to_json()]
    r = client.validate_grasps(poses, object_path=box, gripper="franka_hand", timeout=300)
    assert r["status"] == "succeeded", r["error"]
    res = r["results"]
    assert [x["index"] for x in res] == [0, 1, 2, 3, 4]
    assert [x["outcome"] for x in res[:3]] == ["good"] * 3
    assert res[3]["outcome"] == "fall" and res[4]["outcome"] in ("fall", "bad")
    assert all(0.0 <= x["score"] <= 1.0 for x in res)
    from pbss_engine.orchestration.validate import validate_poses

    mats = np.array([Pose.from_json(p).as_matrix() for p in poses])
    ref = validate_poses(mats, object_path=box, gripper="franka_hand", out=tmp_path / "cli", cache_dir=cache_dir)
    assert [(x["outcome"], x["score"]) for x in res] == [(c.outcome.value, c.score) for c in ref.results]


def test_cancel_a_long_request_then_resume(client: PbssClient, box: Path, server: PbssNode) -> None:
    """A run of many small batches: cancelled at its first progress, it stops within a batch, its
    finished trials are kept, the node answers while it runs, and the same request resumes."""
    opts = {"max_candidates": 120, "samples": 200, "workers": 1, "config": {"trial.batch_size": 2}}
    started = threading.Event()
    h = client.send("generate_grasps", {"object": {"path": str(box)}, "gripper": "franka_hand", "options": opts},
                    feedback=lambda f: started.set() if f["stage"] == "simulating" else None)
    assert started.wait(120)
    assert client.describe()["running"] == h.goal_id  # the executor is not blocked by the run
    queued = client.send("generate_grasps", {"object": {"path": str(box)}, "gripper": "robotiq_2f85",
                                             "options": SMALL})
    end = time.monotonic() + 20
    while queued.goal_id not in client.describe()["queued"] and time.monotonic() < end:
        time.sleep(0.05)
    assert queued.cancel().return_code == 0
    res = h.cancel()
    assert res.return_code == 0 and len(res.goals_canceling) == 1
    reply = h.result(60)
    q = queued.result(60)
    assert (q["status"], q["error"]) == ("canceled", "cancelled before it started")
    assert reply["status"] == "canceled" and "start the same run again to resume" in reply["error"]
    done = h.feedback[-1]["trials_done"]
    assert 0 < done < 120
    assert client.cancel("generate_grasps", h.goal_id).return_code == 3  # ERROR_GOAL_TERMINATED
    status = Listener(GoalStatusArray, "/pbss/generate_grasps/status").wait()
    mine = [s for s in status.status_list if bytes(s.goal_info.goal_id.uuid).hex() == h.goal_id]
    assert [s.status for s in mine] == [GoalStatus.STATUS_CANCELED]
    again = client.generate_grasps(object_path=box, gripper="franka_hand", options=opts, timeout=600)
    assert again["status"] == "succeeded" and again["trials"] == 120
    assert json.loads((Path(again["run_dir"]) / "run.json").read_text())["resumed_candidates"] >= done


@pytest.mark.parametrize(("kind", "request_", "says"), [
    ("generate_grasps", {"object": {"path": "/nonexistent/part.stl"}}, "does not exist on the node's machine"),
    ("generate_grasps", {"gripper": "frank_hand"}, "unknown gripper 'frank_hand': did you mean 'franka_hand'"),
    ("generate_grasps", {"options": {"max_candidate": 3}}, "unknown option 'max_candidate'"),
    ("generate_grasps", {"grasp_mode": "sideways"}, "grasp_mode"),
    ("generate_grasps", {"units": "furlong"}, "units must be one of m, cm, mm, in"),
    ("validate_grasps", {"poses": [{"pos": [0, 0, math.nan], "quat": [1, 0, 0, 0]}]}, "poses[0].pos must be a finite number"),
    ("validate_grasps", {"transforms": [np.diag([1.0, 1.0, 1.0, 1.0]).tolist(), np.full((4, 4), np.inf).tolist()]},
     "pose 1 is not finite"),
    ("validate_grasps", {}, "needs 'poses'"),
])
def test_bad_requests_are_answered_in_one_line(client: PbssClient, box: Path, kind: str, request_: dict[str, Any],
                                               says: str) -> None:
    goal_id = new_goal_id()
    req: dict[str, Any] = {"version": 1, "goal_id": goal_id, "object": {"path": str(box)}, "gripper": "franka_hand",
                           **request_}
    r = client.send_raw(kind, json.dumps(req, allow_nan=True), goal_id=goal_id).result(30)
    assert r["status"] in ("rejected", "aborted") and says in r["error"] and "\n" not in r["error"]
    assert client.describe()["node"] == "pbss"  # still serving


def test_what_the_engine_refuses_is_aborted_in_one_line(client: PbssClient, tmp_path: Path) -> None:
    wide = tmp_path / "plank.stl"
    trimesh.creation.box((0.30, 0.20, 0.15)).export(wide)  # wider than the 80 mm opening every way
    r = client.generate_grasps(object_path=wide, gripper="franka_hand", options=SMALL, timeout=120)
    assert r["status"] == "aborted" and "opening" in r["error"] and "\n" not in r["error"]
    assert client.describe()["running"] is None


def test_unreadable_request_and_node_still_validates(client: PbssClient, box: Path, generated: dict[str, Any]) -> None:
    r = client.send_raw("validate_grasps", "this is not json").result(30)
    assert r["status"] == "rejected" and "not JSON" in r["error"] and r["goal_id"] == ""
    ok = client.validate_grasps([generated["grasps"][0]["gripper_in_object"]], object_path=box, timeout=300)
    assert ok["status"] == "succeeded" and ok["results"][0]["outcome"] == "good"


def test_node_listens_on_the_loopback_only(server: PbssNode, client: PbssClient) -> None:
    psutil = pytest.importorskip("psutil")
    addrs = {c.laddr.ip for c in psutil.Process().net_connections(kind="udp")}
    assert addrs and addrs <= {"127.0.0.1", "239.255.0.1"}, addrs  # the multicast group is joined on lo only


def test_pbss_ros_command_serves_from_its_own_process(box: Path, tmp_path: Path, cache_dir: Path) -> None:
    """`pbss ros` as a user starts it: another process, found over the middleware, loopback-only
    sockets, and a clean stop on SIGTERM (exit 143, the CLI's convention)."""
    import signal
    import subprocess
    import sys

    psutil = pytest.importorskip("psutil")
    domain = DOMAIN + 1  # apart from the in-process node
    # the plugin as the pbss.plugins entry point loads it (added here too where this checkout is not
    # the installed one)
    shim = ("import sys; from pbss_engine import cli; from pbss_ros import commands; found = cli._plugins; "
            "cli._plugins = lambda: [m for m in found() if m is not commands] + [commands]; "
            "sys.exit(cli.main(sys.argv[1:]))")
    root = Path(__file__).resolve().parents[1]
    env = {**os.environ, "PYTHONPATH": str(root), "PBSS_CACHE": str(cache_dir)}
    env.pop("FASTDDS_DEFAULT_PROFILES_FILE", None)  # the command sets it itself
    proc = subprocess.Popen([sys.executable, "-c", shim, "ros", "--root", str(tmp_path / "root"), "--domain-id",
                             str(domain), "--cache", str(cache_dir)], cwd=tmp_path, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        with PbssClient(domain_id=domain) as c:
            c.wait_for_node(timeout=60)
            assert c.describe()["node"] == "pbss"
            r = c.generate_grasps(object_path=box, gripper="franka_hand", options=SMALL, timeout=300)
            assert r["status"] == "succeeded" and r["run_dir"].startswith(str(tmp_path / "root"))
            udp = {s.laddr.ip for s in psutil.Process(proc.pid).net_connections(kind="udp")}
            tcp = [s for s in psutil.Process(proc.pid).net_connections(kind="tcp") if s.status == "LISTEN"]
            assert udp and udp <= {"127.0.0.1", "239.255.0.1"} and not tcp, (udp, tcp)
    finally:
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=30)
    assert proc.returncode == 143, err
    assert "pbss node up (payload pbss.ros/1)" in err and "Traceback" not in err
