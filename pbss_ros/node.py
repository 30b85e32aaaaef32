"""The ROS 2 node ``pbss``: generate and validate grasps for a robot stack (payload ``pbss.ros/1``).

Interfaces (standard types only; docs/ros.md says why and lists every field):

- ``/pbss/<job>/goal`` (std_msgs/String, JSON request) for ``<job>`` = ``generate_grasps`` or
  ``validate_grasps``; ``/pbss/<job>/feedback`` (String, JSON progress); ``/pbss/<job>/result``
  (String, JSON reply; transient local, so a late subscriber still gets it);
  ``/pbss/<job>/status`` (action_msgs/GoalStatusArray); ``/pbss/<job>/cancel``
  (action_msgs/srv/CancelGoal) — the layout of a ROS 2 action, with a JSON payload.
- ``/pbss/describe`` (std_srvs/srv/Trigger): the payload version, grippers, queue.
- ``/pbss/grasps`` (geometry_msgs/PoseArray, g_ref in the object frame), ``/pbss/markers``
  (visualization_msgs/MarkerArray: the object mesh and every tried grasp, green good, yellow
  discovered, red failed), ``/pbss/progress`` and ``/pbss/counts`` (String, JSON).

Jobs run one at a time on a worker thread; the executor only queues and answers, so the node keeps
serving (describe, cancel, bad requests) while a long run goes on.
"""

from __future__ import annotations

import functools
import json
import logging
import queue
import threading
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import rclpy
from action_msgs.msg import GoalInfo, GoalStatus, GoalStatusArray
from action_msgs.srv import CancelGoal
from geometry_msgs.msg import Point, Pose, PoseArray
from rclpy.context import Context
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import ColorRGBA, String
from std_srvs.srv import Trigger
from visualization_msgs.msg import Marker, MarkerArray

from pbss_engine.errors import Cancelled, PbssError
from pbss_ros.jobs import FeedbackReporter, JobRunner, Reply
from pbss_ros.protocol import JOB_KINDS, VERSION, Job, RequestError, dumps, parse_request

log = logging.getLogger("pbss.ros")

OBJECT_FRAME = "pbss_object"  # frame_id of every pose and marker: the object mesh's frame [m]
REQUEST_QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
LATCHED_QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
COLOURS = {"good": (0.1, 0.8, 0.2), "discovered": (0.95, 0.85, 0.1)}  # everything else: red
RED = (0.9, 0.15, 0.1)
MAX_MESH_TRIANGLES = 200_000
MAX_GOALS_KEPT = 1000  # finished goals the status topic and cancel still know
_TERMINAL = (GoalStatus.STATUS_SUCCEEDED, GoalStatus.STATUS_CANCELED, GoalStatus.STATUS_ABORTED)


def ros_pose(pos: Any, quat_wxyz: Any) -> Pose:
    """A geometry_msgs/Pose from PBSS's position [m] and quaternion wxyz (ROS is xyzw)."""
    p = Pose()
    p.position.x, p.position.y, p.position.z = (float(v) for v in pos)
    w, x, y, z = (float(v) for v in quat_wxyz)
    p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w = x, y, z, w
    return p


def uuid_bytes(goal_id: str) -> list[int]:
    return list(uuid.UUID(hex=goal_id).bytes)


@dataclass
class _Goal:
    kind: str
    job: Job
    status: int = GoalStatus.STATUS_ACCEPTED
    cancel: threading.Event = field(default_factory=threading.Event)
    stamp: float = field(default_factory=time.time)


