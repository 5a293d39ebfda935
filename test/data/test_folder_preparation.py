"""Image folders keep their aspect ratio and intrinsics; a dark lens rim is filled (``data.folders``)."""

from __future__ import annotations

import json
from dataclasses import astuple
from pathlib import Path

import numpy as np
import pytest
from fisheye_frames import fisheye_frames, texture

from loopgnn_ros.core.image import prepare_image
from loopgnn_ros.core.types import CameraIntrinsics
from loopgnn_ros.data.datasets import load_dataset_config
from loopgnn_ros.data.folders import load_image_folder, write_keyframe_folder, write_rgb
from loopgnn_ros.data.lens_rim import detect_lens_circle, fill_outside
from loopgnn_ros.data.preparation import ImageSize
from loopgnn_ros.data.sources import SourceSpec, load_sequence

#: focal length of a 160 px wide image at the assumed 60 deg horizontal field of view: 80 / tan(30 deg)
F160 = 80.0 / np.tan(np.radians(30.0))


def _camera(intrinsics: CameraIntrinsics) -> tuple[float, ...]:
    return tuple(float(v) for v in astuple(intrinsics))


def _folder(tmp_path: Path, frames: list[np.ndarray], name: str = "images") -> Path:
    folder = tmp_path / name
    folder.mkdir()
    for i, frame in enumerate(frames):
        write_rgb(folder / f"{i:04d}.png", frame)
    return folder


def _plain(n: int, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [texture(rng, 120, 160) for _ in range(n)]


def test_a_160x120_folder_keeps_its_aspect_and_intrinsics(tmp_path: Path) -> None:
    frames = _plain(3)
    folder = _folder(tmp_path, frames)
    seq = load_sequence(folder)
    # long side 512, aspect 4:3 kept: 512 x 384, both axes scaled by 3.2
    assert _camera(seq.intrinsics) == pytest.approx((3.2 * F160, 3.2 * F160, 256.0, 192.0, 512, 384))
    assert seq.intrinsics.fx == seq.intrinsics.fy
    assert seq.image(2).shape == (384, 512, 3)
    assert np.array_equal(seq.image(2), prepare_image(frames[2], 512, 384))
    native = load_sequence(folder, SourceSpec(image_size=ImageSize.parse("native")))
    assert _camera(native.intrinsics) == pytest.approx((F160, F160, 80.0, 60.0, 160, 120))
    assert np.array_equal(native.image(0), frames[0])
    wide = load_sequence(folder, SourceSpec(image_size=ImageSize.parse("640")))
    assert (wide.intrinsics.width, wide.intrinsics.height, wide.intrinsics.fy) == pytest.approx(
        (640, 480, 4.0 * F160)
    )
    # the stretch image folders had before, on request: fx and fy then scale apart, as the image does
    square = load_sequence(folder, SourceSpec(image_size=ImageSize.parse("512x512")))
    assert _camera(square.intrinsics) == pytest.approx((3.2 * F160, 512 / 120 * F160, 256.0, 256.0, 512, 512))
    assert square.image(1).shape == (512, 512, 3)


def test_with_a_dataset_its_size_unless_one_is_given(tmp_path: Path) -> None:
    folder = _folder(tmp_path, _plain(2))
    td2 = load_dataset_config("td2")
    seq = load_sequence(folder, SourceSpec(dataset="td2"))
    assert seq.intrinsics == td2.prepared_intrinsics and seq.image(0).shape == (512, 512, 3)
    kept = load_sequence(folder, SourceSpec(dataset="td2", image_size=ImageSize(long_side=512)))
    # td2's 1024 x 544 camera at long side 512: 512 x 272, focal 477.6 / 2 in both axes
    assert _camera(kept.intrinsics) == pytest.approx((238.8, 238.8, 256.0, 136.0, 512, 272))
    assert kept.image(0).shape == (272, 512, 3)


def test_image_size_text() -> None:
    assert ImageSize.parse("native").resolve(160, 120) == (160, 120)
    assert ImageSize.parse(" 512 ").resolve(120, 160) == (384, 512)  # portrait: the long side is the height
    assert ImageSize.parse("640X360").resolve(160, 120) == (640, 360)
    assert ImageSize.parse("1000").resolve(1241, 376) == (1000, 303)
    assert str(ImageSize.parse("512x384")) == "512x384" and str(ImageSize()) == "512"
    assert not ImageSize.parse("512x512").keeps_aspect and ImageSize.parse("native").keeps_aspect
    for bad in ("big", "512x", "0", "99999", "-5"):
        with pytest.raises(ValueError):
            ImageSize.parse(bad)


def test_a_lens_rim_is_filled_before_resizing(tmp_path: Path) -> None:
    frames = fisheye_frames(12)
    folder = _folder(tmp_path, frames)
    circle = detect_lens_circle(frames)  # the folder samples all 12 frames: the same circle
    assert circle is not None
    seq = load_image_folder(folder)
    assert np.array_equal(seq.image(5), prepare_image(fill_outside(frames[5], circle), 512, 384))
    kept = load_image_folder(folder, rim_mask="off")
    assert np.array_equal(kept.image(5), prepare_image(frames[5], 512, 384))
    assert not np.array_equal(seq.image(5), kept.image(5))
    assert seq.intrinsics == kept.intrinsics  # filling does not move the camera
    plain = _folder(tmp_path, _plain(4), "plain")
    assert np.array_equal(
        load_image_folder(plain).image(1), load_image_folder(plain, rim_mask="off").image(1)
    )
    with pytest.raises(ValueError, match="rim_mask"):
        load_image_folder(folder, rim_mask="black")


def test_the_cache_keys_image_folder_preparation_only(tmp_path: Path) -> None:
    folder = _folder(tmp_path, fisheye_frames(4))
    cache = tmp_path / "cache"
    kept = load_sequence(folder, cache_dir=cache)
    square = load_sequence(folder, SourceSpec(image_size=ImageSize.parse("512x512")), cache_dir=cache)
    raw = load_sequence(folder, SourceSpec(rim_mask="off"), cache_dir=cache)
    entries = {kept.cache_path, square.cache_path, raw.cache_path}
    assert len(entries) == 3 and None not in entries
    assert kept.image(0).shape == (384, 512, 3) and square.image(0).shape == (512, 512, 3)
    meta = json.loads((Path(str(kept.cache_path)) / "meta.json").read_text())
    assert meta["intrinsics"]["width"] == 512 and meta["intrinsics"]["height"] == 384
    assert meta["intrinsics"]["fx"] == pytest.approx(meta["intrinsics"]["fy"])
    again = load_sequence(folder, cache_dir=cache)
    assert again.cache_path == kept.cache_path and np.array_equal(again.image(3), kept.image(3))
    # a keyframe folder (and a bag) keeps its cache key and refuses an image-folder option
    kf = write_keyframe_folder(
        tmp_path / "kf", "td2", stamps_ns=[0, 10**9], images=_plain(2), gt_poses=np.stack([np.eye(4)] * 2)
    )
    assert set(SourceSpec().cache_parameters(kf)) == {"source", "dataset", "keyframe_distance_m", "loop_gt"}
    assert "image_folder" in SourceSpec().cache_parameters(folder)
    for spec in (SourceSpec(image_size=ImageSize()), SourceSpec(rim_mask="auto")):
        with pytest.raises(ValueError, match="image folders only"):
            load_sequence(kf, spec)
