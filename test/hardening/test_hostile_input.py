"""Hostile input, property-based (hypothesis): random and mutated messages, map rows, bags and folders.

Every reader may return a value or raise its documented error, nothing else: ``MessageConversionError`` from
the message adapters, ``BlobError`` / ``MapStoreError`` from the map, ``ValueError`` (``BagError``,
``FolderError``) or ``FileNotFoundError`` from ``load_sequence``. Size limits are checked against the header
before anything the size of the claim is allocated. Messages are plain namespaces with the messages'
attributes: the adapters only read attributes, and a namespace can carry values rclpy would refuse to hold.
"""

from __future__ import annotations

import shutil
import sqlite3
import struct
import tempfile
import zlib
from contextlib import closing
from pathlib import Path
from types import SimpleNamespace as Msg

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import msg_adapters as ma
from loopgnn_ros.core.sqlite import ARRAY_DTYPES, BlobError, decode_array
from loopgnn_ros.core.store import MapMetadata, MapStore, MapStoreError
from loopgnn_ros.core.types import Features, Keyframe

FAST = settings(max_examples=150, deadline=None, database=None)
SLOW = settings(max_examples=12, deadline=None, database=None, suppress_health_check=list(HealthCheck))

floats = st.floats(allow_nan=True, allow_infinity=True, width=64)
big_ints = st.integers(min_value=-(2**40), max_value=2**40)


def _stamp(sec: int, nanosec: int) -> Msg:
    return Msg(sec=sec, nanosec=nanosec)


def _pose(values: list[float]) -> Msg:
    return Msg(
        position=Msg(x=values[0], y=values[1], z=values[2]),
        orientation=Msg(x=values[3], y=values[4], z=values[5], w=values[6]),
    )


# ----------------------------------------------------------------------------- images
raw_images = st.builds(
    Msg,
    encoding=st.sampled_from([*ma.SUPPORTED_ENCODINGS, "yuv422", "", "rgb16", "16UC1"]),
    width=st.integers(-3, 2**31),
    height=st.integers(-3, 2**31),
    step=st.integers(-3, 2**33),
    is_bigendian=st.booleans(),
    data=st.binary(max_size=3000),
)


@FAST
@given(msg=raw_images)
def test_raw_images_decode_or_raise_the_documented_error(msg: Msg) -> None:
    try:
        image = ma.image_msg_to_array(msg, max_pixels=10**6)
    except ma.MessageConversionError:
        return
    assert image.shape[:2] == (msg.height, msg.width) and msg.width * msg.height <= 10**6
    assert image.nbytes <= len(msg.data) * 2  # never more than the data that came with the message


def test_a_raw_image_claiming_10_gb_is_refused_before_allocation() -> None:
    msg = Msg(
        encoding="rgb8", width=100_000, height=35_000, step=300_000, is_bigendian=False, data=b"\0" * 64
    )
    with pytest.raises(ma.MessageConversionError, match="larger than the 50000000 pixels allowed"):
        ma.image_msg_to_array(msg, max_pixels=50_000_000)


def _png_claiming(width: int, height: int) -> bytes:
    """Return a PNG whose header claims ``width x height`` pixels, with one tiny compressed row."""

    def chunk(kind: bytes, body: bytes) -> bytes:
        return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))

    header = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", zlib.compress(b"\0" * 16))


def test_a_compressed_image_whose_header_claims_a_huge_size_is_refused_before_decoding() -> None:
    msg = Msg(format="png", data=_png_claiming(10_000, 10_000))
    with pytest.raises(ma.MessageConversionError, match="10000x10000 pixels is larger than the 50000000"):
        ma.compressed_msg_to_array(msg, max_pixels=50_000_000)
    bomb = Msg(format="png", data=_png_claiming(60_000, 60_000))  # over Pillow's and OpenCV's own limits
    for limit in (50_000_000, 0):
        with pytest.raises(ma.MessageConversionError, match=r"huge size|does not decode"):
            ma.compressed_msg_to_array(bomb, max_pixels=limit)


_RNG = np.random.default_rng(0)
_SMALL = (_RNG.random((48, 64, 3)) * 255).astype(np.uint8)
_ENCODED = {fmt: cv2.imencode(f".{fmt}", _SMALL)[1].tobytes() for fmt in ("png", "jpeg")}