class PbssNode:
    """The node and its worker. ``root``: where run folders go; ``cache_dir``: the CoACD cache."""

    def __init__(self, *, root: Path, cache_dir: Path | None = None, context: Context | None = None,
                 name: str = "pbss", max_markers: int = 1000) -> None:
        self.node: Node = rclpy.create_node(name, context=context)
        self.runner = JobRunner(root, cache_dir=cache_dir)
        self.inbox = Path(root) / "objects"
        self.max_markers = max_markers
        self._lock = threading.Lock()
        self._goals: dict[str, _Goal] = {}
        self._queue: queue.Queue[str | None] = queue.Queue()
        self._current: str | None = None
        n = self.node
        self._feedback = {k: n.create_publisher(String, f"/pbss/{k}/feedback", REQUEST_QOS) for k in JOB_KINDS}
        self._result = {k: n.create_publisher(String, f"/pbss/{k}/result", LATCHED_QOS) for k in JOB_KINDS}
        self._status = {k: n.create_publisher(GoalStatusArray, f"/pbss/{k}/status", LATCHED_QOS) for k in JOB_KINDS}
        for k in JOB_KINDS:
            n.create_subscription(String, f"/pbss/{k}/goal", lambda msg, k=k: self._on_goal(k, msg.data), REQUEST_QOS)
            n.create_service(CancelGoal, f"/pbss/{k}/cancel", functools.partial(self._on_cancel, k))
        n.create_service(Trigger, "/pbss/describe", self._on_describe)
        self._grasps = n.create_publisher(PoseArray, "/pbss/grasps", LATCHED_QOS)
        self._markers = n.create_publisher(MarkerArray, "/pbss/markers", LATCHED_QOS)
        self._progress = n.create_publisher(String, "/pbss/progress", REQUEST_QOS)
        self._counts = n.create_publisher(String, "/pbss/counts", LATCHED_QOS)
        self._worker = threading.Thread(target=self._work, name="pbss-worker", daemon=True)
        self._worker.start()

    # -- executor side: only checks, queues and answers ------------------------------------------

    def _on_goal(self, kind: str, text: str) -> None:
        try:
            job = parse_request(kind, text, inbox=self.inbox)  # type: ignore[arg-type]
        except Exception as e:  # a request never takes the node down
            goal_id = _goal_id_of(text)
            why = str(e) if isinstance(e, PbssError) else (
                f"internal error checking the request: {type(e).__name__}: {' '.join(str(e).split())[:300]} "
                "(please report it)")
            self._publish_result(kind, {"goal_id": goal_id, "status": "rejected", "error": why})
            log.warning("rejected a %s request: %s", kind, why)
            return
        with self._lock:
            if job.goal_id in self._goals and self._goals[job.goal_id].status in (
                    GoalStatus.STATUS_ACCEPTED, GoalStatus.STATUS_EXECUTING):
                return  # the same goal sent twice: it is already queued or running
            self._goals[job.goal_id] = _Goal(kind, job)
            done = [i for i, g in self._goals.items() if g.status in _TERMINAL]
            for i in done[: max(0, len(self._goals) - MAX_GOALS_KEPT)]:  # the oldest finished ones
                del self._goals[i]
        self._queue.put(job.goal_id)
        self._publish_status(kind)

    def _on_cancel(self, kind: str, req: CancelGoal.Request, res: CancelGoal.Response) -> CancelGoal.Response:
        gid = bytes(req.goal_info.goal_id.uuid)
        stamp = req.goal_info.stamp.sec + req.goal_info.stamp.nanosec * 1e-9
        everything = not any(gid) and stamp == 0
        with self._lock:
            hits = [(i, g) for i, g in self._goals.items() if g.kind == kind and (
                everything or uuid.UUID(hex=i).bytes == gid or (stamp and g.stamp <= stamp))]
            if not hits and any(gid):
                res.return_code = CancelGoal.Response.ERROR_UNKNOWN_GOAL_ID
                return res
            live = [(i, g) for i, g in hits if g.status in (GoalStatus.STATUS_ACCEPTED, GoalStatus.STATUS_EXECUTING)]
            if not live:
                res.return_code = CancelGoal.Response.ERROR_GOAL_TERMINATED if hits else CancelGoal.Response.ERROR_REJECTED
                return res
            for i, g in live:
                g.status = GoalStatus.STATUS_CANCELING
                g.cancel.set()
                info = GoalInfo()
                info.goal_id.uuid = uuid_bytes(i)
                info.stamp.sec = int(g.stamp)
                res.goals_canceling.append(info)
        res.return_code = CancelGoal.Response.ERROR_NONE
        self._publish_status(kind)
        return res

    def _on_describe(self, req: Trigger.Request, res: Trigger.Response) -> Trigger.Response:
        from pbss_engine import __version__
        from pbss_engine.gripper.registry import gripper_names

        with self._lock:
            queued = [i for i, g in self._goals.items() if g.status == GoalStatus.STATUS_ACCEPTED]
            current = self._current
        res.success = True
        res.message = dumps({"node": "pbss", "pbss": __version__, "jobs": list(JOB_KINDS), "grippers": gripper_names(),
                             "gripper_forms": ["registry name", "absolute MJCF path", "menagerie:<robot>",
                                               "{finger_height, finger_width, finger_depth, opening, force_n}"],
                             "grasp_modes": ["outer", "inner", "both"], "running": current, "queued": queued,
                             "object_frame": OBJECT_FRAME})
        return res

    # -- worker side -------------------------------------------------------------------------------

    def _work(self) -> None:
        while True:
            goal_id = self._queue.get()
            if goal_id is None:
                return
            with self._lock:
                g = self._goals[goal_id]
                if g.cancel.is_set():
                    g.status = GoalStatus.STATUS_CANCELED
                else:
                    g.status = GoalStatus.STATUS_EXECUTING
                    self._current = goal_id
            if g.status == GoalStatus.STATUS_CANCELED:
                self._publish_status(g.kind)
                self._publish_result(g.kind, {"goal_id": goal_id, "status": "canceled",
                                              "error": "cancelled before it started"})
                continue
            self._publish_status(g.kind)
            self._run(goal_id, g)

    def _run(self, goal_id: str, g: _Goal) -> None:
        t0 = time.perf_counter()

        def feedback(stage: str, done: int = 0, total: int = 0, counts: dict[str, int] | None = None,
                     what: str = "") -> None:
            msg = String()
            msg.data = dumps({"goal_id": goal_id, "job": g.kind, "stage": stage, "task": what, "trials_done": done,
                              "trials_total": total, "counts": counts or {}, "elapsed_s": time.perf_counter() - t0})
            self._feedback[g.kind].publish(msg)
            self._progress.publish(msg)

        feedback("preparing")
        status = GoalStatus.STATUS_SUCCEEDED
        out: dict[str, Any] = {"goal_id": goal_id, "status": "succeeded", "error": ""}
        reply: Reply | None = None
        try:
            reply = self.runner.run(g.job, reporter=FeedbackReporter(feedback), cancel=g.cancel)
            out.update(reply.payload)
        except Cancelled as e:
            status, out = GoalStatus.STATUS_CANCELED, {"goal_id": goal_id, "status": "canceled", "error": str(e)}
        except PbssError as e:
            status, out = GoalStatus.STATUS_ABORTED, {"goal_id": goal_id, "status": "aborted", "error": str(e)}
        except Exception as e:  # a bug: the node answers and goes on serving
            log.exception("internal error in %s", g.kind)
            text = " ".join(str(e).split())[:300]
            status, out = GoalStatus.STATUS_ABORTED, {"goal_id": goal_id, "status": "aborted",
                                                      "error": f"internal error: {type(e).__name__}: {text} (please report it)"}
        out["elapsed_s"] = time.perf_counter() - t0
        with self._lock:
            g.status = status
            self._current = None
        if reply is not None:
            try:
                self._publish_topics(reply)
            except Exception:  # the reply matters more than the pictures
                log.exception("could not publish the markers of %s", reply.run_dir)
        self._publish_status(g.kind)
        self._publish_result(g.kind, out)

    # -- publishing ---------------------------------------------------------------------------------

    def _publish_result(self, kind: str, payload: dict[str, Any]) -> None:
        msg = String()
        msg.data = dumps(payload)
        self._result[kind].publish(msg)

    def _publish_status(self, kind: str) -> None:
        arr = GoalStatusArray()
        with self._lock:
            for i, g in self._goals.items():
                if g.kind != kind:
                    continue
                s = GoalStatus()
                s.goal_info.goal_id.uuid = uuid_bytes(i)
                s.goal_info.stamp.sec = int(g.stamp)
                s.goal_info.stamp.nanosec = int((g.stamp % 1) * 1e9)
                s.status = g.status
                arr.status_list.append(s)
        self._status[kind].publish(arr)

    def _publish_topics(self, reply: Reply) -> None:
        """The run's valid grasps as a PoseArray, every tried grasp and the object as markers."""
        p = reply.payload
        self._counts.publish(String(data=dumps({"run_dir": p["run_dir"], "counts": p["counts"],
                                                "candidates": p["candidates"], "trials": p["trials"]})))
        from pbss_engine.io.results import read_results

        results = [r.row for r in read_results(reply.run_dir / "results.json").candidates]
        stamp = self.node.get_clock().now().to_msg()
        if "grasps" in p:
            arr = PoseArray()
            arr.header.frame_id, arr.header.stamp = OBJECT_FRAME, stamp
            arr.poses = [ros_pose(g["gripper_in_object"]["pos"], g["gripper_in_object"]["quat"]) for g in p["grasps"]]
            self._grasps.publish(arr)
        self._markers.publish(self._marker_array(reply, results, stamp))

    def _marker_array(self, reply: Reply, results: list[dict[str, Any]], stamp: Any) -> MarkerArray:
        from pbss_engine.mesh.load import load_mesh
        from pbss_engine.transforms import Pose as PbssPose

        out = MarkerArray()
        clear = Marker()
        clear.action = Marker.DELETEALL
        out.markers.append(clear)
        mesh = load_mesh(reply.object_path, scale=reply.scale, bodies="merge").mesh
        obj = Marker()
        obj.header.frame_id, obj.header.stamp = OBJECT_FRAME, stamp
        obj.ns, obj.id, obj.type, obj.action = "object", 0, Marker.TRIANGLE_LIST, Marker.ADD
        obj.pose.orientation.w = 1.0
        obj.scale.x = obj.scale.y = obj.scale.z = 1.0
        obj.color = ColorRGBA(r=0.6, g=0.6, b=0.65, a=0.8)
        tri = np.asarray(mesh.triangles, np.float64)[:MAX_MESH_TRIANGLES].reshape(-1, 3)
        obj.points = [Point(x=float(a), y=float(b), z=float(c)) for a, b, c in tri]
        out.markers.append(obj)
        hand = reply.gripper.geometry
        shape = _hand_lines(hand.max_opening, hand.tip_z_open, hand.palm_z)
        step = max(1, int(np.ceil(len(results) / self.max_markers)))
        for k, c in enumerate(results[::step]):
            m = Marker()
            m.header.frame_id, m.header.stamp = OBJECT_FRAME, stamp
            m.ns, m.id, m.type, m.action = f"grasps/{c['outcome']}", k, Marker.LINE_LIST, Marker.ADD
            oig = PbssPose.from_json(c["final_pose"] if c["outcome"] == "discovered" else c["object_in_gripper"])
            gio = oig.inverse()
            m.pose = ros_pose(gio.pos, gio.quat)
            m.scale.x = 0.001
            r, gg, b = COLOURS.get(c["outcome"], RED)
            m.color = ColorRGBA(r=r, g=gg, b=b, a=1.0)
            m.points = shape
            out.markers.append(m)
        return out

    # -- life ------------------------------------------------------------------------------------------

    def destroy(self) -> None:
        with self._lock:
            for g in self._goals.values():
                g.cancel.set()
        self._queue.put(None)
        self._worker.join(timeout=30)
        self.node.destroy_node()


