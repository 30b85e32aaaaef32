"""The geometric pre-filter: pad contacts of constructed grasps, and how a run records what it set aside."""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import pytest
import trimesh

from pbss_engine.config import load_config
from pbss_engine.errors import ConfigError
from pbss_engine.gripper.registry import load_gripper
from pbss_engine.io.candidates import load_candidates
from pbss_engine.orchestration import run_folder as pipeline
from pbss_engine.orchestration import stages
from pbss_engine.sampling import Candidate
from pbss_engine.sampling.prefilter import (
    ObjectPhysics,
    PrefilterConfig,
    reason_kind,
    screen,
    surface_samples,
)
from pbss_engine.transforms import Pose, axis_angle_quat

BOX = trimesh.creation.box((0.04, 0.04, 0.04))
HAND = load_gripper("franka_hand").geometry


def cand(cid: str, pos: tuple[float, float, float] = (0.0, 0.0, 0.0), quat: np.ndarray | None = None) -> Candidate:
    pose = Pose.from_arrays(pos, [1.0, 0, 0, 0] if quat is None else quat)
    return Candidate(id=cid, mode="outer", width=0.04, object_in_gripper=pose, gripper_in_object=pose.inverse(),
                     sample_point=(0.0, 0.0, 0.0))


def physics(mass: float = 0.05) -> ObjectPhysics:
    return ObjectPhysics(com=(0.0, 0.0, 0.0), mass=mass, friction=1.0, torsional=0.003, force=70.0,
                         gravity=((0.0, 0.0, -1.0),))


@pytest.fixture(scope="module")
def points() -> np.ndarray:
    return surface_samples(BOX, 20000, seed=0)[0]


def test_pads_on_faces_and_edges_are_kept_on_corners_rejected(points: np.ndarray) -> None:
    diagonal = np.array([1.0, 1.0, 1.0]) / np.sqrt(3.0)  # turned onto Y: opposite corners face the pads
    axis = np.cross(diagonal, [0.0, 1.0, 0.0])
    corner_q = axis_angle_quat(axis / np.linalg.norm(axis), float(np.arccos(diagonal[1])))
    face, edge, corner = screen([cand("face"), cand("edge", quat=axis_angle_quat([0, 0, 1], np.pi / 4)),
                                 cand("corner", quat=corner_q)], points, HAND, physics(), PrefilterConfig())
    # a face fills the 17 x 17 mm pad: the RMS spread of a uniform square of side a is a / sqrt(6)
    assert face.spread == pytest.approx(0.017 / np.sqrt(6), rel=0.05) and not face.rejected
    assert face.contacts[0] > 100 and face.contacts[1] > 100
    # a vertical edge is a line across the pad (friction along it resists turning): h / sqrt(12)
    assert edge.spread == pytest.approx(0.017 / np.sqrt(12), rel=0.1) and not edge.rejected
    assert corner.spread < 0.0015 and reason_kind(corner.reason) == "pad spread"  # a point has no lever


def test_pivot_grows_with_the_lever_and_the_weight(points: np.ndarray) -> None:
    """The weight's torque about the closing axis: the centre of mass 15 mm to the side of the pads
    (the candidate shifted along X) against the pads' friction-limited torque."""
    centred, side = screen([cand("c"), cand("s", (0.015, 0.0, 0.0))], points, HAND, physics(), PrefilterConfig())
    assert centred.pivot < 1e-3
    spread = side.spread
    expected = 0.05 * 9.81 * 0.015 / (2 * 70.0 * (0.003 + 1.0 * spread))
    assert side.pivot == pytest.approx(expected, rel=0.15)
    heavy = screen([cand("s", (0.015, 0.0, 0.0))], points, HAND, physics(mass=5.0), PrefilterConfig(max_pivot=0.05))[0]
    assert heavy.pivot == pytest.approx(100 * side.pivot) and reason_kind(heavy.reason) == "pivot"


def test_a_candidate_beside_the_pads_touches_nothing(points: np.ndarray) -> None:
    s = screen([cand("off", (0.0, 0.0, 0.2))], points, HAND, physics(), PrefilterConfig())[0]
    assert s.rejected and s.reason == "no pad contact" and s.contacts == (0, 0)


def test_config_errors() -> None:
    with pytest.raises(ConfigError, match="prefilter.min_spread"):
        PrefilterConfig(min_spread=-1.0)
    with pytest.raises(ConfigError, match="prefilter.points"):
        PrefilterConfig(points=3)
    assert load_config(None, {"prefilter.enabled": True}).prefilter.enabled


def test_a_run_records_what_it_set_aside(cache_dir: Path, tmp_path: Path) -> None:
    """Rejected candidates are never simulated, and never silently dropped: prefiltered.json holds
    them (loadable by `pbss validate`), run.json counts them by reason, grasps.h5 has them as
    label-0 rows of kind "prefiltered" whose reason says the failure is predicted."""
    obj = tmp_path / "box.obj"
    trimesh.creation.box((0.04, 0.03, 0.05)).export(obj)
    over = {"object": str(obj), "gripper": "franka_hand", "max_candidates": 12, "sampler.num_samples": 40,
            "trial.batch_size": 4}
    plain_cfg = load_config(None, over)
    plain = stages.run_pipeline(plain_cfg, out=tmp_path / "plain", cache_dir=cache_dir)
    # set aside the half of the candidates whose pads' contacts spread least
    gripper, box = pipeline.load_inputs(plain_cfg)
    spreads = [x.spread for x in screen(pipeline.run_candidates(plain_cfg, box, gripper),
                                        surface_samples(box.mesh, 20000, seed=0)[0], HAND, physics(), PrefilterConfig())]
    cfg = load_config(None, {**over, "prefilter.enabled": True, "prefilter.min_spread": float(np.median(spreads))})
    s = stages.run_pipeline(cfg, out=tmp_path / "filtered", cache_dir=cache_dir)
    run = json.loads((tmp_path / "filtered" / "run.json").read_text())
    pf = run["prefilter"]
    assert pf["enabled"] and pf["rejected"] > 0 and sum(pf["by_reason"].values()) == pf["rejected"]
    assert s.candidates + pf["rejected"] == plain.candidates
    aside = load_candidates(tmp_path / "filtered" / "prefiltered.json").candidates
    simulated = {c.id for c in load_candidates(tmp_path / "filtered" / "candidates.json").candidates}
    assert len(aside) == pf["rejected"] and not simulated & {c.id for c in aside}
    with h5py.File(tmp_path / "filtered" / "grasps.h5") as f:
        kind = [k.decode() for k in f["grasps/pbss/kind"][:]]
        why = [k.decode() for k in f["grasps/pbss/reason"][:]]
        label = f["grasps/qualities/pbss/object_in_gripper"][:]
    rows = [i for i, k in enumerate(kind) if k == "prefiltered"]
    assert len(rows) == pf["rejected"]
    assert all(label[i] == 0 and why[i].startswith("predicted: ") for i in rows)
    assert "prefilter" not in json.loads((tmp_path / "plain" / "run.json").read_text())  # off: run.json as before
    assert not (tmp_path / "plain" / "prefiltered.json").exists()
