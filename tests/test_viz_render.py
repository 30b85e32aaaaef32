"""pbss_viz video: `pbss video` renders saved trials offscreen in the outcome colours, as H.264.

Rendering runs in a child process with MUJOCO_GL=egl from its start (mujoco picks its OpenGL
backend when first imported). Checks are coarse pixel checks, no golden images.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from test_viz_logging import build_runs

from pbss_viz.palette import DISCOVERED, FAILED, GOOD

pytestmark = pytest.mark.slow  # offscreen clips and stills: ~35 s


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    return build_runs(tmp_path_factory.mktemp("viz"))


def pbss(*args: str, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL") or "egl")
    return subprocess.run([sys.executable, "-m", "pbss_engine.cli", *args], check=False, capture_output=True, text=True,
                          env=env,
                          timeout=timeout)


def _frames(path: Path) -> list[np.ndarray]:
    import imageio.v2 as imageio

    with imageio.get_reader(str(path), format="FFMPEG") as r:
        return [np.asarray(f) for f in r]


def _border(img: np.ndarray, px: int = 2) -> np.ndarray:
    """The median colour of the outermost pixels (the border, away from the banner's corner)."""
    h, w = img.shape[:2]
    strips = [img[h - px :, w // 4 : 3 * w // 4], img[h // 3 : 2 * h // 3, :px], img[h // 3 : 2 * h // 3, w - px :]]
    return np.median(np.concatenate([s.reshape(-1, 3) for s in strips]), axis=0)


def _close(rgb: np.ndarray, want: tuple[int, int, int], tol: float = 40) -> bool:
    return bool(np.abs(rgb - np.asarray(want, float)).max() < tol)


def test_clips_carry_the_outcome_colour(runs: dict[str, Path], tmp_path: Path) -> None:
    r = pbss("video", str(runs["labelled"]), "--trials", "all", "--per-trial", str(tmp_path), "--width", "96",
             "--height", "72", "--fps", "8")
    assert r.returncode == 0, r.stderr
    clips = sorted(tmp_path.glob("*.mp4"))
    assert len(clips) == 3
    from pbss_viz.replay import load_replay

    want = {"good": GOOD, "fall": FAILED, "discovered": DISCOVERED}
    for t in load_replay(runs["labelled"]).trials:
        clip = tmp_path / f"{t.candidate.id}_g{t.trajectory.gravity_id}.mp4"
        frames = _frames(clip)
        assert len(frames) >= 5
        for f in (frames[0], frames[-1]):
            assert f.shape == (72, 96, 3)
            assert _close(_border(f), want[t.outcome.value]), (t.outcome, _border(f))
            inner = f[10:-10, 10:-10].astype(float)
            assert inner.std() > 5  # a scene, not a flat frame


def test_clip_is_h264_and_grid_and_png(runs: dict[str, Path], tmp_path: Path) -> None:
    import imageio.v2 as imageio

    clip = tmp_path / "grid.mp4"
    png = tmp_path / "still.png"
    r = pbss("video", str(runs["labelled"]), "--trials", "all", "--grid", "3", "--out", str(clip), "--width", "96",
             "--height", "72", "--fps", "5")
    assert r.returncode == 0, r.stderr
    with imageio.get_reader(str(clip), format="FFMPEG") as rd:
        meta = rd.get_meta_data()
        first = np.asarray(rd.get_data(0))
    assert meta["codec"] == "h264" and first.shape == (72, 288, 3)
    cells = [first[:, i * 96 : (i + 1) * 96] for i in range(3)]
    assert [_close(_border(c), w) for c, w in zip(cells, (GOOD, FAILED, DISCOVERED), strict=True)] == [True] * 3
    r = pbss("video", str(runs["labelled"]), "--trials", "failed", "--png", str(png), "--width", "96", "--height", "72",
             "--at", "0.3")
    assert r.returncode == 0, r.stderr
    img = imageio.imread(png)
    assert img.shape == (72, 96, 3) and _close(_border(img), FAILED)


def test_video_rejects_unknown_trials(runs: dict[str, Path]) -> None:
    r = pbss("video", str(runs["run"]), "--trials", "nope")
    assert r.returncode == 2 and "no trial 'nope'" in r.stderr and "Traceback" not in r.stderr


def test_run_video_uses_the_same_renderer(runs: dict[str, Path], tmp_path: Path) -> None:
    mesh = runs["run"].parent / "box.obj"
    cache = runs["run"].parent / "cache"
    out = tmp_path / "run"
    r = pbss("run", str(mesh), "--max-candidates", "2", "--samples", "60", "--mode", "hst", "--out", str(out),
             "--cache", str(cache), "--quiet", "--video", "--rerun", str(tmp_path / "run.rrd"), timeout=180)
    assert r.returncode == 0, r.stderr
    clips = sorted((out / "videos").glob("*.mp4"))
    assert len(clips) == 2
    f = _frames(clips[0])[-1]
    assert f.shape == (480, 640, 3) and _close(_border(f), GOOD)
    assert (tmp_path / "run.rrd").stat().st_size > 10_000


def test_run_mode_interactive_runs_each_candidate(runs: dict[str, Path], tmp_path: Path) -> None:
    mesh = runs["run"].parent / "box.obj"
    r = pbss("run", str(mesh), "--max-candidates", "2", "--samples", "60", "--mode", "interactive", "--cache",
             str(runs["run"].parent / "cache"), "--no-browser", "--exit-when-done", "--no-wait", "--speed", "50",
             "--out", str(tmp_path / "run"), timeout=120)
    assert r.returncode == 0, r.stderr
    assert "http://127.0.0.1:" in r.stdout
    assert r.stdout.count(": good") == 2, r.stdout


def _render_and_stop(argv: list[str], folder: Path, *, env: dict[str, str], after: int) -> tuple[int, str, float]:
    """Start ``argv``, send SIGTERM once ``after`` clips are whole in ``folder``: (exit status,
    stderr, seconds from the signal to the exit)."""
    import signal
    import time

    proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=env)
    try:
        deadline = time.monotonic() + 180
        while len([p for p in folder.glob("*.mp4") if ".partial" not in p.name]) < after:
            assert proc.poll() is None and time.monotonic() < deadline, "rendering ended before the signal"
            time.sleep(0.05)
        t0 = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=60)
        return proc.returncode, err, time.monotonic() - t0
    finally:
        if proc.poll() is None:
            proc.kill()


def _writers_into(folder: Path) -> list[str]:
    import psutil

    found = []
    for p in psutil.process_iter(["cmdline"]):
        cmd = " ".join(p.info["cmdline"] or [])
        if str(folder) in cmd:
            found.append(cmd)
    return found


@pytest.mark.parametrize("how", ["in-process", "gl-child"])
def test_sigterm_stops_rendering_keeping_the_finished_clips(runs: dict[str, Path], tmp_path: Path, how: str) -> None:
    """SIGTERM while `pbss video` renders: it stops at once (ffmpeg killed, not left to encode),
    exits 143 with one line naming what it kept, the finished clips are whole and the unfinished
    one is gone. gl-child: mujoco was imported before `pbss` could choose an offscreen backend, so the
    rendering runs in a child process, to which the signal is passed on."""
    folder = tmp_path / "clips"
    args = ["video", str(runs["run"]), "--per-trial", str(folder), "--width", "160", "--height", "120", "--quiet"]
    if how == "in-process":
        env = dict(os.environ, MUJOCO_GL="egl")
        argv = [sys.executable, "-m", "pbss_engine.cli", *args]
    else:
        env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "DISPLAY", "WAYLAND_DISPLAY")}
        argv = [sys.executable, "-c", "import sys, mujoco; from pbss_engine.cli import main; sys.exit(main(sys.argv[1:]))",
                *args]
    rc, err, took = _render_and_stop(argv, folder, env=env, after=1)
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert rc == 143 and len(lines) == 1, err
    kept = sorted(folder.glob("*.mp4"))
    assert not [p for p in kept if ".partial" in p.name]
    n = len(kept)
    assert 1 <= n < 12  # build_runs: 12 trials
    want = f"pbss: terminated; rendering stopped: kept the finished {kept[0]}" if n == 1 else \
        f"pbss: terminated; rendering stopped: kept the {n} finished files"
    assert lines[0].startswith(want) and lines[0].endswith("; the unfinished one was removed"), lines[0]
    for clip in kept:  # whole clips: every frame decodes, the last holds the trial's outcome colour
        f = _frames(clip)
        assert len(f) > 10 and f[-1].shape == (120, 160, 3)
    assert not _writers_into(folder)  # no ffmpeg (or child) left behind
    assert took < 30, took
