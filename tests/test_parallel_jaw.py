"""The parallel jaw built from the paper's finger dimensions: its measured geometry is what was
asked for, it holds a box in the real trial, and bad dimensions are one clear error."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import trimesh

from pbss_engine.config import load_config
from pbss_engine.errors import GripperError
from pbss_engine.gripper.frames import gripper_frames
from pbss_engine.gripper.parallel_jaw import JawDimensions, parallel_jaw_mjcf, write_parallel_jaw
from pbss_engine.gripper.registry import load_gripper
from pbss_engine.orchestration import stages


@pytest.mark.parametrize("dims", [JawDimensions(0.02, 0.01, 0.05, 0.08, 70.0),
                                  JawDimensions(0.03, 0.006, 0.04, 0.12, 120.0)])
def test_measured_geometry_is_the_given_dimensions(dims: JawDimensions, tmp_path: Path) -> None:
    g = load_gripper(str(write_parallel_jaw(dims, tmp_path)))
    geo = g.geometry
    assert geo.hand_height == pytest.approx(dims.finger_height, abs=1e-6)
    assert geo.finger_width == pytest.approx(dims.finger_width, abs=1e-6)
    assert geo.hand_depth == pytest.approx(dims.finger_depth, abs=1e-6)
    assert geo.max_opening == pytest.approx(dims.opening, abs=2e-4)  # the servo settles against the limit
    assert geo.min_opening == pytest.approx(0.0, abs=2e-4)
    assert g.force_n == pytest.approx(dims.force_n)
    assert gripper_frames(g).names == ["g_ref", "flange", "tcp"]


def test_same_dimensions_same_file(tmp_path: Path) -> None:
    a = write_parallel_jaw(JawDimensions(0.02, 0.01, 0.05, 0.08), tmp_path)
    b = write_parallel_jaw(JawDimensions(0.02, 0.01, 0.05, 0.08), tmp_path)
    c = write_parallel_jaw(JawDimensions(0.02, 0.01, 0.05, 0.09), tmp_path)
    assert a == b != c and a.read_text() == parallel_jaw_mjcf(JawDimensions(0.02, 0.01, 0.05, 0.08))


def test_holds_a_box_in_the_trial(cache_dir: Path, tmp_path: Path) -> None:
    box = tmp_path / "box.obj"
    trimesh.creation.box((0.04, 0.03, 0.05)).export(box)
    jaw = write_parallel_jaw(JawDimensions(0.02, 0.01, 0.05, 0.08, 70.0), tmp_path)
    cfg = load_config(None, {"object": str(box), "gripper": str(jaw), "max_candidates": 10, "sampler.num_samples": 40})
    stages.run_pipeline(cfg, out=tmp_path / "run", cache_dir=cache_dir)
    counts = json.loads((tmp_path / "run" / "run.json").read_text())["counts"]
    assert counts["good"] >= 8 and counts["fall"] == 0 and counts["unstable"] == 0


@pytest.mark.parametrize(("field", "value", "match"), [
    ("finger_height", float("nan"), "finger_height must be a length in metres"),
    ("opening", 2.0, "opening must be a length in metres between"),
    ("finger_width", -0.01, "finger_width"),
    ("force_n", 0.0, "force_n must be a force in newtons"),
])
def test_bad_dimensions_are_one_clear_error(field: str, value: float, match: str) -> None:
    d = {"finger_height": 0.02, "finger_width": 0.01, "finger_depth": 0.05, "opening": 0.08, "force_n": 70.0}
    d[field] = value
    with pytest.raises(GripperError, match=match):
        JawDimensions(**d)
