"""Real-time interactive mode: trials stepped at wall-clock pace, shown live in the browser.

Why meshcat and not a live rerun viewer: the interactive mode shows *one* state at a time and must
react to buttons within a frame. Meshcat's three.js viewer takes a pose update as one small binary
message and keeps no history, so a session can run for hours at constant memory; a live rerun
viewer keeps every logged frame (it is built for scrubbing through recordings, which ``pbss view``
covers). Neither has custom buttons, so this module serves its own page on 127.0.0.1 that embeds
meshcat's viewer (served from the meshcat package, offline) beside the controls: pause, resume,
step N physics steps, skip to the next candidate, jump to a candidate id, speed.

The meshcat Python package's own server listens on every interface, so it is not used: one tornado
server here (``127.0.0.1`` only, a free port by default) serves the page, meshcat's static files,
the viewer's websocket (``/ws``, meshcat's msgpack commands) and a small JSON API
(``GET /api/state``, ``POST /api/control``).

Trials run through the simulator interface as every run's do (:meth:`pbss_engine.trials.runner.TrialRunner.run_watched`:
the same chunks, physics backend and trajectories, bit for bit); the states of each chunk's steps are
then played back at the asked pace, one gate per step (so pause, step N, skip and jump act between
two physics steps), the view rebuilt from the state (``mj_forward``: poses, contacts, forces). Each
finished trial is scored with :func:`pbss_engine.metric.score_poses` and the object turns its
outcome's colour. A candidate whose every gravity direction ran to its end (not skipped,
not cut short by a jump) is handed to ``on_candidate`` with its trajectories: ``pbss run --mode
interactive`` saves them as a normal run folder.

A session can wait for its first viewer: it holds before the first step until the page's viewer
connects (its websocket opens), a control resumes or steps it, or ``wait_timeout`` seconds pass.
A Skip pressed while nothing runs (the session is done, waiting for a jump) is ignored, so it
cannot cut short the trial a later Jump starts.
"""

from __future__ import annotations

import asyncio
import json
import math
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import mujoco
import numpy as np

from pbss_engine.errors import InputError, MissingDependencyError
from pbss_engine.metric import MetricConfig, score_poses
from pbss_engine.sampling import Candidate
from pbss_engine.sim.interface import CONTROL_SPEC, STATE_SPEC, PhysicsBackend
from pbss_engine.transforms import Pose
from pbss_engine.trials.runner import Trajectory, TrialConfig, TrialRunner
from pbss_engine.trials.scene import Scene
from pbss_viz.geometry import VISUAL_GROUPS, scene_meshes, viewed_bodies
from pbss_viz.palette import NEUTRAL, outcome_hex, outcome_rgb

HOST = "127.0.0.1"
STATIC = Path(__file__).with_name("static")
SCALE = 5.0  # the scene is drawn 5× larger: meshcat's camera and grid are sized for metres-large robots
FPS = 30.0  # pose updates per second of wall-clock time
Action = Literal["pause", "resume", "step", "skip", "jump", "speed", "quit"]
ACTIONS: tuple[str, ...] = ("pause", "resume", "step", "skip", "jump", "speed", "quit")


# -- controls ---------------------------------------------------------------------------------


