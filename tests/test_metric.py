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


def _walk(steps_m: list[float]) -> np.ndarray:
    """(1, n, 7) poses moving ``steps_m`` [m] along X per interval, not turning."""
    x = np.concatenate([[0.0], np.cumsum(steps_m)])
    return np.array([[[v, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0] for v in x]])


def test_decided_good_only_when_still_after_the_lift() -> None:
    from pbss_engine.metric import decided

    cfg = MetricConfig()
    assert not decided(_walk([0.0] * 3), 9, cfg, quiet_from=4)[0]  # still, but the lift is not over
    assert decided(_walk([0.0] * 4), 9, cfg, quiet_from=4)[0]
    # good so far (mean 0.125 mm: S 0.94) but the last interval's 0.5 mm, kept up, would end at S 0.84
    assert not decided(_walk([0.0, 0.0, 0.0, 0.0005]), 9, cfg, quiet_from=4)[0]
    assert not decided(_walk([0.0] * 8), 9, cfg, quiet_from=4)[0]  # the end: nothing left to save


def test_decided_lost_is_exact() -> None:
    """Not kept whatever comes: 3 mm in the first interval caps the score at 0.5 + 0.5·(1 − 3/8),
    but the second half may still settle (discovered) until it has moved too."""
    from pbss_engine.metric import decided, score_poses

    cfg = MetricConfig()
    assert not decided(_walk([0.003] + [0.0] * 3), 9, cfg, quiet_from=99)[0]
    moving = [0.003, 0.0, 0.0, 0.0, 0.002]
    assert decided(_walk(moving), 9, cfg, quiet_from=99)[0]
    for rest in ([0.0] * 3, [0.001] * 3):  # however it continues, it is not kept
        assert not score_poses(_walk(moving + rest)[0], False, cfg).outcome.kept
