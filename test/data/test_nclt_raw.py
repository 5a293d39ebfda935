"""Raw NCLT sessions: undistortion, the clockwise turn, NCLT's pose convention, calibration, keyframes."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import real_layouts as rl

from loopgnn_ros.core.image import prepare_image
from loopgnn_ros.data.datasets import load_dataset_config
from loopgnn_ros.data.nclt_raw import (
    NcltError,
    NcltSession,
    read_undistort_map,
    turn_clockwise,
    turned_intrinsics,
)
from loopgnn_ros.data.sources import SourceSpec, load_sequence


def test_undistort_map_known_answer(tmp_path: Path) -> None:
    path = tmp_path / "U2D_Cam5_4X3.txt"
    path.write_text("\n".join(rl.flip_map_lines(4, 3)) + "\n")
    undistort = read_undistort_map(path)
    image = np.arange(12, dtype=np.uint8).reshape(3, 4)
    assert undistort.size == (4, 3)
    assert np.array_equal(undistort.apply(image), image[:, ::-1])
    with pytest.raises(NcltError, match="4x3"):
        undistort.apply(np.zeros((4, 4), dtype=np.uint8))


def test_turn_and_its_intrinsics() -> None:
    image = np.zeros((3, 4), dtype=np.uint8)
    image[0, 0] = 1  # top left of the sideways frame ends top right when turned clockwise
    turned = turn_clockwise(image)
    assert turned.shape == (4, 3) and turned[0, 2] == 1
    intr = turned_intrinsics([[10.0, 0, 2.5], [0, 12.0, 0.5], [0, 0, 1]], 4, 3)
    assert (intr.fx, intr.fy, intr.cx, intr.cy, intr.width, intr.height) == (12.0, 10.0, 1.5, 2.5, 3, 4)
    # a point projects to the turned pixel of its raw pixel: raw (u, v) -> turned (H - 1 - v, u)
    x, y = 0.3, -0.2  # normalised raw camera coordinates; the turned camera sees (-y, x)
    u, v = 10.0 * x + 2.5, 12.0 * y + 0.5
    assert (intr.fx * -y + intr.cx, intr.fy * x + intr.cy) == pytest.approx((3 - 1 - v, u))


def test_session_reads_like_the_converters(tmp_path: Path) -> None:
    d = rl.write_nclt_session(tmp_path / "nclt")
    seq = load_sequence(tmp_path / "nclt")
    config = load_dataset_config("nclt")
    assert seq.name == rl.DATE and seq.dataset == "nclt" and len(seq) == 60  # 0.63 m per frame
    assert seq.stamps_ns[0] == rl.T0_US * 1000 and np.all(np.diff(seq.stamps_ns) == 200_000_000)
    # poses: NCLT's NED / FRD rows turned to FLU; the keyframe pose is the odometry, gt the ground truth
    assert seq.gt_poses is not None
    np.testing.assert_allclose(seq.gt_poses[5], rl.flu_pose(d.gt[20]), atol=1e-9)
    np.testing.assert_allclose(seq.poses[5], rl.flu_pose(d.odom[20]), atol=1e-9)
    assert seq.gt_poses[5][2, 2] == pytest.approx(1.0)  # level drive: z up in the FLU frames
    # K_cam5.csv turned with the image, then scaled to the prepared size
    k = turned_intrinsics(rl.K_RAW, rl.RAW_W, rl.RAW_H).scaled(512, 512)
    assert seq.intrinsics == k
    # x_lb3_c5.csv composed with NCLT's body -> lb3 and the turn: the config's extrinsic
    np.testing.assert_allclose(seq.body_t_camera, config.body_t_camera, atol=2e-4)
    # undistorted (the fabricated map mirrors), turned upright, prepared
    np.testing.assert_array_equal(seq.image(7), prepare_image(rl.upright_view(7), 512, 512))
    assert seq.labels()[3, 33] and not seq.labels()[3, 18]  # same place a lap later; the far side


def test_session_without_cam_params_uses_the_config(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    rl.write_nclt_session(tmp_path / "nclt", frames=8, cam_params=False)
    with caplog.at_level("WARNING"):
        session = NcltSession(tmp_path / "nclt")
    assert "distorted" in caplog.text
    config = load_dataset_config("nclt")
    assert session.raw_intrinsics == config.intrinsics.scaled(rl.RAW_H, rl.RAW_W)
    np.testing.assert_array_equal(session.body_t_camera, config.body_t_camera)
    raw = rl.sideways(rl.upright_view(2))[:, ::-1]  # stays mirrored: no map
    np.testing.assert_array_equal(session.upright(session.image_paths[2]), turn_clockwise(raw))


def test_session_spacing_follows_the_dataset_config(tmp_path: Path) -> None:
    rl.write_nclt_session(tmp_path / "nclt", frames=20)
    # chords per frame: 0.627 m of ground truth, 0.646 m of (3 % long) odometry; spacing 1.27 m
    on_odom = load_sequence(tmp_path / "nclt", SourceSpec(keyframe_distance_m=1.27))
    assert len(on_odom) == 10  # the config spaces on odometry (as the node): two frames are 1.292 m
    gt_yaml = tmp_path / "gt.yaml"
    text = (Path(__file__).parents[2] / "config" / "datasets" / "nclt.yaml").read_text()
    gt_yaml.write_text(text.replace("keyframe_poses: odometry", "keyframe_poses: ground_truth"))
    on_gt = load_sequence(tmp_path / "nclt", SourceSpec(dataset=str(gt_yaml), keyframe_distance_m=1.27))
    assert len(on_gt) == 7  # as the released keyframes: two frames of ground truth are 1.254 m, every third


def test_session_errors_name_what_is_missing(tmp_path: Path) -> None:
    rl.write_nclt_session(tmp_path / "two", frames=4, dates=(rl.DATE, "2012-02-02"), cam_params=False)
    with pytest.raises(NcltError, match="--date"):
        NcltSession(tmp_path / "two")
    assert NcltSession(tmp_path / "two", date="2012-02-02").name == "2012-02-02"
    with pytest.raises(NcltError, match="K_cam2"):
        (tmp_path / "two" / "images" / rl.DATE / "lb3" / "Cam5").rename(
            tmp_path / "two" / "images" / rl.DATE / "lb3" / "Cam2"
        )
        NcltSession(tmp_path / "two", date=rl.DATE, camera=2)
    with pytest.raises(NcltError, match="camera must be 0-5"):
        NcltSession(tmp_path / "two", date=rl.DATE, camera=7)


def test_frames_outside_the_ground_truth_are_skipped(tmp_path: Path) -> None:
    rl.write_nclt_session(tmp_path / "nclt", frames=12)
    csv = tmp_path / "nclt" / "ground_truth" / f"groundtruth_{rl.DATE}.csv"
    lines = csv.read_text().splitlines()
    csv.write_text("\n".join(lines[:1] + lines[1 + 4 * 3 :]) + "\n")  # ground truth starts at frame 3
    seq = load_sequence(tmp_path / "nclt")
    assert len(seq) == 9 and seq.gt_poses is not None
    assert seq.stamps_ns[0] == (rl.T0_US + 3 * rl.PERIOD_US) * 1000