@dataclass
class Controller:
    """What the buttons ask for, shared between the web thread and the simulation loop."""

    candidate_ids: list[str]
    paused: bool = False
    speed: float = 1.0
    _steps: int = 0
    _skip: bool = False
    _jump: int | None = None
    _quit: bool = False
    _cond: threading.Condition = field(default_factory=threading.Condition, repr=False)
    status: dict[str, Any] = field(default_factory=dict)
    history: list[dict[str, Any]] = field(default_factory=list)
    version: int = 0  # bumped whenever the user resumes or steps, so pacing restarts
    done: bool = False  # no trial runs: the session finished (and may wait for a jump)
    waiting: bool = False  # holding before the first step until a viewer connects
    wait_deadline: float = math.inf  # time.monotonic() at which a wait for a viewer ends anyway
    viewers: int = 0  # viewers that connected so far

    def control(self, action: str, *, steps: int = 1, candidate_id: str | None = None,
                speed: float | None = None) -> str | None:
        """Apply one button press; unknown actions and ids raise InputError. Returns why the
        press was ignored (a skip while nothing runs), else None."""
        if action not in ACTIONS:
            raise InputError(f"unknown action '{action}': choose one of {', '.join(ACTIONS)}")
        with self._cond:
            if action in ("resume", "step"):
                self.waiting = False  # someone is driving: no need to wait for a viewer
            if action == "pause":
                self.paused = True
            elif action == "resume":
                self.paused = False
                self.version += 1
            elif action == "step":
                self.paused = True
                self._steps += max(1, int(steps))
                self.version += 1
            elif action == "skip":
                if self.done:
                    return "nothing to skip: the session is done (jump to a candidate to run it again)"
                self._skip = True
            elif action == "jump":
                if candidate_id not in self.candidate_ids:
                    some = ", ".join(self.candidate_ids[:5])
                    raise InputError(f"no candidate '{candidate_id}' in this session: ids look like {some}")
                self._jump = self.candidate_ids.index(candidate_id)
            elif action == "speed":
                if speed is None or not 0.01 <= speed <= 100:
                    raise InputError(f"speed must lie in [0.01, 100], got {speed}")
                self.speed = float(speed)
                self.version += 1
            elif action == "quit":
                self._quit = True
            self._cond.notify_all()
        return None

    def viewer_connected(self) -> None:
        """A viewer (the page's websocket) connected: a wait for one ends."""
        with self._cond:
            self.viewers += 1
            self.waiting = False
            self._cond.notify_all()

    def set_done(self, done: bool) -> None:
        """The session ran its last trial (True) or starts one again after a jump (False)."""
        with self._cond:
            self.done = done
            self._skip = False  # a skip belongs to the trial it was pressed in

    def gate(self) -> Literal["go", "abort"]:
        """Called before each physics step is shown: blocks while paused (until step/resume/skip/jump)
        and while waiting for a viewer (until one connects, a control drives, or the wait ends)."""
        with self._cond:
            while True:
                if self._quit or self._skip or self._jump is not None:
                    return "abort"
                if self.waiting:
                    if time.monotonic() < self.wait_deadline:
                        self._cond.wait(min(0.25, max(0.0, self.wait_deadline - time.monotonic())))
                        continue
                    self.waiting = False
                if not self.paused:
                    return "go"
                if self._steps > 0:
                    self._steps -= 1
                    return "go"
                self._cond.wait(0.25)

    def take_abort(self) -> tuple[bool, int | None, bool]:
        """(skip asked, jump target, quit asked), clearing skip and jump."""
        with self._cond:
            skip, jump = self._skip, self._jump
            self._skip, self._jump = False, None
            return skip, jump, self._quit

    def wait_after_done(self, timeout: float) -> int | None:
        """After the last trial: wait for a jump (returns its index) or quit/timeout (None)."""
        deadline = time.monotonic() + timeout
        with self._cond:
            self.done = True
            self._skip = False
            while not self._quit and self._jump is None and time.monotonic() < deadline:
                self._cond.wait(0.25)
            jump, self._jump = self._jump, None
            if jump is not None and not self._quit:
                self.done = False
                self._skip = False
            return None if self._quit else jump

    @property
    def quit_requested(self) -> bool:
        return self._quit

    def snapshot(self) -> dict[str, Any]:
        with self._cond:
            return {**self.status, "paused": self.paused, "speed": self.speed, "history": self.history[-50:],
                    "candidates": self.candidate_ids, "waiting_for_viewer": self.waiting, "viewers": self.viewers}

    def update(self, **kw: Any) -> None:
        with self._cond:
            self.status.update(kw)


# -- meshcat over our own websocket -----------------------------------------------------------


def _meshcat() -> tuple[Any, Any, Any, Any]:
    try:
        import meshcat.geometry as mg
        import umsgpack
        from meshcat import commands
        from meshcat.path import Path as McPath
    except ImportError as e:  # pragma: no cover
        raise MissingDependencyError("meshcat", "the interactive mode") from e
    return mg, commands, McPath, umsgpack


def _mcpath(path: str) -> Any:
    return _meshcat()[2](tuple(p for p in path.split("/") if p))


