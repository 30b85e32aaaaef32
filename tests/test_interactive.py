"""Interactive mode: it waits for a viewer, a stale Skip cannot cut the next Jump short, and
``pbss run --mode interactive`` saves a normal run folder.

Real MuJoCo trials of the small box run (``test_viz_logging.build_runs``), a real tornado server
and a real websocket client as the viewer; no browser (tests/test_viz_browser.py drives the page).
"""

from __future__ import annotations

import asyncio
import json
import math
import threading
import time
import urllib.request
from pathlib import Path
from typing import Any

import pytest
from test_viz_logging import build_runs
from test_viz_render import pbss


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    return build_runs(tmp_path_factory.mktemp("interactive"))


def _gate_in_thread(c: Any) -> tuple[threading.Thread, list[str]]:
    got: list[str] = []
    th = threading.Thread(target=lambda: got.append(c.gate()), daemon=True)
    th.start()
    return th, got


def test_gate_waits_for_a_viewer_a_control_or_the_timeout() -> None:
    from pbss_viz.interactive import Controller

    c = Controller(["a"], waiting=True)
    th, got = _gate_in_thread(c)
    th.join(0.5)
    assert th.is_alive() and c.snapshot()["waiting_for_viewer"] is True  # holds before the first step
    c.viewer_connected()
    th.join(2)
    assert got == ["go"] and c.snapshot()["viewers"] == 1 and not c.waiting

    c = Controller(["a"], waiting=True)
    th, got = _gate_in_thread(c)
    th.join(0.3)
    assert th.is_alive()
    c.control("resume")  # someone drives it through the API: no need to wait
    th.join(2)
    assert got == ["go"]

    c = Controller(["a"], waiting=True, wait_deadline=time.monotonic() + 0.4)
    t0 = time.monotonic()
    assert c.gate() == "go"  # nobody came: it starts anyway
    assert 0.3 < time.monotonic() - t0 < 3.0

    c = Controller(["a"], waiting=True, paused=True)  # --start-paused: a viewer connecting does not resume
    c.viewer_connected()
    th, got = _gate_in_thread(c)
    th.join(0.4)
    assert th.is_alive()
    c.control("step", steps=1)
    th.join(2)
    assert got == ["go"]


def test_skip_while_done_is_ignored() -> None:
    from pbss_viz.interactive import Controller

    c = Controller(["a", "b"])
    c.set_done(True)
    assert c.control("skip") is not None  # ignored, and says so
    c.control("jump", candidate_id="a")
    assert c.wait_after_done(1.0) == 0 and not c.done
    assert c.gate() == "go"  # the jump target runs: the stale skip is gone
    # a skip pressed while a trial runs still skips it
    c.control("skip")
    assert c.gate() == "abort" and c.take_abort() == (True, None, False)


def test_session_skip_after_the_end_does_not_skip_the_jump_target(runs: dict[str, Path]) -> None:
    from pbss_viz.interactive import Controller, InteractiveSession
    from pbss_viz.replay import load_replay

    replay = load_replay(runs["run"])
    cands = replay.candidates[:2]
    c = Controller([x.id for x in cands], speed=50.0)
    seen: list[dict[str, Any]] = []
    kept: list[tuple[str, int]] = []

    def on_trial(rec: dict[str, Any]) -> None:
        seen.append(rec)

    s = InteractiveSession(replay.scene, replay.config.trial, replay.metric, cands, c, on_trial=on_trial,
                           on_candidate=lambda cand, trajs: kept.append((cand.id, len(trajs))))
    th = threading.Thread(target=lambda: s.run(linger=30.0), daemon=True)
    th.start()
    deadline = time.monotonic() + 60
    while not c.done and time.monotonic() < deadline:
        time.sleep(0.05)
    assert c.done and [r["outcome"] for r in seen] == ["good", "good"]
    assert c.control("skip") is not None  # pressed while done: ignored
    c.control("jump", candidate_id=cands[0].id)
    while len(seen) < 3 and time.monotonic() < deadline:
        time.sleep(0.05)
    c.control("quit")
    th.join(10)
    assert seen[2]["id"] == cands[0].id and seen[2]["outcome"] == "good"  # it ran, not "skipped"
    # every candidate that ran to its end is handed over (after the jump the session goes on from
    # the target, so the next one may run too before the quit arrives)
    assert kept[:3] == [(cands[0].id, 1), (cands[1].id, 1), (cands[0].id, 1)]


def test_hub_session_waits_until_a_viewer_connects(runs: dict[str, Path]) -> None:
    import tornado.websocket

    from pbss_viz.interactive import start_session
    from pbss_viz.replay import load_replay

    replay = load_replay(runs["run"])
    session, hub = start_session(replay.scene, replay.config.trial, replay.metric, replay.candidates[:1], speed=50.0,
                                 wait_for_viewer=math.inf)
    th = threading.Thread(target=session.run, daemon=True)
    try:
        th.start()

        def state() -> dict[str, Any]:
            with urllib.request.urlopen(hub.url + "api/state", timeout=5) as r:
                return json.loads(r.read())  # type: ignore[no-any-return]

        time.sleep(1.5)
        s = state()
        assert s["waiting_for_viewer"] is True and s["step"] == 0 and not s.get("done")

        async def view() -> int:
            ws = await tornado.websocket.websocket_connect(hub.url.replace("http", "ws") + "ws")
            n = 0
            while n < 5:  # the scene arrives: meshcat commands for the late viewer
                if await ws.read_message() is None:
                    break
                n += 1
            ws.close()
            return n

        assert asyncio.run(view()) == 5
        th.join(60)
        s = state()
        assert s["done"] is True and s["viewers"] == 1 and s["history"][0]["outcome"] == "good"
    finally:
        session.controller.control("quit")
        hub.close()


