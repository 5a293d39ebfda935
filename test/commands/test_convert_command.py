"""``loopgnn convert nclt`` and ``loopgnn evaluate`` on a raw NCLT session (tiny fabricated TIFFs, CSVs)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import real_layouts as rl
from rosbags.highlevel import AnyReader

from loopgnn_ros.cli import main
from loopgnn_ros.data.nclt_raw import turned_intrinsics
from loopgnn_ros.data.sources import load_sequence


@pytest.fixture
def session(tmp_path: Path) -> Path:
    rl.write_nclt_session(tmp_path / "nclt")
    return tmp_path / "nclt"


def test_convert_writes_the_nclt_layout(
    session: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "converted"
    assert main(["convert", "nclt", str(session), "--camera", "5", "--scale", "0.5", "--out", str(out)]) == 0
    assert "convert 2012-01-22" in capsys.readouterr().err  # the progress bar
    with AnyReader([out]) as reader:
        assert reader.is2
        topics = {c.topic: c.msgtype for c in reader.connections}
        assert topics == {
            "/images/raw5": "sensor_msgs/msg/Image",
            "/images/raw5/camera_info": "sensor_msgs/msg/CameraInfo",
            "/odom": "nav_msgs/msg/Odometry",
            "/ground_truth": "nav_msgs/msg/Odometry",
            "/tf_static": "tf2_msgs/msg/TFMessage",
        }
        counts = {c.topic: c.msgcount for c in reader.connections}
        assert counts["/images/raw5"] == 60 and counts["/odom"] == counts["/ground_truth"] == 240
        conns = [c for c in reader.connections if c.topic in ("/images/raw5", "/images/raw5/camera_info")]
        images, infos = [], []
        for conn, stamp, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            assert msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec == stamp
            (images if conn.topic == "/images/raw5" else infos).append(msg)
    first = images[0]
    assert (first.encoding, first.header.frame_id, first.width, first.height) == ("bgr8", "camera", 24, 32)
    k = turned_intrinsics(rl.K_RAW, rl.RAW_W, rl.RAW_H).scaled(24, 32)
    assert np.allclose(
        np.asarray(infos[0].k).reshape(3, 3)[[0, 1, 0, 1], [0, 1, 2, 2]], [k.fx, k.fy, k.cx, k.cy]
    )
    # the bag reads as the session does: the same keyframes, ground truth and loops
    bag, raw_seq = load_sequence(out), load_sequence(session)
    assert bag.dataset == raw_seq.dataset == "nclt"
    assert np.array_equal(bag.stamps_ns, raw_seq.stamps_ns)
    assert bag.gt_poses is not None and raw_seq.gt_poses is not None
    np.testing.assert_allclose(bag.gt_poses, raw_seq.gt_poses, atol=1e-6)
    assert np.array_equal(bag.labels(), raw_seq.labels())


def test_convert_refuses_an_existing_bag_and_a_bad_scale(session: Path, tmp_path: Path) -> None:
    out = tmp_path / "b.bag"
    assert main(["convert", "nclt", str(session), "--out", str(out), "--no-progress"]) == 0
    with AnyReader([out]) as reader:
        assert not reader.is2 and {c.topic for c in reader.connections} >= {"/images/raw5", "/odom"}
    assert main(["convert", "nclt", str(session), "--out", str(out), "--no-progress"]) == 2
    assert main(["convert", "nclt", str(session), "--out", str(tmp_path / "c"), "--scale", "2"]) == 2


@pytest.mark.slow
def test_train_reads_a_raw_session(session: Path, tmp_path: Path) -> None:
    from loopgnn_ros.core.model import load_scorer

    out = tmp_path / "m.pt"
    args = ["train", str(session), "--val", str(session), "--camera", "5", "--epochs", "1", "--depth", "1"]
    args += ["--exclude-recent", "2", "--min-neighbours", "5", "--freeze-netvlad", "--no-progress"]
    assert main([*args, "--cache-dir", str(tmp_path / "cache"), "--out", str(out)]) == 0
    assert load_scorer(out).info.meta["train_sequences"] == ["2012-01-22"]