class Hub:
    """The web server (a tornado loop in a daemon thread) and the scene state late viewers receive."""

    def __init__(self, controller: Controller, *, port: int = 0, host: str = HOST) -> None:
        if host != HOST:
            raise InputError(f"the interactive server binds to {HOST} only, got {host}")
        self.controller = controller
        self.host = host
        self._want_port = port
        self.port = 0
        self._sockets: set[Any] = set()
        self._state: dict[str, bytes] = {}  # "<type> <path>" → packed command, in insertion order
        self._lock = threading.Lock()
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._loop: Any = None
        self._server: Any = None
        self._thread = threading.Thread(target=self._serve, name="pbss-interactive-web", daemon=True)

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}/"

    def start(self) -> Hub:
        self._thread.start()
        self._ready.wait(10)
        if self._error is not None:
            raise InputError(f"cannot serve on {self.host}:{self._want_port}: {self._error}")
        return self

    def _serve(self) -> None:
        try:
            import tornado.httpserver
            import tornado.netutil
            import tornado.web
            import tornado.websocket
            from meshcat.servers.zmqserver import VIEWER_ROOT
        except ImportError as e:  # pragma: no cover
            self._error = e
            self._ready.set()
            return
        asyncio.set_event_loop(asyncio.new_event_loop())
        hub = self

        class Socket(tornado.websocket.WebSocketHandler):
            def open(self, *args: str, **kwargs: str) -> None:
                hub._sockets.add(self)
                hub.controller.viewer_connected()
                with hub._lock:
                    msgs = list(hub._state.values())
                for m in msgs:
                    self.write_message(m, binary=True)

            def on_message(self, message: str | bytes) -> None:  # meshcat's image captures: unused
                return

            def on_close(self) -> None:
                hub._sockets.discard(self)

        class Page(tornado.web.RequestHandler):
            def get(self) -> None:
                self.set_header("Content-Type", "text/html; charset=utf-8")
                self.set_header("Cache-Control", "no-store")
                self.write((STATIC / "interactive.html").read_bytes())

        class State(tornado.web.RequestHandler):
            def get(self) -> None:
                self.set_header("Content-Type", "application/json")
                self.write(json.dumps(hub.controller.snapshot()))

        class Control(tornado.web.RequestHandler):
            def post(self) -> None:
                try:
                    body = json.loads(self.request.body or b"{}")
                    ignored = hub.controller.control(str(body.get("action", "")), steps=int(body.get("steps", 1)),
                                                     candidate_id=body.get("id"),
                                                     speed=float(body["speed"]) if "speed" in body else None)
                except (InputError, ValueError, TypeError) as e:
                    self.set_status(400)
                    self.write(json.dumps({"error": str(e)}))
                    return
                self.write(json.dumps({"ok": True, **({"ignored": ignored} if ignored else {})}))

        app = tornado.web.Application([
            (r"/", Page),
            (r"/ws", Socket),
            (r"/api/state", State),
            (r"/api/control", Control),
            (r"/meshcat/(.*)", tornado.web.StaticFileHandler, {"path": VIEWER_ROOT}),
        ])
        try:
            socks = tornado.netutil.bind_sockets(self._want_port, address=self.host)
        except OSError as e:
            self._error = e
            self._ready.set()
            return
        self.port = int(socks[0].getsockname()[1])
        self._server = tornado.httpserver.HTTPServer(app)
        self._server.add_sockets(socks)
        import tornado.ioloop

        self._loop = tornado.ioloop.IOLoop.current()
        self._ready.set()
        self._loop.start()

    def close(self) -> None:
        if self._loop is not None:
            def stop() -> None:
                if self._server is not None:
                    self._server.stop()
                for s in list(self._sockets):
                    s.close()
                self._loop.stop()

            self._loop.add_callback(stop)
            self._thread.join(5)

    def send(self, cmd: dict[str, Any], *, keep: bool = True) -> None:
        """Pack a meshcat command, remember it for late viewers, send it to every open viewer."""
        umsgpack = _meshcat()[3]
        data = umsgpack.packb(cmd)
        if keep:
            with self._lock:
                key = f"{cmd['type']} {cmd['path']} {cmd.get('property', '')}"
                self._state.pop(key, None)
                self._state[key] = data
        if self._loop is not None:
            self._loop.add_callback(self._broadcast, data)

    def _broadcast(self, data: bytes) -> None:
        for s in list(self._sockets):
            try:
                s.write_message(data, binary=True)
            except Exception:  # a viewer closed its tab mid-write; it leaves the pool on close
                self._sockets.discard(s)


