"""Progress and what the commands say: stages announce themselves on stderr (bars on a terminal,
lines in a log), --quiet prints nothing, the engine itself never prints, decisions and outputs are
named, and a finished command run again is a no-op."""

from __future__ import annotations

import io
import os
import subprocess
import sys
import time
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import pytest
import trimesh

from pbss_engine.cli.progress import TerminalReporter


class Recorder:
    """A Reporter that keeps what it was told."""

    def __init__(self) -> None:
        self.events: list[tuple[str, object]] = []

    def task(self, what: str, *, total: float | None = None, unit: str = "") -> Recorder:
        self.events.append(("task", what))
        self.total = total
        return self

    def update(self, done: float, *, info: str = "", counts: Mapping[str, int] | None = None) -> None:
        self.events.append(("update", done))

    def close(self) -> None:
        self.events.append(("close", None))

    def note(self, text: str) -> None:
        self.events.append(("note", text))

    def tasks(self) -> list[str]:
        return [str(w) for k, w in self.events if k == "task"]


def test_line_mode_prints_lines_now_and_then_never_a_bar() -> None:
    s = io.StringIO()
    r = TerminalReporter(stream=s, tty=False, every=0.3)
    t = r.task("simulating trials", total=100, unit="trials")
    for i in range(10):
        time.sleep(0.1)
        t.update((i + 1) * 10, info=f"good {i}")
    t.close()
    text = s.getvalue()
    assert "\r" not in text
    lines = text.splitlines()
    assert lines[0] == "pbss: simulating trials (100 trials) ..."
    assert 2 <= len(lines) - 2 <= 6  # a line every 0.3 s of the 1 s it ran, not one per update
    assert any("ETA" in ln and "/100 trials" in ln for ln in lines[1:-1])
    assert lines[-1].startswith("pbss: simulating trials: done, 100 trials in 00:0") and "good 9" in lines[-1]


def test_terminal_mode_draws_a_bar_and_ticks_while_nothing_reports() -> None:
    s = io.StringIO()
    r = TerminalReporter(stream=s, tty=True)
    t = r.task("convex decomposition")  # no total: the elapsed time, refreshed by the reporter
    time.sleep(1.2)
    t.close()
    assert s.getvalue().count("\r") >= 2 and "convex decomposition: 00:01" in s.getvalue()
    s2 = io.StringIO()
    t = TerminalReporter(stream=s2, tty=True).task("sampling", total=4, unit="samples")
    t.update(4)
    t.close()
    assert "4/4" in s2.getvalue() and "100%" in s2.getvalue()


def test_disabled_reporter_prints_nothing() -> None:
    s = io.StringIO()
    r = TerminalReporter(stream=s, enabled=False, tty=False)
    t = r.task("x", total=3)
    t.update(3)
    t.close()
    r.note("hello")
    assert s.getvalue() == ""


def test_the_sampler_says_when_its_kernels_compile(monkeypatch: pytest.MonkeyPatch) -> None:
    from pbss_engine import sampling
    from pbss_engine.gripper.registry import load_gripper
    from pbss_engine.sampling import SamplerConfig, sample_candidates

    mesh = trimesh.creation.box((0.04, 0.03, 0.05))
    hand = load_gripper("franka_hand").geometry
    cfg = SamplerConfig(num_samples=20)
    sample_candidates(mesh, hand, cfg, rng=np.random.default_rng(0))
    assert sampling.kernels_cached() is True  # compiled (or loaded) in this process now
    monkeypatch.setattr(sampling.search, "kernels_cached", lambda: False)  # where the search looks it up
    rec = Recorder()
    a = sample_candidates(mesh, hand, cfg, rng=np.random.default_rng(0), reporter=rec)
    assert rec.events[0][0] == "note" and "compiling" in str(rec.events[0][1])
    assert rec.tasks() == ["sampling grasp candidates"] and rec.total == 20
    dones = [d for k, d in rec.events if k == "update"]
    assert dones == sorted(dones) and dones[-1] == 20
    assert [c.id for c in a] == [c.id for c in sample_candidates(mesh, hand, cfg, rng=np.random.default_rng(0))]


def test_an_empty_numba_cache_reads_as_not_compiled(tmp_path: Path) -> None:
    code = "from pbss_engine.sampling import kernels_cached; print(kernels_cached())"
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path)}
    r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=False, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "False"


@pytest.mark.slow
def test_compile_kernels_fills_an_empty_numba_cache_for_later_processes(tmp_path: Path) -> None:
    """install.sh's step: after compile_kernels() a new process finds every kernel cached (no
    'compiling' note, no compile on the first run)."""
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path)}
    code = "from pbss_engine.sampling import compile_kernels; print(compile_kernels())"
    r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=False, timeout=600)
    assert r.returncode == 0 and r.stdout.strip() == "True", r.stderr
    code = "from pbss_engine.sampling import kernels_cached; print(kernels_cached())"
    r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=False, timeout=120)
    assert r.returncode == 0 and r.stdout.strip() == "True", r.stderr


def test_run_pipeline_reports_every_stage_and_prints_nothing(tmp_path: Path, cache_dir: Path,
                                                             capfd: pytest.CaptureFixture[str]) -> None:
    from pbss_engine.config import load_config
    from pbss_engine.orchestration.stages import run_pipeline

    box = tmp_path / "progress_box.obj"
    trimesh.creation.box((0.041, 0.03, 0.05)).export(box)  # a size no other test decomposes
    cfg = load_config(None, {"object": str(box), "max_candidates": 4, "sampler.num_samples": 30})
    rec = Recorder()
    run_pipeline(cfg, out=tmp_path / "run", cache_dir=cache_dir, reporter=rec)
    assert [t.split(" ")[0] for t in rec.tasks()] == ["sampling", "convex", "building", "simulating", "writing"]
    assert rec.events[-1] == ("close", None)
    out, err = capfd.readouterr()
    assert out == "" and err == ""  # the engine never prints


