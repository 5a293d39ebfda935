"""Bad input: a clear error at start-up, or a logged, counted skip at run time with nothing stored lost."""

from __future__ import annotations

import hashlib
import os
import sqlite3
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hardening_io import (
    DETECTOR_CODE,
    REPO,
    DetectorIo,
    circle_pose,
    detector_params,
    fit_vocabulary,
    lap_column,
    panorama,
    view,
)

from loopgnn_ros.core.types import Features, Keyframe

STEPS = 16


@pytest.fixture(scope="module")
def pano() -> np.ndarray:
    return panorama(seed=5)


@pytest.fixture(scope="module")
def vocabulary(tmp_path_factory: pytest.TempPathFactory, pano: np.ndarray) -> Path:
    return fit_vocabulary(tmp_path_factory.mktemp("vocab") / "vlad_xfeat.npz", pano)


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


# ----------------------------------------------------------------------------- files at start-up
def test_truncated_and_foreign_vocabularies_are_refused(tmp_path: Path, vocabulary: Path) -> None:
    from loopgnn_ros.core.vlad import VladVocabulary

    assert VladVocabulary.load(vocabulary).n_clusters == 8
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(vocabulary.read_bytes()[: vocabulary.stat().st_size // 2])
    foreign = tmp_path / "foreign.npz"
    np.savez(foreign, weights=np.zeros((3, 3), np.float32))
    text = tmp_path / "text.npz"
    text.write_text("not an archive")
    for bad in (truncated, foreign, text):
        with pytest.raises(ValueError, match=str(bad.name)):
            VladVocabulary.load(bad)


def test_truncated_and_foreign_checkpoints_are_refused(tmp_path: Path) -> None:
    import torch

    from loopgnn_ros.core.model.checkpoint import CheckpointError, save_checkpoint
    from loopgnn_ros.core.model.loopgnn import LoopGNN, ModelConfig
    from loopgnn_ros.core.scoring import create_scorer

    good = tmp_path / "good.pt"
    save_checkpoint(good, LoopGNN(ModelConfig(n_clusters=4, node_dim=16, edge_dim=4, depth=1, heads=2)))
    assert create_scorer("loopgnn", good).name == "loopgnn"
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(good.read_bytes()[:1000])
    foreign = tmp_path / "foreign.pt"
    torch.save({"fc.weight": torch.zeros(3, 3)}, foreign)
    text = tmp_path / "text.pt"
    text.write_text("hello")
    for bad in (truncated, foreign, text):
        # an explicitly named checkpoint that cannot be read is an error, never a silent fallback
        with pytest.raises(CheckpointError, match=bad.name):
            create_scorer("loopgnn", bad)


def _small_map(path: Path, n: int = 3) -> None:
    from loopgnn_ros.core.store import MapMetadata, MapStore

    rng = np.random.default_rng(0)
    with MapStore(path, MapMetadata("xfeat", "sha", 64)) as store:
        for i in range(n):
            feats = Features(
                rng.random((10, 2), dtype=np.float32),
                rng.random((10, 64), dtype=np.float32),
                np.ones(10, np.float32),
                (64, 64),
            )
            store.add(Keyframe(i, 1000 + i), feats, rng.random(512, dtype=np.float32))


def test_corrupt_truncated_and_foreign_maps_are_refused_untouched(tmp_path: Path) -> None:
    from loopgnn_ros.core.store import MapStore, MapStoreError

    good = tmp_path / "good.db"
    _small_map(good)
    with MapStore(good) as store:
        assert len(store) == 3
    header = tmp_path / "header.db"
    data = bytearray(good.read_bytes())
    data[:16] = b"definitely not!!"
    header.write_bytes(bytes(data))
    truncated = tmp_path / "truncated.db"
    truncated.write_bytes(good.read_bytes()[: good.stat().st_size // 3])
    garbled = tmp_path / "garbled.db"
    data = bytearray(good.read_bytes())
    data[4096:8192] = bytes(np.random.default_rng(1).integers(0, 256, 4096, dtype=np.uint8))
    garbled.write_bytes(bytes(data))
    foreign = tmp_path / "foreign.db"
    with sqlite3.connect(foreign) as conn:
        conn.execute("CREATE TABLE songs (title TEXT)")
        conn.execute("INSERT INTO songs VALUES (?)", ("la",))
    conn.close()
    for bad in (header, truncated, garbled, foreign):
        before = _sha(bad)
        with pytest.raises(MapStoreError, match=r"map_path|integrity|corrupt|not a"):
            MapStore(bad)
        assert _sha(bad) == before, f"{bad.name} was modified by the failed open"
    with MapStore(good) as store:  # the good map is still whole
        assert [kf.id for kf in store.keyframes()] == [0, 1, 2]


def test_detector_refuses_stamps_going_back_without_touching_the_map(tmp_path: Path) -> None:
    from loopgnn_ros.core.detector import DetectorConfig, LoopDetector
    from loopgnn_ros.core.scoring import VladScorer
    from loopgnn_ros.core.types import CameraIntrinsics
    from loopgnn_ros.core.vlad import VladVocabulary

    rng = np.random.default_rng(0)
    descs = rng.standard_normal((300, 64)).astype(np.float32)
    descs /= np.linalg.norm(descs, axis=1, keepdims=True)
    vocab = VladVocabulary.fit([descs], n_clusters=4, metric="cosine", extractor="xfeat")
    intr = CameraIntrinsics(100.0, 100.0, 32.0, 32.0, 64, 64)
    det = LoopDetector(DetectorConfig(), intr, None, vocab, VladScorer())
    feats = Features(
        rng.random((50, 2), dtype=np.float32) * 60, descs[:50], np.ones(50, np.float32), (64, 64)
    )
    det.process_features(Keyframe(0, 2_000), feats)
    for bad in (Keyframe(1, 1_000), Keyframe(0, 3_000)):  # older stamp, reused id
        with pytest.raises(ValueError, match=r"stamp|id"):
            det.process_features(bad, feats)
    assert len(det) == 1 and len(det.store) == 1
    det.process_features(Keyframe(1, 2_000), feats)  # an equal stamp is still accepted
    assert len(det.store) == 2


def _filtered_copy(src: Path, dst: Path, drop: set[str]) -> Path:
    """Copy a ROS 2 bag without some topics (rosbags reader + the project's writer)."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    from loopgnn_ros.data.writer import BagWriter

    with AnyReader([src], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        connections = [c for c in reader.connections if c.topic not in drop]
        with BagWriter(dst, "ros2-sqlite3") as writer:
            for conn in connections:
                writer.add_topic(conn.topic, conn.msgtype)
            for conn, stamp, raw in reader.messages(connections=connections):
                writer.write(conn.topic, stamp, reader.deserialize(raw, conn.msgtype))
    return dst


def test_bags_missing_topics_give_clear_errors(tmp_path: Path) -> None:
    from loopgnn_ros.data.bags import BagError
    from loopgnn_ros.data.datasets import load_dataset_config
    from loopgnn_ros.data.sources import SourceSpec, load_sequence
    from loopgnn_ros.data.synth import make_sequence
    from loopgnn_ros.data.synth.bagwriter import write_synth_bag
    from loopgnn_ros.learn.bench import scaled_dataset

    topics = load_dataset_config("td2").topics
    bag = write_synth_bag(
        make_sequence(scaled_dataset(0.25), seed=3, n_frames=4),
        tmp_path / "full",
        progress=False,
        fmt="ros2-sqlite3",
    ).path
    no_image = _filtered_copy(bag, tmp_path / "no_image", {topics.image})
    with pytest.raises(BagError, match=topics.image):
        load_sequence(no_image, SourceSpec(dataset="td2"), cache_dir=tmp_path / "c1")
    no_poses = _filtered_copy(bag, tmp_path / "no_poses", {topics.odometry, topics.ground_truth})
    with pytest.raises(BagError, match="odometry"):
        load_sequence(no_poses, SourceSpec(dataset="td2"), cache_dir=tmp_path / "c2")
    no_odom = _filtered_copy(bag, tmp_path / "no_odom", {topics.odometry, topics.camera_info})
    fallback = load_sequence(
        no_odom, SourceSpec(dataset="td2", keyframe_distance_m=0.01), cache_dir=tmp_path / "c3"
    )
    assert len(fallback) >= 2  # ground truth stands in for odometry, config intrinsics for camera_info
    with pytest.raises(FileNotFoundError):
        load_sequence(tmp_path / "missing.bag", SourceSpec(dataset="td2"))


# ----------------------------------------------------------------------------- the node
@pytest.mark.ros
def test_bad_parameters_and_files_fail_the_node_at_start_up(
    ros_context: Any, tmp_path: Path, vocabulary: Path
) -> None:
    from loopgnn_ros.core.store import MapStoreError
    from loopgnn_ros.nodes.detector_node import create_node

    bad_values: list[tuple[dict[str, Any], str]] = [
        ({"max_keypoints": 5}, "max_keypoints"),  # out of range
        ({"max_keypoints": "many"}, "max_keypoints"),  # wrong type
        ({"verification.threshold_px": -1.0}, "threshold_px"),
        ({"scorer": "magic"}, "scorer"),  # not a choice
        ({"queue_size": 0}, "queue_size"),
    ]
    for overrides, name in bad_values:
        with pytest.raises(Exception, match=name):
            create_node(
                context=ros_context, parameter_overrides=detector_params(vocabulary, None, **overrides)
            )
    truncated = tmp_path / "vocab.npz"
    truncated.write_bytes(vocabulary.read_bytes()[:200])
    with pytest.raises(ValueError, match=r"vocab\.npz"):
        create_node(context=ros_context, parameter_overrides=detector_params(truncated, None))
    corrupt = tmp_path / "map.db"
    corrupt.write_bytes(b"SQLite format 3\x00" + bytes(range(256)) * 40)
    before = _sha(corrupt)
    with pytest.raises(MapStoreError, match=r"map\.db"):
        create_node(context=ros_context, parameter_overrides=detector_params(vocabulary, corrupt))
    assert _sha(corrupt) == before


POSE_GRAPH_CODE = "from loopgnn_ros.nodes.pose_graph_node import main; main()"


@pytest.mark.ros
@pytest.mark.parametrize(
    ("code", "parameter", "error"),
    [
        (DETECTOR_CODE, "max_keypoints:=-5", "parameter max_keypoints=-5 is out of range [16, 16384]"),
        (DETECTOR_CODE, "max_keypoints:=many", "parameter max_keypoints must be an integer, got 'many'"),
        (
            DETECTOR_CODE,
            "extractor:=magic",
            "parameter extractor='magic' is not one of xfeat, orb, sift, aliked, disk",
        ),
        (
            DETECTOR_CODE,
            "verification.confidence:=1.5",
            "parameter verification.confidence=1.5 is out of range [0.5, 0.999999]",
        ),
        (POSE_GRAPH_CODE, "loop_sigma_rot:=0.0", "parameter loop_sigma_rot=0.0 is out of range (0, inf)"),
        (POSE_GRAPH_CODE, "queue_depth:=-1", "parameter queue_depth=-1 is out of range [1, 100000]"),
        (
            POSE_GRAPH_CODE,
            "robust_kernel:=tukey",
            "parameter robust_kernel='tukey' is not one of huber, cauchy, dcs, none",
        ),
    ],
)
def test_a_bad_parameter_stops_the_node_process_with_one_line(
    ros_process: Any, monkeypatch: pytest.MonkeyPatch, code: str, parameter: str, error: str
) -> None:
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")])))
    process = ros_process(["-c", code, "--ros-args", "-p", parameter], cwd=str(REPO))
    out, err = process.communicate(timeout=120)
    node, what = ("detector", "detector") if code == DETECTOR_CODE else ("pose_graph", "pose graph")
    assert process.returncode == 2
    assert [line for line in (out + err).splitlines() if line.strip()] == [
        f"[ERROR] {node}: cannot start the {what}: {error}"
    ]


def _bad_images(io: DetectorIo, stamp: int, rgb: np.ndarray) -> list[Any]:
    zero = io.image(stamp, rgb)
    zero.width = zero.height = 0
    zero.data = b""
    truncated = io.image(stamp, rgb)
    truncated.data = bytes(truncated.data)[: len(truncated.data) // 2]
    wrong_step = io.image(stamp, rgb)
    wrong_step.step = wrong_step.width * 3 - 7
    unknown = io.image(stamp, rgb)
    unknown.encoding = "yuv-weird"
    return [zero, truncated, wrong_step, unknown]


@pytest.mark.ros
@pytest.mark.slow
def test_node_counts_and_survives_bad_runtime_input(
    ros_context: Any, spin_until: Any, tmp_path: Path, pano: np.ndarray, vocabulary: Path
) -> None:
    from rclpy.executors import SingleThreadedExecutor

    from loopgnn_ros.core.store import MapStore
    from loopgnn_ros.nodes.detector_node import create_node

    map_path = tmp_path / "map.db"
    node = create_node(context=ros_context, parameter_overrides=detector_params(vocabulary, map_path))
    io = DetectorIo(ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    executor.add_node(io.node)
    t0 = 5_000_000_000_000
    dt = 200_000_000
    step = 0

    def pose() -> np.ndarray:
        return circle_pose(step, STEPS, 1.6)

    def image() -> np.ndarray:
        return view(pano, lap_column(step, STEPS))

    def pause(seconds: float = 0.15) -> None:
        spin_until(executor, lambda: False, seconds)

    try:
        assert spin_until(executor, io.connected, 20.0)
        # 1) no camera_info yet: the keyframes are skipped and counted, nothing is published
        for _ in range(2):
            io.frame(t0 + step * dt, pose(), image(), info=False)
            step += 1
            pause()
        assert spin_until(executor, lambda: node.skipped["no camera intrinsics yet"] == 2, 20.0)
        assert not io.keyframes
        io.camera_info(t0 + step * dt)
        assert spin_until(executor, lambda: node._raw_intrinsics is not None, 10.0)
        # 2) valid frames, each followed by a kind of bad input at a fresh stamp
        valid: list[int] = []
        bad_images = 0
        for k in range(6):
            stamp = t0 + step * dt
            io.frame(stamp, pose(), image())
            valid.append(stamp)
            step += 1
            pause()
            stamp = t0 + step * dt
            if k == 0:  # each paired with a moved pose, so each is a keyframe the worker must decode
                for j, msg in enumerate(_bad_images(io, stamp, image())):
                    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp, 1_000_000_000)
                    io.odometry(stamp, circle_pose(step + 0.2 * j, STEPS, 1.6))
                    io.pub_img.publish(msg)
                    stamp += dt // 8
                    pause(0.05)
                bad_images += 4
            elif k == 1:  # NaN and inf odometry: skipped, their images stay unmatched
                nan_pose = pose().copy()
                nan_pose[0, 3] = np.nan
                io.odometry(stamp, nan_pose)
                inf_pose = pose().copy()
                inf_pose[0, 3] = np.inf
                io.odometry(stamp + dt // 2, inf_pose)
                io.pub_img.publish(io.image(stamp, image()))
            elif k == 2:  # duplicate and older stamps on both streams
                io.frame(valid[-1], pose(), image())
                io.frame(valid[-1] - 3 * dt, pose(), image())
            elif k == 3:  # a large time gap: one hour later the node simply goes on
                t0 += 3600 * 1_000_000_000
            step += 1
            pause()
        valid.append(t0 + step * dt)
        io.frame(valid[-1], pose(), image())
        assert spin_until(executor, lambda: len(io.keyframes) >= len(valid), 90.0), len(io.keyframes)
        assert spin_until(executor, lambda: io.diag("keyframes") >= len(valid), 10.0)
    finally:
        executor.remove_node(node)
        executor.remove_node(io.node)
        node.shutdown()
        node.destroy_node()
        io.node.destroy_node()
        executor.shutdown()

    import msg_adapters as ma

    acknowledged = [(int(k.id), ma.header_stamp_ns(k)) for k in io.keyframes]
    assert [i for i, _ in acknowledged] == list(range(len(valid)))
    assert [s for _, s in acknowledged] == valid
    assert node.skipped["bad image"] == bad_images
    assert node.skipped["invalid odometry pose"] == 2
    assert node.skipped["out-of-order image stamp"] == 2 and node.skipped["out-of-order odometry stamp"] == 2
    assert node.skipped["processing error"] == 0
    diag = io.diagnostics[-1]
    assert int(diag["skipped_total"]) == sum(node.skipped.values()) >= 12
    assert diag["skipped: bad image"] == str(bad_images)
    with MapStore(map_path) as store:  # everything acknowledged is on disk, nothing else
        assert [(kf.id, kf.stamp_ns) for kf in store.keyframes()] == acknowledged


@pytest.mark.ros
def test_corrupt_compressed_images_are_counted_skips(
    ros_context: Any, spin_until: Any, pano: np.ndarray, vocabulary: Path
) -> None:
    from rclpy.executors import SingleThreadedExecutor

    from loopgnn_ros.nodes.detector_node import create_node

    params = detector_params(vocabulary, None, image_transport="compressed")
    node = create_node(context=ros_context, parameter_overrides=params)
    io = DetectorIo(ros_context, "hardening_io_compressed")
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    executor.add_node(io.node)
    import msg_adapters as ma

    try:
        assert spin_until(executor, lambda: io.connected(compressed=True), 20.0)
        t0, dt = 7_000_000_000_000, 200_000_000
        io.camera_info(t0)
        assert spin_until(executor, lambda: node._raw_intrinsics is not None, 10.0)
        io.frame(t0, circle_pose(0, STEPS, 1.6), view(pano, 0), compressed=True)
        spin_until(executor, lambda: False, 0.2)
        good = ma.array_to_compressed_msg(view(pano, 300), stamp_ns=t0 + dt, frame_id="cam", fmt="jpeg")
        for i, payload in enumerate([bytes(good.data)[:500], bytes(range(256)) * 8, b""]):
            stamp = t0 + (i + 1) * dt
            msg = ma.array_to_compressed_msg(view(pano, 300), stamp_ns=stamp, frame_id="cam", fmt="jpeg")
            msg.data = payload
            io.camera_info(stamp)
            io.odometry(stamp, circle_pose(i + 1, STEPS, 1.6))
            io.pub_compressed.publish(msg)
            spin_until(executor, lambda: False, 0.1)
        for i in (4, 5):
            io.frame(t0 + i * dt, circle_pose(i, STEPS, 1.6), view(pano, i * 256), compressed=True)
            spin_until(executor, lambda: False, 0.15)
        assert spin_until(executor, lambda: len(io.keyframes) >= 2 and node.skipped["bad image"] == 3, 60.0)
        assert spin_until(executor, lambda: io.diag("skipped: bad image") == 3, 10.0)
        assert node.skipped["processing error"] == 0
    finally:
        executor.remove_node(node)
        executor.remove_node(io.node)
        node.shutdown()
        node.destroy_node()
        io.node.destroy_node()
        executor.shutdown()