class MeshcatScene:
    """The scene's meshes in meshcat, body poses from MjData, the object's outcome colour."""

    def __init__(self, hub: Hub, scene: Scene, home: np.ndarray) -> None:
        mg, commands, _, _ = _meshcat()
        self.hub = hub
        self.model = scene.model
        self.bodies = viewed_bodies(scene.model)
        self._mg, self._cmd = mg, commands
        root = np.eye(4)
        root[:3, :3] *= SCALE
        root[:3, 3] = -SCALE * np.asarray(home, float)
        self._set(commands.SetTransform(root, _mcpath("/pbss")))
        for prop, value in (("/Grid", False), ("/Axes", False)):
            self._set(commands.SetProperty("visible", value, _mcpath(prop)))
        self._set(commands.SetProperty("position", [1.3, 0.55, 1.5], _mcpath("/Cameras/default/rotated/<object>")))
        for g in scene_meshes(scene.model, groups=VISUAL_GROUPS):
            path = self.object_path if g.body == "object" else f"/pbss/world/{g.body}/{g.name}"
            r, gg, b, a = g.rgba
            colour = (round(r * 255) << 16) | (round(gg * 255) << 8) | round(b * 255)
            mat = mg.MeshLambertMaterial(color=colour, opacity=a)
            self._set(commands.SetObject(mg.TriangularMeshGeometry(g.vertices, g.faces), mat, _mcpath(path)))
        self.colour(None)

    object_path = "/pbss/world/object/visual"

    def _set(self, command: Any, *, keep: bool = True) -> None:
        self.hub.send(command.lower(), keep=keep)

    def pose(self, data: mujoco.MjData) -> None:
        for b in self.bodies:
            m = Pose.from_arrays(data.xpos[b], data.xquat[b]).as_matrix()
            self._set(self._cmd.SetTransform(m, _mcpath(f"/pbss/world/{self.model.body(b).name}")))

    def colour(self, rgb: tuple[int, int, int] | None) -> None:
        r, g, b = rgb or NEUTRAL
        self._set(self._cmd.SetProperty("color", [r / 255, g / 255, b / 255, 1.0], _mcpath(self.object_path)))


# -- the session ------------------------------------------------------------------------------


@dataclass
class InteractiveSession:
    """Steps trials one by one at wall-clock pace, shows them and obeys the controller."""

    scene: Scene
    trial_cfg: TrialConfig
    metric: MetricConfig
    candidates: Sequence[Candidate]
    controller: Controller
    view: MeshcatScene | None = None
    on_trial: Callable[[dict[str, Any]], None] | None = None
    on_candidate: Callable[[Candidate, list[Trajectory]], None] | None = None
    backend: PhysicsBackend | str = PhysicsBackend.MUJOCO  # the physics engine, as a run's physics_backend

    def run(self, *, linger: float = 0.0) -> list[dict[str, Any]]:
        """Every candidate (and gravity direction) in turn; ``linger`` s after the last one for a
        jump. Returns one record per trial: id, gravity id, outcome (or "skipped"), score.
        ``on_candidate(candidate, trajectories)`` sees each candidate whose every gravity direction
        ran to its end (again after a jump back to it)."""
        runner = TrialRunner(self.scene, self.trial_cfg, nthread=1, backend=self.backend)
        dt = float(self.scene.model.opt.timestep)
        shown = mujoco.MjData(runner.model)
        i = 0
        n = len(self.candidates)
        while 0 <= i < n and not self.controller.quit_requested:
            cand = self.candidates[i]
            nxt: int | None = i + 1
            finished: list[Trajectory] = []
            for g in range(len(self.trial_cfg.gravity)):
                pace = {"version": -1, "wall": 0.0, "sim": 0.0}
                self.controller.update(candidate_id=cand.id, gravity_id=g, index=i, total=n, mode=cand.mode,
                                       step=0, nstep=self.trial_cfg.nstep, sim_time=0.0, outcome=None, score=None,
                                       color=outcome_hex(None), done=False)
                if self.view is not None:
                    self.view.colour(None)
                    self._show_initial(runner, cand)

                def on_chunk(first_step: int, states: np.ndarray, controls: np.ndarray, g: int = g,
                             pace: dict[str, float] = pace) -> bool:
                    """Play one simulated chunk back step by step: gate, pace, show."""
                    c = self.controller
                    for j in range(len(states)):
                        if c.gate() == "abort":
                            return True
                        step, t = first_step + j + 1, float(states[j, 0])
                        speed = c.speed
                        if c.version != pace["version"] or c.paused:
                            pace.update(version=c.version, wall=time.perf_counter(), sim=t)
                        elif speed > 0:
                            ahead = (t - pace["sim"]) / speed - (time.perf_counter() - pace["wall"])
                            if ahead > 0:
                                time.sleep(ahead)
                        every = max(1, round(speed / (FPS * dt)))
                        if self.view is not None and (c.paused or step % every == 0):
                            self.view.pose(_data_at(runner.models[g], shown, states[j], controls[j]))
                        if step % 10 == 0 or c.paused:
                            c.update(step=step, sim_time=t)
                    return False

                traj = runner.run_watched(cand, g, on_chunk=on_chunk)
                skip, jump, quit_ = self.controller.take_abort()
                if traj is None or skip or jump is not None or quit_:
                    rec = {"id": cand.id, "gravity_id": g, "outcome": "skipped", "score": None, "color": "#888888"}
                else:
                    s = score_poses(traj.poses, traj.fell, self.metric, unstable=bool(traj.unstable))
                    rec = {"id": cand.id, "gravity_id": g, "outcome": s.outcome.value, "score": round(s.score, 4),
                           "color": outcome_hex(s.outcome)}
                    finished.append(traj)
                    if self.view is not None:
                        self.view.colour(outcome_rgb(s.outcome))
                self.controller.update(outcome=rec["outcome"], score=rec["score"], color=rec["color"])
                with self.controller._cond:
                    self.controller.history.append(rec)
                if self.on_trial is not None:
                    self.on_trial(rec)
                if jump is not None:
                    nxt = jump
                    break
                if skip or quit_:
                    break
            if len(finished) == len(self.trial_cfg.gravity) and self.on_candidate is not None:
                self.on_candidate(cand, finished)
            i = nxt if nxt is not None else i + 1
            if i >= n and linger > 0 and not self.controller.quit_requested:
                self.controller.update(done=True)
                back = self.controller.wait_after_done(linger)
                if back is not None:
                    i = back
        self.controller.update(done=True)
        self.controller.set_done(True)
        return list(self.controller.history)

    def _show_initial(self, runner: TrialRunner, cand: Candidate) -> None:
        """The trial's first state, before its first step (so a paused start shows the scene)."""
        assert self.view is not None
        self.view.pose(_initial_data(runner, cand))