def _hand_lines(opening: float, tip_z: float, palm_z: float) -> list[Point]:
    """A parallel jaw drawn in g_ref as line segments: two fingers, the palm, the approach stem."""
    y = opening / 2.0
    stem = palm_z + 0.5 * (palm_z - tip_z)
    segs = [((0, y, tip_z), (0, y, palm_z)), ((0, -y, tip_z), (0, -y, palm_z)),
            ((0, -y, palm_z), (0, y, palm_z)), ((0, 0, palm_z), (0, 0, stem))]
    return [Point(x=float(a), y=float(b), z=float(c)) for seg in segs for (a, b, c) in seg]


def _goal_id_of(text: str) -> str:
    try:
        v = json.loads(text).get("goal_id", "")
        return str(v) if v else ""
    except (ValueError, AttributeError):
        return ""


def serve(*, root: Path, cache_dir: Path | None = None, domain_id: int | None = None) -> None:
    """Run the node until Ctrl-C / SIGTERM (``pbss ros``; the CLI then exits 130 / 143). A run in
    progress stops after its current batch, keeping the finished ones."""
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain_id)
    node = PbssNode(root=root, cache_dir=cache_dir, context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node.node)
    log.warning("pbss node up (payload pbss.ros/%d); run folders under %s", VERSION, Path(root).absolute())
    try:
        while ctx.ok():  # short waits, so Python's SIGINT/SIGTERM handlers run (they stop the node)
            ex.spin_once(timeout_sec=0.25)
    except ExternalShutdownException:
        pass
    finally:
        node.destroy()
        ex.shutdown()
        if ctx.ok():
            rclpy.shutdown(context=ctx)


__all__ = ["OBJECT_FRAME", "PbssNode", "RequestError", "ros_pose", "serve"]