def pbss(*args: str, cwd: Path, cache: Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PBSS_CACHE": str(cache)}
    return subprocess.run([sys.executable, "-m", "pbss_engine.cli", *args], capture_output=True, text=True,
                          cwd=cwd, env=env, check=False, timeout=600)


@pytest.mark.slow
def test_pbss_run_says_what_it_does_and_decided_and_a_finished_run_is_a_no_op(tmp_path: Path) -> None:
    mesh = tmp_path / "box_mm.obj"
    trimesh.creation.box((40.0, 30.0, 50.0)).export(mesh)  # millimetres
    cache, run = tmp_path / "cache", tmp_path / "run"
    args = ["run", str(mesh), "--samples", "30", "--max-candidates", "4", "--out", str(run)]
    r = pbss(*args, cwd=tmp_path, cache=cache)
    assert r.returncode == 0, r.stderr
    for stage in ("sampling grasp candidates", "convex decomposition of box_mm.obj with CoACD", "building the MuJoCo scene",
                  "simulating trials", "writing the dataset"):
        assert f"pbss: {stage}" in r.stderr, (stage, r.stderr)
    assert "\r" not in r.stderr  # not a terminal: lines, no bar
    assert "read as millimetres" in r.stdout and "1 file unit = 0.001 m" in r.stdout
    assert f"run      {run}/" in r.stdout
    assert "look     pbss " in r.stdout

    again = pbss(*args, cwd=tmp_path, cache=cache)
    assert again.returncode == 0, again.stderr
    assert "nothing to do" in again.stdout and str(run) in again.stdout and again.stderr == ""

    other = pbss(*args, "--seed", "7", cwd=tmp_path, cache=cache)
    assert other.returncode == 2
    assert other.stderr.strip().count("\n") == 0 and "another config" in other.stderr and "--force" in other.stderr

    with mesh.open("a") as f:
        f.write("# edited\n")  # the same config, but the object file changed since the run
    changed = pbss(*args, cwd=tmp_path, cache=cache)
    assert changed.returncode == 2
    assert "the file changed" in changed.stderr and "--force" in changed.stderr

    quiet = pbss(*args, "--seed", "7", "--force", "--quiet", cwd=tmp_path, cache=cache)
    assert quiet.returncode == 0, quiet.stderr
    assert quiet.stderr == ""

    fit = pbss("run", str(mesh), "--fit", "--samples", "30", "--max-candidates", "4", "--out", str(tmp_path / "fit"),
               "--quiet", cwd=tmp_path, cache=cache)
    assert fit.returncode == 0, fit.stderr
    assert "fitted to a 80.0 mm opening" in fit.stdout and "scaled by 1.6" in fit.stdout


@pytest.mark.slow
def test_pbss_eval_and_video_show_progress(tmp_path: Path) -> None:
    pytest.importorskip("imageio_ffmpeg")
    mesh = tmp_path / "box.obj"
    trimesh.creation.box((0.04, 0.03, 0.05)).export(mesh)
    cache, run = tmp_path / "cache", tmp_path / "run"
    r = pbss("run", str(mesh), "--samples", "30", "--max-candidates", "4", "--out", str(run), "--quiet",
             cwd=tmp_path, cache=cache)
    assert r.returncode == 0, r.stderr
    r = pbss("eval", str(run), "--robust-max", "2", "--no-plots", "--out", str(tmp_path / "ev"), cwd=tmp_path,
             cache=cache)
    assert r.returncode == 0, r.stderr
    assert "pbss: robustness: re-running 2 good grasps" in r.stderr and "perturbations" in r.stderr
    r = pbss("video", str(run), "--max-trials", "1", "--width", "64", "--height", "48", "--out",
             str(tmp_path / "c.mp4"), cwd=tmp_path, cache=cache)
    assert r.returncode == 0, r.stderr
    assert "pbss: rendering c.mp4" in r.stderr and "frames" in r.stderr


@pytest.mark.slow
def test_pbss_batch_again_is_a_no_op_and_another_config_is_refused(tmp_path: Path) -> None:
    mesh = tmp_path / "box.obj"
    trimesh.creation.box((0.04, 0.03, 0.05)).export(mesh)
    cache, out = tmp_path / "cache", tmp_path / "dataset"
    args = ["batch", str(mesh), "--samples", "30", "--max-candidates", "4", "--out", str(out), "--workers", "1"]
    r = pbss(*args, cwd=tmp_path, cache=cache)
    assert r.returncode == 0, r.stderr
    assert "pbss: batch of 1 objects" in r.stderr and "\r" not in r.stderr
    assert "units: 1 read as metres (box)" in r.stdout
    index = (out / "dataset.json").read_bytes()
    again = pbss(*args, cwd=tmp_path, cache=cache)
    assert again.returncode == 0, again.stderr
    assert "nothing to do" in again.stdout and str(out / "dataset.json") in again.stdout
    assert (out / "dataset.json").read_bytes() == index
    other = pbss(*args, "--seed", "3", cwd=tmp_path, cache=cache)
    assert other.returncode == 2, other.stdout
    assert "another config" in other.stderr and "--force" in other.stderr and "box" in other.stderr
    assert (out / "dataset.json").read_bytes() == index
