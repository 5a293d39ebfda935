from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.io import savemat

from loopgnn_ros.core.geometry import make_pose
from loopgnn_ros.core.image import prepare_image
from loopgnn_ros.data.datasets import load_dataset_config
from loopgnn_ros.data.folders import (
    FolderError,
    load_image_folder,
    natural_key,
    parse_stamp,
    read_loop_matrix,
    write_keyframe_folder,
    write_rgb,
)
from loopgnn_ros.data.sources import SourceSpec, load_sequence

TD2 = load_dataset_config("td2")


def _images(n: int, h: int = 544, w: int = 1024, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [rng.integers(0, 255, (h, w, 3), dtype=np.uint8) for _ in range(n)]


def _gt(n: int) -> np.ndarray:
    return np.stack([make_pose([10.0 + i, 5.0, 0.0]) for i in range(n)])


def test_keyframe_folder_round_trip_td2(tmp_path: Path) -> None:
    images = _images(4)
    stamps = [1_700_000_000_000_000_000 + i * 250_000_000 for i in range(4)]
    gt = _gt(4)
    odom = gt.copy()
    odom[:, 1, 3] += 0.3
    folder = write_keyframe_folder(
        tmp_path / "seq", "td2", stamps_ns=stamps, images=images, gt_poses=gt, odom_poses=odom
    )
    names = sorted(p.name for p in folder.iterdir())
    assert f"{stamps[0]:019d}_image_left_color.png" in names and f"{stamps[0]:019d}_gt_pose.npy" in names
    assert np.allclose(np.load(folder / f"{stamps[2]:019d}_gt_pose.npy"), make_pose([2.0, 0.0, 0.0]))
    seq = load_sequence(folder)
    assert seq.dataset == "td2" and seq.name == "seq" and len(seq) == 4
    assert seq.stamps_ns.tolist() == stamps
    assert np.allclose(seq.gt_poses, gt) and np.allclose(seq.poses, odom)
    assert seq.intrinsics == TD2.prepared_intrinsics
    assert np.array_equal(seq.image(3), prepare_image(images[3], 512, 512, TD2.valid_rows))
    assert seq.loop_gt is None
    labels = seq.labels()
    assert labels[0, 1] and labels[0, 3] and not labels[0, 0]


def test_released_nclt_layout_with_index_prefixes(tmp_path: Path) -> None:
    # released folders: 000000_cam5.png and 000000_gt_pose.npy (relative to the first), no stamps
    images = _images(12, 616, 808)
    for i, image in enumerate(images):
        write_rgb(tmp_path / f"{i:06d}_cam5.png", image)
        np.save(tmp_path / f"{i:06d}_gt_pose.npy", make_pose([0.5 * i, 0.0, 0.0]))
    seq = load_sequence(tmp_path)
    assert seq.dataset == "nclt" and len(seq) == 12
    assert seq.stamps_ns.tolist() == [i * 1_000_000_000 for i in range(12)]  # index order, 1 s apart
    assert np.allclose(seq.poses[:, 0, 3], 0.5 * np.arange(12))
    assert np.array_equal(seq.image(11), prepare_image(images[11], 512, 512))
    assert seq.labels()[0, 7] and not seq.labels()[0, 8]  # 3.5 m vs 4.0 m


def test_keyframe_folder_errors(tmp_path: Path) -> None:
    write_rgb(tmp_path / "000000_cam5.png", _images(1, 8, 8)[0])
    write_rgb(tmp_path / "000001_cam5.png", _images(1, 8, 8)[0])
    np.save(tmp_path / "000000_gt_pose.npy", np.eye(4))
    with pytest.raises(FolderError, match=r"no _gt_pose\.npy"):
        load_sequence(tmp_path)
    np.save(tmp_path / "000001_gt_pose.npy", np.eye(3))
    with pytest.raises(FolderError, match="4x4"):
        load_sequence(tmp_path)
    with pytest.raises(FolderError, match="dataset"):
        write_keyframe_folder(tmp_path, "kitti", stamps_ns=[0], images=_images(1, 8, 8), gt_poses=_gt(1))


def test_parse_stamp_and_natural_key() -> None:
    assert parse_stamp("1700000000123456789", 5) == 1_700_000_000_123_456_789
    assert parse_stamp("1700000000.5", 5) == 1_700_000_000_500_000_000
    assert parse_stamp("1700000000", 5) == 1_700_000_000_000_000_000
    assert parse_stamp("000042", 7) == 7_000_000_000
    with pytest.raises(FolderError):
        parse_stamp("frame", 0)
    names = ["img10.png", "img2.png", "img1.png", "Img3.png"]
    assert sorted(names, key=natural_key) == ["img1.png", "img2.png", "Img3.png", "img10.png"]


def _image_folder(tmp_path: Path, n: int) -> tuple[Path, list[np.ndarray]]:
    folder = tmp_path / "images"
    folder.mkdir()
    images = _images(n, 48, 64)
    for i, image in enumerate(images):
        write_rgb(folder / f"{i + 1}.jpg" if i == 0 else folder / f"{i + 1}.png", image)
    (folder / "notes.txt").write_text("not an image")
    return folder, images


def _matrix(n: int) -> np.ndarray:
    m = np.zeros((n, n), dtype=np.uint8)
    m[9, 2] = 1  # frame 10 revisits frame 3 (natural order)
    m[11, 0] = 255
    return m


@pytest.mark.parametrize("suffix", [".npy", ".txt", ".csv", ".png", ".mat"])
def test_image_folder_with_loop_matrix(tmp_path: Path, suffix: str) -> None:
    n = 12
    folder, images = _image_folder(tmp_path, n)
    matrix_path = tmp_path / f"gt{suffix}"
    m = _matrix(n)
    if suffix == ".npy":
        np.save(matrix_path, m)
    elif suffix == ".txt":
        np.savetxt(matrix_path, m, fmt="%d")
    elif suffix == ".csv":
        np.savetxt(matrix_path, m, fmt="%d", delimiter=",")
    elif suffix == ".png":
        cv2.imwrite(str(matrix_path), m * 255)
    else:
        savemat(matrix_path, {"truth": m.astype(float)})
    seq = load_sequence(folder, SourceSpec(loop_gt=matrix_path))
    assert len(seq) == n and seq.gt_poses is None
    assert seq.loop_gt is not None and seq.loop_gt.dtype == bool
    assert {(int(i), int(j)) for i, j in zip(*np.nonzero(np.triu(seq.loop_gt)), strict=True)} == {
        (2, 9),
        (0, 11),
    }
    assert np.array_equal(seq.loop_gt, seq.loop_gt.T) and np.array_equal(seq.labels(), seq.loop_gt)
    # natural order: 1.jpg, 2.png, ..., 10.png, 11.png, 12.png; 64 x 48 keeps its aspect: 512 x 384
    assert np.array_equal(seq.image(9), prepare_image(images[9], 512, 384))
    assert seq.image(0).shape == (384, 512, 3)  # jpeg: lossy, only the shape is known
    assert (seq.intrinsics.width, seq.intrinsics.height) == (512, 384)
    assert (seq.intrinsics.cx, seq.intrinsics.cy) == pytest.approx((256.0, 192.0))


def test_image_folder_errors(tmp_path: Path) -> None:
    folder, _ = _image_folder(tmp_path, 5)
    np.save(tmp_path / "wrong.npy", np.zeros((4, 4)))
    with pytest.raises(FolderError, match="4x4 for 5 images"):
        load_sequence(folder, SourceSpec(loop_gt=tmp_path / "wrong.npy"))
    np.save(tmp_path / "rect.npy", np.zeros((5, 4)))
    with pytest.raises(FolderError, match="square"):
        read_loop_matrix(tmp_path / "rect.npy")
    with pytest.raises(FolderError, match="does not exist"):
        read_loop_matrix(tmp_path / "absent.npy")
    seq = load_sequence(folder)
    assert seq.loop_gt is None
    with pytest.raises(ValueError, match="no ground truth"):
        seq.labels()
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(FolderError, match="no images"):
        load_image_folder(empty)


def test_image_folder_with_dataset_uses_its_camera(tmp_path: Path) -> None:
    folder, _ = _image_folder(tmp_path, 3)
    seq = load_sequence(folder, SourceSpec(dataset="td2"))
    assert seq.intrinsics == TD2.prepared_intrinsics and seq.dataset == "td2"
