from pathlib import Path

import numpy as np
import pytest

from loopgnn_ros.core.image import prepare_image
from loopgnn_ros.core.types import StampedPose
from loopgnn_ros.data.bags import (
    BagError,
    BagKeyframeReader,
    bag_topics,
    detect_dataset,
    load_bag_sequence,
)
from loopgnn_ros.data.datasets import load_dataset_config
from loopgnn_ros.data.labels import is_loop, loop_label_matrix, loop_pairs
from loopgnn_ros.data.sources import SourceSpec, load_sequence
from loopgnn_ros.data.synth.bagwriter import GT_OFFSET_NS, ODOM_OFFSET_NS, SYNTH_INFO_TOPIC, write_synth_bag
from loopgnn_ros.data.writer import BagWriter, bag_format_for
from msg_adapters import TypestoreFactory, array_to_compressed_msg, stamped_pose_to_odometry

pytestmark = pytest.mark.slow

TD2 = load_dataset_config("td2")
NCLT = load_dataset_config("nclt")


def _path_lengths(poses: np.ndarray) -> np.ndarray:
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1))])


def test_td2_bag_topics_types_and_counts(td2_bag) -> None:
    assert td2_bag.path.suffix == ".bag" and td2_bag.format == "ros1"
    topics = bag_topics(td2_bag.path)
    assert topics == {
        TD2.topics.image: "sensor_msgs/msg/Image",
        TD2.topics.camera_info: "sensor_msgs/msg/CameraInfo",
        TD2.topics.odometry: "nav_msgs/msg/Odometry",
        TD2.topics.ground_truth: "nav_msgs/msg/Odometry",
        SYNTH_INFO_TOPIC: "std_msgs/msg/String",  # the generator settings, once
    }
    n = td2_bag.frames
    assert td2_bag.message_counts == {
        TD2.topics.image: n,
        TD2.topics.camera_info: n,
        TD2.topics.odometry: 2 * n - 1,
        TD2.topics.ground_truth: 2 * n - 1,
        SYNTH_INFO_TOPIC: 1,
    }
    assert detect_dataset(topics).name == "td2"
    assert td2_bag.duration_s == pytest.approx((n - 1) / TD2.frame_rate_hz, abs=1e-6)


def test_td2_bag_raw_messages(td2_bag) -> None:
    from rosbags.highlevel import AnyReader

    first_image = td2_bag.sequence.first_image
    with AnyReader([td2_bag.path]) as reader:
        assert not reader.is2
        conns = {c.topic: c for c in reader.connections}
        image_conn = conns[TD2.topics.image]
        _, _, raw = next(reader.messages(connections=[image_conn]))
        image = reader.deserialize(raw, image_conn.msgtype)
        assert (image.encoding, image.width, image.height, image.step) == ("bgr8", 1024, 544, 3072)
        bgr = image.data.reshape(544, 1024, 3)
        assert np.array_equal(bgr[:, :, ::-1], first_image)
        info_conn = conns[TD2.topics.camera_info]
        _, _, raw = next(reader.messages(connections=[info_conn]))
        info = reader.deserialize(raw, info_conn.msgtype)
        assert np.allclose(info.K, TD2.intrinsics.matrix.reshape(-1))
        assert np.allclose(info.D, 0.0) and info.P[0] == pytest.approx(TD2.intrinsics.fx)
        odom_conn = conns[TD2.topics.odometry]
        _, _, raw = next(reader.messages(connections=[odom_conn]))
        odom = reader.deserialize(raw, odom_conn.msgtype)
        assert (odom.header.frame_id, odom.child_frame_id) == ("odom", "base_link")
        assert np.all(np.diag(odom.pose.covariance.reshape(6, 6)) > 0)
        gt_conn = conns[TD2.topics.ground_truth]
        _, _, raw = next(reader.messages(connections=[gt_conn]))
        assert reader.deserialize(raw, gt_conn.msgtype).header.frame_id == "world"


def test_td2_pairing_is_nearest_not_identical(td2_bag) -> None:
    reader = BagKeyframeReader(td2_bag.path)
    frames = list(reader.frames())
    assert len(frames) == td2_bag.frames
    assert reader.stats.pairing.matched == td2_bag.frames and reader.stats.pairing.dropped == 0
    for frame in frames:
        assert isinstance(frame.odometry, StampedPose) and isinstance(frame.ground_truth, StampedPose)
        assert frame.odometry.stamp_ns - frame.stamp_ns == ODOM_OFFSET_NS
        assert frame.ground_truth.stamp_ns - frame.stamp_ns == GT_OFFSET_NS
    # a tolerance tighter than the offsets pairs nothing
    strict = BagKeyframeReader(td2_bag.path, tolerance_ns=ODOM_OFFSET_NS - 1)
    assert list(strict.frames()) == []
    assert strict.stats.pairing.unmatched == td2_bag.frames


