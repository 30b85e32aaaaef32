"""A ``pbss run`` killed mid-way (SIGINT, SIGTERM, SIGKILL) leaves no half-written file, and the
same command started again resumes and ends with exactly the outputs of an uninterrupted run."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
import trimesh

from pbss_engine.io.grasps import read_grasps_h5
from pbss_engine.io.trajectories import load_trajectories

pytestmark = pytest.mark.slow  # killed `pbss run` subprocesses: ~20 s

CONFIG = {"max_candidates": 60, "chunk_size": 4, "sampler": {"num_samples": 80}, "trial": {"batch_size": 8},
          "mode": "hmt", "workers": 2}


@pytest.fixture(scope="module")
def setup(tmp_path_factory: pytest.TempPathFactory, cache_dir: Path) -> tuple[Path, Path, Path]:
    folder = tmp_path_factory.mktemp("faults")
    obj = folder / "part.obj"
    trimesh.creation.capsule(height=0.05, radius=0.016).export(obj)
    cfg = folder / "config.json"
    cfg.write_text(json.dumps(CONFIG))
    whole = folder / "whole"
    subprocess.run(_cmd(obj, cfg, whole, cache_dir), check=True, capture_output=True, timeout=600)
    return obj, cfg, whole


def _cmd(obj: Path, cfg: Path, out: Path, cache: Path) -> list[str]:
    return [sys.executable, "-m", "pbss_engine.cli", "run", str(obj), "--config", str(cfg), "--out", str(out),
            "--cache", str(cache), "--quiet"]


def _outputs(out: Path) -> dict[str, object]:
    h5 = read_grasps_h5(out / "grasps.h5")
    trajs = load_trajectories(out / "trajectories.npz")
    return {
        "grasps.xml": (out / "grasps.xml").read_bytes(),
        "results.json": json.loads((out / "results.json").read_text()),
        "candidates.json": (out / "candidates.json").read_bytes(),
        "h5": (h5.ids, h5.transforms.tobytes(), h5.object_in_gripper.tobytes(), h5.score.tobytes()),
        "trajectories": [(t.candidate_id, t.gravity_id, t.fell, t.steps, t.poses.tobytes(), t.qpos.tobytes())
                         for t in trajs],
    }


def _popen_interruptible(cmd: list[str], **kw: Any) -> subprocess.Popen[bytes]:
    """``Popen`` with SIGINT at its default in the child. A shell without job control starts a
    background job with SIGINT ignored, and a child inherits that (as it should: `pbss` then
    ignores Ctrl-C like any program so started); a caught signal is reset at exec, so the child of
    a test run that way can still be interrupted."""
    ignored = signal.getsignal(signal.SIGINT) == signal.SIG_IGN
    if ignored:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        return subprocess.Popen(cmd, **kw)
    finally:
        if ignored:
            signal.signal(signal.SIGINT, signal.SIG_IGN)


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM, signal.SIGINT], ids=["KILL", "TERM", "INT"])
def test_killed_run_resumes_to_the_same_outputs(sig: signal.Signals, setup: tuple[Path, Path, Path],
                                                cache_dir: Path, tmp_path: Path) -> None:
    obj, cfg, whole = setup
    out = tmp_path / "cut"
    proc = _popen_interruptible(_cmd(obj, cfg, out, cache_dir), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and proc.poll() is None and len(list(out.glob("parts/part_*.npz"))) < 2:
        time.sleep(0.01)
    assert proc.poll() is None, "the run ended before it could be interrupted: make it longer"
    os.kill(proc.pid, sig)
    _, err = proc.communicate(timeout=120)
    expected_rc = {signal.SIGKILL: -9, signal.SIGTERM: 143, signal.SIGINT: 130}[sig]
    assert proc.returncode == expected_rc, err
    if sig != signal.SIGKILL:
        assert b"Traceback" not in err and b"run the same command again to resume" in err
    assert not (out / "run.json").exists() and (out / "parts" / "progress.json").is_file()
    for p in out.rglob("*"):  # only whole files; a write cut short is a hidden temporary at most
        assert not p.name.endswith(".tmp") or p.name.startswith("."), p
    for part in out.glob("parts/part_*.npz"):
        load_trajectories(part)  # every saved part reads back

    again = subprocess.run(_cmd(obj, cfg, out, cache_dir), check=False, capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stderr
    run = json.loads((out / "run.json").read_text())
    assert run["resumed_candidates"] >= 2 * CONFIG["chunk_size"]
    a, b = _outputs(whole), _outputs(out)
    for k in a:
        assert a[k] == b[k], k
