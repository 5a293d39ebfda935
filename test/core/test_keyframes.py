import numpy as np
import pytest

from loopgnn_ros.core.geometry import make_pose
from loopgnn_ros.core.keyframes import KeyframeSelector, select_keyframes


def _straight(step_m: float, n: int) -> list[np.ndarray]:
    return [make_pose([i * step_m, 0.0, 0.0]) for i in range(n)]


def test_first_pose_is_keyframe_and_spacing_on_a_line() -> None:
    selector = KeyframeSelector(0.5)
    flags = [selector.offer(i * 100, pose) for i, pose in enumerate(_straight(0.1, 21))]
    assert flags[0]
    # 0.1 m steps: keyframes at 0.0, 0.5, 1.0, 1.5, 2.0 m (indices 0, 5, 10, 15, 20)
    assert [i for i, f in enumerate(flags) if f] == [0, 5, 10, 15, 20]
    assert selector.count == 5


def test_path_length_not_displacement() -> None:
    # Back and forth 0.2 m: displacement never exceeds 0.2 m but path length grows 0.2 m a step.
    poses = [make_pose([0.2 * (i % 2), 0.0, 0.0]) for i in range(8)]
    idx = select_keyframes(np.arange(8) * 10, poses, 0.5)
    # accumulated 0.2, 0.4, 0.6 -> keyframe at i=3; then 0.2, 0.4, 0.6 -> i=6
    assert idx.tolist() == [0, 3, 6]


def test_circle_spacing_matches_arc_length() -> None:
    radius, n = 5.0, 2000
    angles = np.linspace(0.0, 2 * np.pi, n)
    poses = [make_pose([radius * np.cos(a), radius * np.sin(a), 0.0]) for a in angles]
    idx = select_keyframes(np.arange(n), poses, 0.5)
    # circumference 31.4 m, steps of 0.0157 m: about 62 intervals of 0.5 m (+ the first pose)
    assert abs(len(idx) - (2 * np.pi * radius / 0.5 + 1)) <= 2
    arcs = np.diff(angles[idx]) * radius
    assert np.all(arcs >= 0.5 - 1e-9)
    assert np.all(arcs < 0.5 + 2 * radius * (angles[1] - angles[0]))


def test_distance_parameter() -> None:
    idx = select_keyframes(np.arange(31), _straight(0.1, 31), 1.0)
    assert idx.tolist() == [0, 10, 20, 30]


def test_rejects_non_finite_pose() -> None:
    selector = KeyframeSelector()
    bad = make_pose([np.nan, 0.0, 0.0])
    with pytest.raises(ValueError, match="finite"):
        selector.offer(0, bad)
    with pytest.raises(ValueError, match="4x4"):
        selector.offer(0, np.eye(3))


def test_rejects_non_monotonic_stamps_and_reset() -> None:
    selector = KeyframeSelector()
    assert selector.offer(10, np.eye(4))
    with pytest.raises(ValueError, match="increase"):
        selector.offer(10, make_pose([1.0, 0.0, 0.0]))
    with pytest.raises(ValueError, match="increase"):
        selector.offer(5, make_pose([1.0, 0.0, 0.0]))
    selector.reset()
    assert selector.offer(5, make_pose([1.0, 0.0, 0.0]))


def test_rejects_bad_distance() -> None:
    with pytest.raises(ValueError):
        KeyframeSelector(0.0)
    with pytest.raises(ValueError):
        KeyframeSelector(float("nan"))
