from __future__ import annotations

import numpy as np

from pbss_engine.transforms import Pose, axis_angle_quat, mat_to_quat, quat_mul, quat_to_mat, wxyz_to_xyzw


def test_quaternion_round_trip_and_composition() -> None:
    rng = np.random.default_rng(0)
    for _ in range(20):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        r = quat_to_mat(q)
        q2 = mat_to_quat(r)
        assert min(np.abs(q - q2).max(), np.abs(q + q2).max()) < 1e-9
    a = Pose.from_arrays(rng.normal(size=3), rng.normal(size=4))
    b = Pose.from_arrays(rng.normal(size=3), rng.normal(size=4))
    np.testing.assert_allclose((a @ b).as_matrix(), a.as_matrix() @ b.as_matrix(), atol=1e-12)
    np.testing.assert_allclose((a @ a.inverse()).as_matrix(), np.eye(4), atol=1e-12)


def test_axis_angle_and_xyzw() -> None:
    q = axis_angle_quat([0, 0, 1], np.pi / 2)
    np.testing.assert_allclose(quat_to_mat(q) @ [1, 0, 0], [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(wxyz_to_xyzw([1, 2, 3, 4]), [2, 3, 4, 1])
    np.testing.assert_allclose(quat_mul(q, [1, 0, 0, 0]), q)