def test_run_mode_interactive_saves_a_run_folder(runs: dict[str, Path], tmp_path: Path) -> None:
    from pbss_engine.orchestration.run_folder import load_run
    from pbss_viz.replay import load_replay

    mesh = runs["run"].parent / "box.obj"
    out = tmp_path / "live"
    args = ["run", str(mesh), "--max-candidates", "2", "--samples", "60", "--mode", "interactive", "--cache",
            str(runs["run"].parent / "cache"), "--no-browser", "--exit-when-done", "--no-wait", "--speed", "50",
            "--out", str(out), "--mcap", str(tmp_path / "live.mcap")]
    r = pbss(*args, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.count(": good") == 2 and f"saved 2 of 2 candidates (2 trials; skipped ones are not saved) -> {out}" \
        in r.stdout
    for name in ("run.json", "config.json", "candidates.json", "trajectories.npz", "results.json", "grasps.xml",
                 "grasps.npz", "grasps.h5", "scene/scene.xml"):
        assert (out / name).is_file(), name
    assert not (out / "parts").exists()
    run = load_run(out)
    assert run.run.counts["good"] == 2 and run.run.trials == 2 and run.run.config["mode"] == "interactive"
    assert len(json.loads((out / "results.json").read_text())["candidates"]) == 2
    replay = load_replay(out)  # it replays like any run (the app lists it)
    assert [t.outcome.value for t in replay.trials] == ["good", "good"] and len(replay.trials[0].trajectory.qpos) > 10
    assert (tmp_path / "live.layout.json").is_file()  # observers work in this mode too
    r = pbss(*args, timeout=60)
    assert r.returncode == 2 and "already holds a finished run" in r.stderr


def test_interactive_wait_timeout_starts_without_a_browser(runs: dict[str, Path]) -> None:
    from pbss_engine.orchestration.run_folder import load_run

    ids = [c.id for c in load_run(runs["run"]).candidates[:1]]
    t0 = time.monotonic()
    r = pbss("interactive", str(runs["run"]), "--candidates", ",".join(ids), "--no-browser", "--exit-when-done",
             "--speed", "50", "--wait-timeout", "1.5", timeout=60)
    assert r.returncode == 0, r.stderr
    assert "waiting for a browser to connect (at most 1.5 s)" in r.stdout and ": good" in r.stdout
    assert time.monotonic() - t0 > 1.5
    r = pbss("interactive", str(runs["run"]), "--no-browser", "--wait-timeout", "-1")
    assert r.returncode == 2 and "--wait-timeout must be >= 0" in r.stderr


class _Frames:
    """A view that keeps what it is shown: (time, qpos) of every pose update."""

    def __init__(self) -> None:
        self.frames: list[tuple[float, Any]] = []

    def pose(self, d: Any) -> None:
        self.frames.append((float(d.time), d.qpos.copy()))

    def colour(self, rgb: Any) -> None:
        return


def test_session_runs_the_batched_physics_and_shows_its_states(runs: dict[str, Path]) -> None:
    """The interactive path steps trials through the simulator as a run does: the trajectories it
    hands over are the batched ones bit for bit, and the view shows the simulated state of a step
    (the reference stepper's, after that step), one step per press while paused."""
    import numpy as np
    from reference_stepper import stepwise

    from pbss_engine.errors import ConfigError
    from pbss_engine.trials.runner import TrialRunner
    from pbss_viz.interactive import Controller, InteractiveSession
    from pbss_viz.replay import load_replay

    replay = load_replay(runs["run"])
    cands = replay.candidates[:2]
    batched = TrialRunner(replay.scene, replay.config.trial).run(cands)
    kept: list[Any] = []
    c = Controller([x.id for x in cands], paused=True)
    view = _Frames()
    s = InteractiveSession(replay.scene, replay.config.trial, replay.metric, cands, c, view=view,  # type: ignore[arg-type]
                           on_candidate=lambda cand, trajs: kept.extend(trajs))
    th = threading.Thread(target=s.run, daemon=True)
    th.start()
    c.control("step", steps=3)
    deadline = time.monotonic() + 30
    while len(view.frames) < 4 and time.monotonic() < deadline:  # the initial pose, then one per step
        time.sleep(0.05)
    time.sleep(0.3)
    assert len(view.frames) == 4 and c.snapshot()["step"] == 3  # three presses, three steps: no more
    ref: list[Any] = []
    stepwise(TrialRunner(replay.scene, replay.config.trial), cands[0],
             on_step=lambda m, d, step: ref.append((float(d.time), d.qpos.copy())) if step <= 3 else True)
    for (t, q), (rt, rq) in zip(view.frames[1:], ref, strict=True):
        assert t == rt
        np.testing.assert_array_equal(q, rq)
    c.control("speed", speed=50.0)
    c.control("resume")
    th.join(60)
    assert not th.is_alive() and [t.candidate_id for t in kept] == [x.id for x in cands]
    for a, b in zip(kept, batched, strict=True):
        assert (a.fell, a.steps, a.unstable) == (b.fell, b.steps, b.unstable)
        for f in ("times", "poses", "contacts", "forces", "qpos", "qpos_times"):
            np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)
    # the physics backend is the session's choice (an unknown one is refused, naming the choices)
    with pytest.raises(ConfigError, match="unknown physics backend 'nope': use one of mujoco, warp"):
        InteractiveSession(replay.scene, replay.config.trial, replay.metric, cands, Controller(["x"]),
                           backend="nope").run()
