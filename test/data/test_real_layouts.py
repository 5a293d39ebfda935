"""The layouts of real data, fabricated tiny: nclt2ros ROS 1 bags, TD2 ROS 1 bags, released keyframe folders.

Each test reads the fabricated input through rosbags' AnyReader (or the folder) and fails when the dataset
configs drift from the documented layout (README "Datasets").
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
import real_layouts as rl
from rosbags.highlevel import AnyReader

from loopgnn_ros.core.image import prepare_image
from loopgnn_ros.data.bags import BagKeyframeReader
from loopgnn_ros.data.datasets import load_dataset_config
from loopgnn_ros.data.sources import load_sequence


def _first(reader: Any, topic: str) -> Any:
    conn = next(c for c in reader.connections if c.topic == topic)
    _, stamp, raw = next(reader.messages(connections=[conn]))
    return stamp, reader.deserialize(raw, conn.msgtype)


def test_nclt_ros1_config_is_the_nclt2ros_layout(tmp_path: Path) -> None:
    bag = tmp_path / "2012-01-22.bag"
    d = rl.write_nclt2ros_bag(bag)
    config = load_dataset_config("nclt")
    with AnyReader([bag]) as reader:
        assert not reader.is2
        assert {c.topic: c.msgtype for c in reader.connections} == rl.NCLT2ROS_TOPICS
        _, image = _first(reader, config.topics.image)
        assert (image.encoding, image.header.frame_id, image.header.stamp.sec) == ("bgr8", "camera", 0)
        assert (image.width, image.height) == (rl.RAW_H, rl.RAW_W)  # upright: portrait like 1232 x 1616
        assert config.encoding == image.encoding and config.height > config.width
        _, odom = _first(reader, config.topics.odometry)
        assert (odom.header.frame_id, odom.child_frame_id) == ("odom_link", "base_link")
        _, gt = _first(reader, config.topics.ground_truth)
        assert gt.header.frame_id == "ground_truth_link"
    assert config.topics.camera_info not in rl.NCLT2ROS_TOPICS and config.intrinsics_source == "config"

    reader = BagKeyframeReader(bag)  # detected from the topics
    assert reader.config.name == "nclt"
    assert len(list(reader.records())) == 60 and reader.stats.zero_stamps == 60
    seq = load_sequence(bag)
    assert seq.stamps_ns.tolist() == [int(u) * 1000 for u in d.utimes[::4]]  # zero stamps -> bag time
    np.testing.assert_allclose(seq.poses[5], rl.flu_pose(d.odom[20]), atol=1e-6)  # nclt2ros /odom is FLU
    labels = seq.labels()  # nclt2ros ground truth: ENU position, unconverted orientation; loops still right
    assert labels[3, 33] and not labels[3, 18]
    np.testing.assert_array_equal(seq.image(4), prepare_image(rl.upright_view(4), 512, 512))


def test_td2_config_is_the_td2_layout(tmp_path: Path) -> None:
    bag = tmp_path / "figure_8.bag"
    d = rl.write_td2_bag(bag)
    config = load_dataset_config("td2")
    topics = config.topics
    assert {topics.image, topics.camera_info, topics.odometry, topics.ground_truth} == set(rl.TD2_TOPICS)
    assert (config.bag_format, config.encoding, config.width, config.height) == ("ros1", "bgr8", 1024, 544)
    assert config.valid_rows == 464  # hood rows blanked, as the reference cuts below 464
    with AnyReader([bag]) as reader:
        assert not reader.is2
        assert {c.topic: c.msgtype for c in reader.connections} == rl.TD2_TOPICS
        _, image = _first(reader, topics.image)
        assert (image.encoding, image.header.frame_id) == (config.encoding, rl.TD2_CAMERA_FRAME)
        _, info = _first(reader, topics.camera_info)
        assert info.header.frame_id == rl.TD2_CAMERA_FRAME
    seq = load_sequence(bag)
    assert seq.dataset == "td2" and len(seq) == 60 and seq.gt_poses is not None
    assert seq.intrinsics == config.prepared_intrinsics
    assert seq.stamps_ns.tolist() == [int(u) * 1000 for u in d.utimes[::4]]
    image = seq.image(2)
    assert image.shape == (512, 512, 3) and not image[round(464 / 544 * 512) + 1 :].any()  # hood blanked


def test_released_nclt_keyframe_folder(tmp_path: Path) -> None:
    folder = tmp_path / "nclt" / "test" / "2012-02-12"
    poses = rl.write_released_nclt_keyframes(folder)
    names = sorted(p.name for p in folder.iterdir())
    assert names[:3] == ["000000_cam5.png", "000000_gt_abs_pose.npy", "000000_gt_pose.npy"]
    seq = load_sequence(folder)
    assert seq.dataset == "nclt" and seq.name == "2012-02-12" and len(seq) == 60
    flip = np.diag([1.0, -1.0, -1.0, 1.0])
    assert seq.gt_poses is not None
    np.testing.assert_allclose(seq.gt_poses[9], flip @ poses[9] @ flip, atol=1e-12)  # NED -> FLU
    np.testing.assert_allclose(seq.poses[9], flip @ np.linalg.inv(poses[0]) @ poses[9] @ flip, atol=1e-12)
    assert seq.intrinsics == load_dataset_config("nclt").prepared_intrinsics
    assert seq.labels()[3, 33] and not seq.labels()[3, 18]


def test_readers_agree_on_one_drive(tmp_path: Path) -> None:
    """The raw session, its nclt2ros bag and its released folder give one sequence of keyframes and loops."""
    rl.write_nclt_session(tmp_path / "raw")
    rl.write_nclt2ros_bag(tmp_path / "drive.bag")
    rl.write_released_nclt_keyframes(tmp_path / "kf")
    raw, bag, kf = (load_sequence(tmp_path / p) for p in ("raw", "drive.bag", "kf"))
    assert np.array_equal(raw.stamps_ns, bag.stamps_ns)
    assert np.array_equal(raw.labels(), bag.labels()) and np.array_equal(raw.labels(), kf.labels())
    np.testing.assert_allclose(raw.poses, bag.poses, atol=1e-6)
    assert raw.intrinsics.width == bag.intrinsics.width == 512


@pytest.mark.parametrize("name", ["td2", "nclt"])
def test_detection_never_confuses_the_layouts(tmp_path: Path, name: str) -> None:
    from loopgnn_ros.data.bags import detect_dataset

    topics = rl.TD2_TOPICS if name == "td2" else rl.NCLT2ROS_TOPICS
    assert detect_dataset(topics).name == name


def test_synthetic_nclt_writes_the_real_layout(tmp_path: Path) -> None:
    """The synthetic nclt preset: the topics, types, encoding, orientation and frame ids of real NCLT bags."""
    from loopgnn_ros.data.synth.bagwriter import SYNTH_INFO_TOPIC, write_synth_bag
    from loopgnn_ros.data.synth.generator import make_sequence

    report = write_synth_bag(make_sequence("nclt", seed=0, n_frames=3), tmp_path / "synth", progress=False)
    rl.write_nclt_session(tmp_path / "raw", frames=3)
    from loopgnn_ros.cli import main

    assert (
        main(["convert", "nclt", str(tmp_path / "raw"), "--out", str(tmp_path / "conv"), "--no-progress"])
        == 0
    )
    layouts = []
    for bag in (report.path, tmp_path / "conv"):
        with AnyReader([bag]) as reader:
            topics = {
                c.topic: c.msgtype
                for c in reader.connections
                if c.topic not in (SYNTH_INFO_TOPIC, "/tf_static")
            }
            _, image = _first(reader, "/images/raw5")
            _, odom = _first(reader, "/odom")
            _, gt = _first(reader, "/ground_truth")
            layouts.append(
                (
                    topics,
                    image.encoding,
                    image.header.frame_id,
                    image.height > image.width,
                    odom.header.frame_id,
                    odom.child_frame_id,
                    gt.header.frame_id,
                )
            )
    assert layouts[0] == layouts[1]
    assert {t: m for t, m in layouts[0][0].items() if t != "/images/raw5/camera_info"} == {
        t: m for t, m in rl.NCLT2ROS_TOPICS.items() if not t.startswith("/tf")
    }
    assert layouts[0][1:] == ("bgr8", "camera", True, "odom_link", "base_link", "ground_truth_link")