def test_td2_keyframes_intrinsics_images_and_labels(td2_bag) -> None:
    seq = load_bag_sequence(td2_bag.path)
    assert seq.dataset == "td2" and seq.name == td2_bag.path.stem
    assert seq.intrinsics == TD2.prepared_intrinsics
    assert np.array_equal(seq.body_t_camera, TD2.body_t_camera)
    assert np.array_equal(seq.stamps_ns, td2_bag.keyframe_stamps_ns)
    assert len(seq) == td2_bag.keyframes >= 5
    assert [k.id for k in seq.keyframes] == list(range(len(seq)))
    # first frame is a keyframe; its image is the generator's frame prepared (hood blanked, 512x512)
    recorded = td2_bag.sequence
    assert seq.keyframes[0].stamp_ns == recorded.stamps[0]
    expected = prepare_image(recorded.first_image, 512, 512, TD2.valid_rows)
    assert np.array_equal(seq.image(0), expected)
    assert seq.image(0).shape == (512, 512, 3) and not seq.image(0)[440:].any()
    # keyframe spacing: >= 0.5 m of odometry path, less than 0.5 m + one step
    by_stamp = {s: i for i, s in enumerate(recorded.stamps)}
    reader = BagKeyframeReader(td2_bag.path)
    odom = np.stack([f.odometry.pose for f in reader.frames()])
    path = _path_lengths(odom)
    idx = np.array([by_stamp[s] for s in seq.stamps_ns])
    gaps = np.diff(path[idx])
    step = np.max(np.diff(path))
    assert np.all(gaps >= 0.5 - 1e-9) and np.all(gaps < 0.5 + step + 1e-9)
    assert np.allclose(seq.poses, odom[idx])
    # ground truth is the generator's, up to the 2 ms stamp offset
    gt_exact = np.stack([recorded.gt[i] for i in idx])
    assert seq.gt_poses is not None
    assert np.max(np.abs(seq.gt_poses[:, :3, 3] - gt_exact[:, :3, 3])) < 0.05
    labels = loop_label_matrix(seq.gt_poses)
    assert len(loop_pairs(labels)) == td2_bag.loop_pairs
    for i, j in loop_pairs(labels)[:20]:
        assert is_loop(seq.gt_poses[i], seq.gt_poses[j])


def test_nclt_ros2_sqlite3_round_trip(nclt_bag) -> None:
    assert nclt_bag.format == "ros2-sqlite3"
    assert (nclt_bag.path / "metadata.yaml").is_file() and list(nclt_bag.path.glob("*.db3"))
    topics = bag_topics(nclt_bag.path)
    assert topics == {  # the layout of real NCLT bags (nclt2ros' topics; camera_info as `loopgnn convert`)
        "/images/raw5": "sensor_msgs/msg/Image",
        "/images/raw5/camera_info": "sensor_msgs/msg/CameraInfo",
        "/odom": "nav_msgs/msg/Odometry",
        "/ground_truth": "nav_msgs/msg/Odometry",
        SYNTH_INFO_TOPIC: "std_msgs/msg/String",
    }
    seq = load_sequence(nclt_bag.path)
    assert seq.dataset == "nclt" and seq.intrinsics == NCLT.prepared_intrinsics
    assert np.array_equal(seq.stamps_ns, nclt_bag.keyframe_stamps_ns)
    assert np.array_equal(seq.image(0), prepare_image(nclt_bag.sequence.first_image, 512, 512))
    # the storage file alone reads the same
    db3 = next(nclt_bag.path.glob("*.db3"))
    assert np.array_equal(load_sequence(db3, SourceSpec(dataset="nclt")).stamps_ns, seq.stamps_ns)


def test_nclt_ros2_mcap_and_ros1_round_trips(tmp_path: Path, nclt_sequence, nclt_bag) -> None:
    mcap_report = write_synth_bag(nclt_sequence, tmp_path / "bag.mcap", progress=False)
    assert mcap_report.format == "ros2-mcap" and mcap_report.path == tmp_path / "bag"
    mcap = next(mcap_report.path.glob("*.mcap"))
    seq_dir = load_sequence(mcap_report.path)
    seq_file = load_sequence(mcap)
    reference = load_sequence(nclt_bag.path)
    assert len(seq_dir) == mcap_report.keyframes == len(seq_file) == len(reference)
    assert np.array_equal(seq_dir.stamps_ns, reference.stamps_ns)
    assert np.allclose(seq_file.gt_poses, reference.gt_poses)
    assert np.array_equal(seq_dir.image(2), reference.image(2))
    ros1 = write_synth_bag(nclt_sequence, tmp_path / "nclt", progress=False, fmt="ros1")
    assert ros1.path == tmp_path / "nclt.bag" and ros1.format == "ros1"
    seq1 = load_sequence(ros1.path)
    assert seq1.dataset == "nclt"
    assert np.array_equal(seq1.stamps_ns, reference.stamps_ns)
    assert np.allclose(seq1.poses, reference.poses)
    assert np.array_equal(seq1.image(1), reference.image(1))


