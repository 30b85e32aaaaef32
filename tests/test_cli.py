"""The console script as users meet it: help, one-line errors, exit codes, a real run."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import trimesh


def pbss(*args: str, cache: Path, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PBSS_CACHE": str(cache)}
    return subprocess.run([sys.executable, "-m", "pbss_engine.cli", *args], capture_output=True, text=True,
                          env=env, cwd=cwd, check=False, timeout=600)


def one_line_error(r: subprocess.CompletedProcess[str], *needles: str) -> None:
    assert r.returncode != 0
    lines = [ln for ln in r.stderr.strip().splitlines() if ln]
    assert len(lines) == 1, r.stderr
    assert "Traceback" not in r.stderr
    for n in needles:
        assert n in lines[0], lines[0]


def test_help_lists_commands(tmp_path: Path) -> None:
    r = pbss("--help", cache=tmp_path)
    assert r.returncode == 0
    for cmd in ("grippers", "prepare", "sample", "run", "rescore", "demo", "eval"):
        assert cmd in r.stdout


def test_grippers_listing(tmp_path: Path) -> None:
    r = pbss("grippers", "--json", cache=tmp_path)
    rows = {g["name"]: g for g in json.loads(r.stdout)}
    assert rows["franka_hand"]["opening_mm"] == pytest.approx(80, abs=1)
    assert rows["robotiq_2f85"]["force_n"] == 100


def test_bad_inputs_are_one_line_errors(tmp_path: Path) -> None:
    one_line_error(pbss("prepare", str(tmp_path / "missing.obj"), cache=tmp_path), "does not exist")
    notmesh = tmp_path / "notes.txt"
    notmesh.write_text("not a mesh")
    one_line_error(pbss("prepare", str(notmesh), cache=tmp_path), "not a mesh")
    empty = tmp_path / "empty.obj"
    empty.write_text("")
    one_line_error(pbss("prepare", str(empty), cache=tmp_path), "no triangles")
    box = tmp_path / "box.obj"
    trimesh.creation.box((0.04, 0.04, 0.04)).export(box)
    one_line_error(pbss("prepare", str(box), "--gripper", "nope", cache=tmp_path), "unknown gripper", "franka_hand")
    cfg = tmp_path / "bad.json"
    cfg.write_text(json.dumps({"trial": {"hold_step": 3}}))
    one_line_error(pbss("run", str(box), "--config", str(cfg), cache=tmp_path), "trial.hold_step")
    one_line_error(pbss("rescore", str(tmp_path), cache=tmp_path), "not a finished PBSS run")


def test_run_and_rescore(tmp_path: Path) -> None:
    box = tmp_path / "box.obj"
    trimesh.creation.box((0.04, 0.03, 0.05)).export(box)
    out = tmp_path / "run"
    r = pbss("run", str(box), "--gripper", "franka_hand", "--samples", "40", "--max-candidates", "8",
             "--out", str(out), "--quiet", cache=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "grasps.xml" in r.stdout and (out / "grasps.xml").is_file()
    r2 = pbss("rescore", str(out), "--pos-th", "0.0005", "--json", cache=tmp_path)
    assert r2.returncode == 0, r2.stderr
    info = json.loads(r2.stdout)
    assert sum(info["counts"].values()) == 8
    r3 = pbss("run", str(box), "--out", str(out), "--quiet", cache=tmp_path)
    one_line_error(r3, "--force")
