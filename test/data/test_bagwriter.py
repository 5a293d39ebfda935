import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from loopgnn_ros.core.geometry import make_pose
from loopgnn_ros.data.synth.bagwriter import _interpolate


def test_pose_interpolation_matches_scipy_slerp() -> None:
    rng = np.random.default_rng(0)
    for _ in range(50):
        rot = Rotation.random(2, random_state=int(rng.integers(1_000_000)))
        a = make_pose(rng.normal(size=3), rot[0].as_matrix())
        b = make_pose(rng.normal(size=3), rot[1].as_matrix())
        f = float(rng.uniform())
        expected = Slerp([0.0, 1.0], rot)([f]).as_matrix()[0]
        got = _interpolate(a, b, f)
        assert np.allclose(got[:3, :3], expected, atol=1e-9)
        assert np.allclose(got[:3, 3], (1 - f) * a[:3, 3] + f * b[:3, 3])
    same = make_pose([1.0, 2.0, 3.0], Rotation.from_euler("z", 0.3).as_matrix())
    assert np.allclose(_interpolate(same, same, 0.4), same)