def test_bag_format_for() -> None:
    assert bag_format_for(Path("a.bag"), None, NCLT) == ("ros1", Path("a.bag"))
    assert bag_format_for(Path("a"), None, TD2) == ("ros1", Path("a.bag"))
    assert bag_format_for(Path("a"), None, NCLT) == ("ros2-sqlite3", Path("a"))
    assert bag_format_for(Path("a.mcap"), None, NCLT) == ("ros2-mcap", Path("a"))
    with pytest.raises(BagError, match="contradicts"):
        bag_format_for(Path("a.bag"), "ros2-mcap", TD2)


def _pose_bag(path: Path, fmt: str, topics: dict[str, str], n: int = 30) -> Path:
    """Write a small bag: 10 Hz, 0.2 m per frame along x, with the given topics."""
    with BagWriter(path, fmt) as writer:
        factory = TypestoreFactory(writer.typestore)
        for topic, msgtype in topics.items():
            writer.add_topic(topic, msgtype)
        for k in range(n):
            stamp = 1_000_000_000 + k * 100_000_000
            pose = np.eye(4)
            pose[0, 3] = 0.2 * k
            for topic, msgtype in topics.items():
                if msgtype.endswith("Odometry"):
                    msg = stamped_pose_to_odometry(StampedPose(stamp + 1_000_000, pose), factory=factory)
                    writer.write(topic, stamp + 1_000_000, msg)
                elif msgtype.endswith("CompressedImage"):
                    image = np.full((544, 1024, 3), k, dtype=np.uint8)
                    writer.write(
                        topic, stamp, array_to_compressed_msg(image, stamp_ns=stamp, factory=factory)
                    )
    return path


def test_missing_image_topic_is_a_clear_error(tmp_path: Path) -> None:
    bag = _pose_bag(tmp_path / "poses.bag", "ros1", {TD2.topics.odometry: "nav_msgs/msg/Odometry"})
    with pytest.raises(BagError, match=r"no image topic '/multisense/left/image_rect_color'.*filtered_odom"):
        load_sequence(bag, SourceSpec(dataset="td2"))
    with pytest.raises(BagError, match="cannot tell the dataset"):
        load_sequence(bag)


def test_missing_pose_topics_is_a_clear_error(tmp_path: Path) -> None:
    topic = TD2.topics.image + "/compressed"
    bag = _pose_bag(tmp_path / "images.bag", "ros1", {topic: "sensor_msgs/msg/CompressedImage"})
    with pytest.raises(BagError, match="neither the odometry topic"):
        load_sequence(bag, SourceSpec(dataset="td2"))


def test_compressed_images_and_ground_truth_only(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    topics = {
        TD2.topics.image + "/compressed": "sensor_msgs/msg/CompressedImage",
        TD2.topics.ground_truth: "nav_msgs/msg/Odometry",
    }
    bag = _pose_bag(tmp_path / "gt_only", "ros2-sqlite3", topics)
    seq = load_sequence(bag)
    assert "no odometry topic" in caplog.text
    assert seq.dataset == "td2"
    # 0.2 m per frame: keyframes every third frame (0.6 m)
    assert len(seq) == 10
    assert np.allclose(seq.poses[:, 0, 3], np.arange(0, 30, 3) * 0.2)
    assert seq.gt_poses is not None and np.allclose(seq.gt_poses, seq.poses)
    assert seq.image(1)[:400].min() == 3 and seq.image(1)[440:].max() == 0
    assert seq.intrinsics == TD2.prepared_intrinsics  # no camera_info: the config's


def test_wrong_topic_type_and_missing_bag(tmp_path: Path) -> None:
    bag = _pose_bag(tmp_path / "wrong.bag", "ros1", {NCLT.topics.image: "nav_msgs/msg/Odometry"})
    with pytest.raises(BagError):
        load_sequence(bag, SourceSpec(dataset="nclt"))
    with pytest.raises(FileNotFoundError):
        load_sequence(tmp_path / "absent.bag")