def _initial_data(runner: TrialRunner, cand: Candidate) -> mujoco.MjData:
    state, _ = runner.initial_state(cand)
    d = mujoco.MjData(runner.model)
    mujoco.mj_setState(runner.model, d, state, STATE_SPEC)
    mujoco.mj_kinematics(runner.model, d)
    return d


def _data_at(model: mujoco.MjModel, data: mujoco.MjData, state: np.ndarray, control: np.ndarray) -> mujoco.MjData:
    """``data`` at a recorded state (after a step) with that step's controls: poses, contacts and
    constraint forces by ``mj_forward`` (from a zero warm-start, so a frame shows the same whenever
    it is drawn)."""
    mujoco.mj_setState(model, data, state, STATE_SPEC)
    mujoco.mj_setState(model, data, control, CONTROL_SPEC)
    data.qacc_warmstart[:] = 0.0
    mujoco.mj_forward(model, data)
    return data


def start_session(scene: Scene, trial_cfg: TrialConfig, metric: MetricConfig, candidates: Sequence[Candidate], *,
                  port: int = 0, start_paused: bool = False, speed: float = 1.0,
                  wait_for_viewer: float | None = math.inf,
                  backend: PhysicsBackend | str = PhysicsBackend.MUJOCO) -> tuple[InteractiveSession, Hub]:
    """A session and its running web server (``hub.url``); call ``session.run()`` then ``hub.close()``.

    wait_for_viewer: seconds to hold before the first step until the page's viewer connects
    (``math.inf``: until one does; 0 or None: start at once). backend: the physics engine."""
    if not candidates:
        raise InputError("no candidates to run interactively: check the object or --candidates")
    wait = float(wait_for_viewer or 0.0)
    if not wait >= 0:
        raise InputError(f"the wait for a viewer must be >= 0 s, got {wait_for_viewer}")
    controller = Controller([c.id for c in candidates], paused=start_paused, speed=speed, waiting=wait > 0,
                            wait_deadline=time.monotonic() + wait)
    hub = Hub(controller, port=port).start()
    d = mujoco.MjData(scene.model)
    mujoco.mj_kinematics(scene.model, d)
    view = MeshcatScene(hub, scene, d.xpos[scene.ids.g_ref_body].copy())  # centred on g_ref at rest
    return InteractiveSession(scene, trial_cfg, metric, candidates, controller, view, backend=backend), hub
