from __future__ import annotations

import numpy as np
import pytest

from pbss_engine.errors import ConfigError
from pbss_engine.metric import MetricConfig, Outcome, movement, score_poses
from pbss_engine.transforms import axis_angle_quat


def poses_from(pos: np.ndarray, quats: np.ndarray | None = None) -> np.ndarray:
    n = len(pos)
    q = np.tile([1.0, 0, 0, 0], (n, 1)) if quats is None else quats
    return np.hstack([pos, q])


def test_hand_computed_values() -> None:
    # positions 0, 1, 3 mm along x: steps 1 and 2 mm -> tm = 1.5 mm
    pos = np.array([[0, 0, 0], [0.001, 0, 0], [0.003, 0, 0]], float)
    # rotations 0, 10 deg, 10 deg about z: 1 - (q0.q1)^2 = sin^2(5 deg), then 0
    q = np.array([axis_angle_quat([0, 0, 1], a) for a in np.radians([0, 10, 10])])
    tm, rm = movement(poses_from(pos, q))
    assert tm == pytest.approx(0.0015)
    assert rm == pytest.approx(np.sin(np.radians(5)) ** 2 / 2)
    cfg = MetricConfig(pos_th=0.003, rot_th=0.01, w_t=0.7, w_r=0.3, threshold=0.5, discovered_threshold=0.9)
    s = score_poses(poses_from(pos, q), False, cfg)
    st = 1 - 0.0015 / 0.003
    sr = 1 - (np.sin(np.radians(5)) ** 2 / 2) / 0.01
    assert s.st == pytest.approx(st) and s.sr == pytest.approx(sr)
    assert s.score == pytest.approx(0.7 * st + 0.3 * sr)
    assert s.outcome is Outcome.GOOD


def test_sign_of_quaternion_does_not_matter() -> None:
    q = np.array([axis_angle_quat([1, 0, 0], 0.3)] * 3)
    q[1] *= -1
    assert movement(poses_from(np.zeros((3, 3)), q))[1] == pytest.approx(0.0, abs=1e-12)


def test_scores_clip_at_zero_and_outcomes() -> None:
    cfg = MetricConfig(pos_th=0.001, rot_th=0.001, threshold=0.8, discovered_threshold=0.9)
    moving = poses_from(np.cumsum(np.full((9, 3), 0.01), axis=0))
    s = score_poses(moving, False, cfg)
    assert s.st == 0.0 and s.outcome is Outcome.BAD
    assert score_poses(moving, True, cfg).outcome is Outcome.FALL
    assert score_poses(moving, True, cfg).score == 0.0
    # moves in the first half, then still: discovered
    pos = np.zeros((9, 3))
    pos[:4, 0] = [0.0, 0.004, 0.008, 0.012]
    pos[4:, 0] = 0.012
    d = score_poses(poses_from(pos), False, cfg)
    assert d.score < cfg.threshold and d.second_half == pytest.approx(1.0)
    assert d.outcome is Outcome.DISCOVERED
    still = score_poses(poses_from(np.zeros((9, 3))), False, cfg)
    assert still.score == 1.0 and still.outcome is Outcome.GOOD


def test_config_errors_name_the_field() -> None:
    with pytest.raises(ConfigError, match="pos_th"):
        MetricConfig(pos_th=0)
    with pytest.raises(ConfigError, match="w_t"):
        MetricConfig(w_t=0.6, w_r=0.6)
    with pytest.raises(ConfigError, match="discovered_threshold"):
        MetricConfig(threshold=0.9, discovered_threshold=0.8)
