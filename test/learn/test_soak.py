"""The soak benchmark: its world, its slopes, and a short run's bookkeeping (not its timing)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from loopgnn_ros.learn.bench.soak import SoakConfig, _body_pose, _texture, cylinder_view, slope


def test_slope_known_answer() -> None:
    assert slope([100.0, 200.0, 300.0], [10.0, 30.0, 50.0]) == pytest.approx(0.2)
    assert slope([100.0], [5.0]) == 0.0


def test_revisits_see_the_same_wall_from_nearby_and_neighbours_overlap() -> None:
    texture = _texture(0)
    views = [cylinder_view(texture, _body_pose(k, 60), 96) for k in (0, 1, 30, 60)]
    assert views[0].shape == (96, 96, 3) and views[0].dtype == np.uint8
    gap = np.linalg.norm(_body_pose(60, 60)[:3, 3] - _body_pose(0, 60)[:3, 3])
    assert 0.2 < gap < 0.6  # lap 2 passes the start 0.3 m aside, half a place later: a loop, not a copy

    def diff(a: np.ndarray, b: np.ndarray) -> float:
        return float(np.mean(np.abs(a.astype(np.int16) - b.astype(np.int16))))

    assert diff(views[0], views[3]) < diff(views[0], views[2])  # the revisit beats the far side


def test_config_is_checked() -> None:
    with pytest.raises(ValueError, match="keyframes"):
        SoakConfig(keyframes=0)
    with pytest.raises(ValueError, match="image_size"):
        SoakConfig(image_size=8)


@pytest.mark.ros
@pytest.mark.slow
def test_a_short_soak_keeps_its_books(ros_domain: int, tmp_path: Path) -> None:
    from loopgnn_ros.cli import main

    out = tmp_path / "soak.json"
    code = main(["bench", "--soak", "200", "--json", str(out), "--workdir", str(tmp_path / "maps")])
    assert code == 0
    soak = json.loads(out.read_text())["soak"]
    assert soak["keyframes"] == 200
    assert soak["processed"] + soak["dropped_keyframes"] + soak["skipped"] == 200
    assert soak["map_keyframes"] == soak["processed"] == soak["pose_graph_keyframes"]
    assert soak["loop_closures"] > 0 and soak["pose_graph_loops"] > 0  # lap 2 and 3 revisit lap 1
    assert [s["keyframes"] for s in soak["samples"]] == [100, 200]
    for key in ("rss_kb_per_keyframe", "latency_ms_per_1000_keyframes", "queue_depth_per_1000_keyframes"):
        assert np.isfinite(soak[key])
    assert all(s["rss_kb"] > 0 and s["pose_graph_rss_kb"] > 0 for s in soak["samples"])
    # the reduced graph: revisits hang from the places of lap 1, and the loops undo the odometry's drift
    assert soak["pose_graph_params"] == ["reduce_graph:=true", "loop_redundancy_hops:=2"]
    assert 0 < soak["pose_graph_variables"] < soak["pose_graph_keyframes"] / 2
    assert soak["pose_graph_poses"] == 200
    assert soak["pose_graph_ate_m"] < 0.5 * soak["odometry_ate_m"]
