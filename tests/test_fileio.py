"""Outputs get the modes the umask gives (readable by the next user and a web server), and MuJoCo's
log stays out of the working folder."""

from __future__ import annotations

import os
import stat
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest
import trimesh

from pbss_engine.fileio import atomic_write_bytes, replace_folder, temp_folder_beside

pytestmark = pytest.mark.skipif(not hasattr(os, "umask") or sys.platform == "win32", reason="POSIX modes")


@contextmanager
def umask(mask: int) -> Iterator[None]:
    old = os.umask(mask)
    try:
        yield
    finally:
        os.umask(old)


def modes_under(*roots: Path) -> dict[str, int]:
    """Every file and folder below ``roots`` (not the roots themselves): path -> permission bits."""
    out: dict[str, int] = {}
    for root in roots:
        for p in root.rglob("*"):
            out[str(p)] = stat.S_IMODE(p.lstat().st_mode)
    return out


def assert_umask_modes(mask: int, *roots: Path) -> None:
    modes = modes_under(*roots)
    assert modes, roots
    bad = {}
    for path, mode in modes.items():
        want = (0o777 if Path(path).is_dir() else 0o666) & ~mask
        if mode != want:
            bad[path] = f"{mode:o} (want {want:o})"
    assert not bad, bad


@pytest.mark.parametrize("mask", [0o022, 0o027, 0o002])
def test_atomic_write_and_temp_folders_follow_the_umask(tmp_path: Path, mask: int) -> None:
    with umask(mask):
        atomic_write_bytes(tmp_path / "a" / "b" / "f.bin", b"x")
        atomic_write_bytes(tmp_path / "a" / "b" / "f.bin", b"yz")  # replacing keeps the umask mode
        built = temp_folder_beside(tmp_path / "entry")
        (built / "inside.txt").write_text("1")
        replace_folder(built, tmp_path / "entry")
        again = temp_folder_beside(tmp_path / "entry")
        replace_folder(again, tmp_path / "entry")  # over an existing folder
    assert (tmp_path / "a" / "b" / "f.bin").read_bytes() == b"yz"
    assert not list(tmp_path.rglob(".*"))  # no temporary left behind
    assert_umask_modes(mask, tmp_path)


def test_a_failed_write_leaves_nothing(tmp_path: Path) -> None:
    with pytest.raises(TypeError):
        atomic_write_bytes(tmp_path / "f", "not bytes")  # type: ignore[arg-type]
    assert list(tmp_path.iterdir()) == []


def _pbss(*args: str, mask: int, cwd: Path, env: dict[str, str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "pbss_engine.cli", *args], capture_output=True, text=True,
                          cwd=cwd, env=env, umask=mask, check=False, timeout=600)


@pytest.mark.slow
@pytest.mark.parametrize("mask", [0o022, 0o027])
def test_every_output_of_a_run_its_cache_and_eval_follows_the_umask(tmp_path: Path, mask: int) -> None:
    """A real run (with its viz logs when the inspector is installed), the cache it filled, the
    evaluation report and a batch dataset: every file 0666 & ~umask, every folder 0777 & ~umask."""
    box = tmp_path / "box.obj"
    trimesh.creation.box((0.04, 0.03, 0.05)).export(box)
    cache, run, report, dataset, viz = (tmp_path / n for n in ("cache", "run", "report", "dataset", "viz"))
    env = {**os.environ, "PBSS_CACHE": str(cache)}
    extra: list[str] = []
    if mask == 0o027:
        try:
            import mcap  # noqa: F401
            import rerun  # noqa: F401

            extra = ["--rerun", str(viz / "run.rrd"), "--mcap", str(viz / "run.mcap")]
        except ImportError:
            pass
    r = _pbss("run", str(box), "--samples", "30", "--max-candidates", "4", "--out", str(run), "--quiet", *extra,
              mask=mask, cwd=tmp_path, env=env)
    assert r.returncode == 0, r.stderr
    r = _pbss("eval", str(run), "--analytic", "box:0.04x0.03x0.05", "--out", str(report), "--robust-max", "2",
              mask=mask, cwd=tmp_path, env=env)
    assert r.returncode == 0, r.stderr
    roots = [run, cache, report]
    if mask == 0o027:
        r = _pbss("batch", str(box), "--samples", "30", "--max-candidates", "4", "--out", str(dataset),
                  "--workers", "1", "--quiet", mask=mask, cwd=tmp_path, env=env)
        assert r.returncode == 0, r.stderr
        roots.append(dataset)
    names = {Path(p).name for p in modes_under(*roots)}
    for want in ("grasps.xml", "grasps.h5", "grasps.npz", "results.json", "run.json", "config.json",
                 "trajectories.npz", "candidates.json", "scene.xml", "manifest.json", "report.json", "report.md"):
        assert want in names, want
    if extra:
        roots.append(viz)
        names |= {p.name for p in viz.iterdir()}
        assert {"run.rrd", "run.mcap"} <= names
    assert_umask_modes(mask, *roots)


# -- MuJoCo's log -----------------------------------------------------------------------------------

_UNSTABLE = """
import mujoco, numpy as np
m = mujoco.MjModel.from_xml_string('<mujoco><worldbody><body><freejoint/><geom size="0.1"/></body></worldbody></mujoco>')
d = mujoco.MjData(m)
d.qvel[:] = np.nan
mujoco.mj_step(m, d)  # "Nan, Inf or huge value in QVEL": a warning MuJoCo logs
"""


def test_mujoco_warnings_in_the_test_session_go_to_the_session_log(tmp_path: Path,
                                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    from pbss_engine.sim.mujoco_log import ENV

    log = Path(os.environ[ENV])
    before = log.read_text() if log.exists() else ""
    monkeypatch.chdir(tmp_path)
    exec(compile(_UNSTABLE, "unstable", "exec"), {})
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()
    assert "QVEL" in log.read_text()[len(before):]


def test_pbss_sends_mujoco_s_log_to_a_temporary_folder(tmp_path: Path) -> None:
    """``pbss`` (here its ``main``, then a MuJoCo warning) leaves no MUJOCO_LOG.TXT where it was
    started; the log is in <tempdir>/pbss-<uid>/, or at $PBSS_MUJOCO_LOG when that is set."""
    from pbss_engine.sim.mujoco_log import ENV

    code = "from pbss_engine.cli import main\nmain(['grippers', '--json'])\n" + _UNSTABLE
    tmpdir = tmp_path / "tmp"
    tmpdir.mkdir()
    env = {k: v for k, v in os.environ.items() if k != ENV}
    env["TMPDIR"] = str(tmpdir)
    work = tmp_path / "work"
    work.mkdir()
    r = subprocess.run([sys.executable, "-c", code], cwd=work, env=env, capture_output=True, text=True,
                       check=False, timeout=120)
    assert r.returncode == 0, r.stderr
    assert list(work.iterdir()) == []
    logs = list(tmpdir.glob("pbss-*/MUJOCO_LOG.TXT"))
    assert len(logs) == 1 and "QVEL" in logs[0].read_text()
    chosen = tmp_path / "mine.log"
    r = subprocess.run([sys.executable, "-c", code], cwd=work, env={**env, ENV: str(chosen)}, capture_output=True,
                       text=True, check=False, timeout=120)
    assert r.returncode == 0, r.stderr
    assert list(work.iterdir()) == [] and "QVEL" in chosen.read_text()