@FAST
@given(
    fmt=st.sampled_from(["png", "jpeg", "rgb8; jpeg compressed bgr8", "tiff", ""]),
    cut=st.integers(0, 4000),
    flips=st.lists(st.tuples(st.integers(0, 4000), st.integers(0, 255)), max_size=8),
    noise=st.booleans(),
    random=st.binary(max_size=600),
)
def test_mutated_compressed_images_decode_or_raise_the_documented_error(
    fmt: str, cut: int, flips: list[tuple[int, int]], noise: bool, random: bytes
) -> None:
    base = bytearray(random if noise else _ENCODED["png" if "png" in fmt else "jpeg"])
    for index, value in flips:
        if base:
            base[index % len(base)] = value
    msg = Msg(format=fmt, data=bytes(base[:cut]))
    try:
        image = ma.compressed_msg_to_array(msg, max_pixels=5000)
    except ma.MessageConversionError:
        return
    assert image.ndim in (2, 3) and image.shape[0] * image.shape[1] <= 5000


# ----------------------------------------------------------------------------- poses, stamps, camera info
@FAST
@given(values=st.lists(floats, min_size=7, max_size=7), cov=st.lists(floats, max_size=40), sec=big_ints)
def test_odometry_gives_a_rigid_pose_or_the_documented_error(
    values: list[float], cov: list[float], sec: int
) -> None:
    msg = Msg(header=Msg(stamp=_stamp(sec, 5)), pose=Msg(pose=_pose(values), covariance=cov))
    try:
        pose = ma.odometry_to_stamped_pose(msg)
    except ma.MessageConversionError:
        return
    r = pose.pose[:3, :3]
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-6)
    assert np.all(np.isfinite(pose.covariance)) and pose.stamp_ns == sec * 1_000_000_000 + 5


@FAST
@given(sec=big_ints, nanosec=big_ints)
def test_stamps_convert_or_raise_the_documented_error(sec: int, nanosec: int) -> None:
    try:
        ns = ma.stamp_to_ns(_stamp(sec, nanosec))
    except ma.MessageConversionError:
        return
    assert ns == sec * 1_000_000_000 + nanosec and 0 <= nanosec < 1_000_000_000


@FAST
@given(
    k=st.lists(floats, max_size=12),
    p=st.lists(floats, max_size=14),
    w=big_ints,
    h=big_ints,
    proj=st.booleans(),
)
def test_camera_info_gives_intrinsics_or_the_documented_error(
    k: list[float], p: list[float], w: int, h: int, proj: bool
) -> None:
    msg = Msg(k=k, p=p, width=w, height=h, d=[], distortion_model="plumb_bob")
    try:
        intr = ma.camera_info_to_intrinsics(msg, use_projection=proj)
    except ma.MessageConversionError:
        return
    assert intr.fx > 0 and intr.fy > 0 and intr.width > 0 and intr.height > 0


@FAST
@given(
    ids=st.tuples(big_ints, big_ints, big_ints),
    stamps=st.lists(big_ints, min_size=4, max_size=4),
    pose=st.lists(floats, min_size=7, max_size=7),
    cov=st.lists(floats, max_size=40),
)
def test_keyframe_and_loop_messages_convert_or_raise_the_documented_error(
    ids: tuple[int, int, int], stamps: list[int], pose: list[float], cov: list[float]
) -> None:
    header = Msg(stamp=_stamp(stamps[0], stamps[1]), frame_id="odom")
    keyframe = Msg(
        header=header, id=ids[0], pose=_pose(pose), covariance=cov, session=ids[2], child_frame_id=""
    )
    loop = Msg(
        query_id=ids[0],
        match_id=ids[1],
        query_stamp=_stamp(stamps[0], stamps[1]),
        match_stamp=_stamp(stamps[2], stamps[3]),
        relative_pose=_pose(pose),
        metric_scale=False,
        covariance=cov,
        score=pose[0],
        inlier_ratio=pose[1],
        inliers=ids[2],
    )
    for convert in (ma.keyframe_from_msg, ma.loop_closure_from_msg):
        try:
            convert(keyframe if convert is ma.keyframe_from_msg else loop)
        except ma.MessageConversionError:
            continue


# ----------------------------------------------------------------------------- map rows
shapes = st.one_of(
    st.lists(st.integers(-(2**62), 2**62), max_size=4).map(lambda dims: ",".join(map(str, dims))),
    st.text(max_size=12),
)


@FAST
@given(
    data=st.binary(max_size=512),
    dtype=st.sampled_from([*sorted(ARRAY_DTYPES), "object", "<U8", ""]),
    shape=shapes,
)
def test_array_blobs_decode_exactly_or_raise_blob_error(data: bytes, dtype: str, shape: str) -> None:
    try:
        array = decode_array(data, dtype, shape, max_rows=64)
    except BlobError:
        return
    assert array.nbytes == len(data) and array.dtype.name == dtype
    assert array.ndim == 0 or array.shape[0] <= 64


def test_a_map_entry_claiming_too_many_keypoints_is_refused_before_allocation(tmp_path: Path) -> None:
    path = tmp_path / "map.db"
    _small_map(path)
    with closing(sqlite3.connect(path)) as conn, conn:
        conn.execute("UPDATE features SET keypoints_shape = '1000000000,2' WHERE keyframe_id = 1")
    with MapStore(path, cache_size=0, max_keypoints=16384) as store:
        with pytest.raises(MapStoreError, match="1000000000 rows, more than the 16384 allowed"):
            store.features(1)
        assert len(store.features(0)) == 10


def _small_map(path: Path) -> None:
    rng = np.random.default_rng(0)
    with MapStore(path, MapMetadata("xfeat", "sha", 64)) as store:
        for i in range(2):
            feats = Features(
                rng.random((10, 2), dtype=np.float32),
                rng.random((10, 64), dtype=np.float32),
                np.ones(10, np.float32),
                (64, 64),
            )
            store.add(Keyframe(i, 1000 + i), feats, rng.random(512, dtype=np.float32))


_COLUMNS = [
    "keypoints",
    "keypoints_dtype",
    "keypoints_shape",
    "descriptors",
    "descriptors_shape",
    "scores_dtype",
]


@SLOW
@given(
    column=st.sampled_from(_COLUMNS), value=st.one_of(st.binary(max_size=300), st.text(max_size=20), big_ints)
)
def test_mutated_map_rows_read_back_or_raise_map_store_error(column: str, value: object) -> None:
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "map.db"
        _small_map(path)
        with closing(sqlite3.connect(path)) as conn, conn:
            conn.execute(f"UPDATE features SET {column} = ? WHERE keyframe_id = 1", (value,))
        with MapStore(path, cache_size=0, max_keypoints=64) as store:
            try:
                feats = store.features(1)
            except MapStoreError:
                return
            assert len(feats) <= 64


# ----------------------------------------------------------------------------- bags and folders
@pytest.fixture(scope="module")
def small_bags(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    from loopgnn_ros.data.synth import make_sequence
    from loopgnn_ros.data.synth.bagwriter import write_synth_bag
    from loopgnn_ros.learn.bench import scaled_dataset

    sequence = make_sequence(scaled_dataset(0.25), seed=2, n_frames=3)
    root = tmp_path_factory.mktemp("bags")
    return {
        fmt: write_synth_bag(sequence, root / fmt / "drive", progress=False, fmt=fmt).path
        for fmt in ("ros1", "ros2-sqlite3")
    }


def _bag_file(bag: Path) -> Path:
    return bag if bag.is_file() else next(p for p in bag.iterdir() if p.suffix in (".db3", ".mcap"))


@SLOW
@given(
    fmt=st.sampled_from(["ros1", "ros2-sqlite3"]),
    cut=st.floats(0.0, 1.0),
    flips=st.lists(st.tuples(st.floats(0.0, 1.0), st.integers(0, 255)), max_size=20),
)
def test_mutated_bags_load_or_raise_the_documented_error(
    small_bags: dict[str, Path], fmt: str, cut: float, flips: list[tuple[float, int]]
) -> None:
    from loopgnn_ros.data.sources import SourceSpec, load_sequence

    with tempfile.TemporaryDirectory() as folder:
        bag = Path(folder) / "drive"
        source = small_bags[fmt]
        if source.is_dir():
            shutil.copytree(source, bag)
        else:
            bag = bag.with_suffix(".bag")
            shutil.copy(source, bag)
        target = _bag_file(bag)
        data = bytearray(target.read_bytes())
        for where, value in flips:
            data[int(where * (len(data) - 1))] = value
        target.write_bytes(bytes(data[: max(1, int(cut * len(data)))] if cut < 1.0 else data))
        try:
            sequence = load_sequence(bag, SourceSpec(dataset="td2", keyframe_distance_m=0.01))
        except (ValueError, FileNotFoundError):
            return
        for k in range(len(sequence)):
            assert sequence.image(k).dtype == np.uint8


@SLOW
@given(
    suffix=st.sampled_from([".npy", ".txt", ".csv", ".mat", ".png"]),
    data=st.binary(max_size=400),
    images=st.lists(st.binary(max_size=200), min_size=1, max_size=3),
)
def test_image_folders_with_hostile_files_load_or_raise_the_documented_error(
    suffix: str, data: bytes, images: list[bytes]
) -> None:
    from loopgnn_ros.data.sources import SourceSpec, load_sequence

    with tempfile.TemporaryDirectory() as folder:
        root = Path(folder) / "frames"
        root.mkdir()
        cv2.imwrite(str(root / "000.png"), _SMALL)
        for i, blob in enumerate(images, start=1):
            (root / f"{i:03d}.png").write_bytes(blob)
        gt = Path(folder) / f"loops{suffix}"
        gt.write_bytes(data)
        try:
            sequence = load_sequence(root, SourceSpec(loop_gt=gt))
            for k in range(len(sequence)):
                sequence.image(k)
        except (ValueError, FileNotFoundError):
            return
