import json
import os
from pathlib import Path

import numpy as np
import pytest

from loopgnn_ros.core.geometry import make_pose
from loopgnn_ros.data import sources as sources_module
from loopgnn_ros.data.cache import KeyframeCache, fingerprint
from loopgnn_ros.data.datasets import config_dir
from loopgnn_ros.data.folders import write_keyframe_folder, write_rgb
from loopgnn_ros.data.sources import SourceSpec, load_cached, load_sequence


def _folder(tmp_path: Path, n: int = 5) -> Path:
    rng = np.random.default_rng(1)
    images = [rng.integers(0, 255, (544, 1024, 3), dtype=np.uint8) for _ in range(n)]
    gt = np.stack([make_pose([float(i), 0.0, 0.0]) for i in range(n)])
    return write_keyframe_folder(
        tmp_path / "kf", "td2", stamps_ns=[10**18 + i for i in range(n)], images=images, gt_poses=gt
    )


def _count_reads(monkeypatch: pytest.MonkeyPatch) -> list[Path]:
    calls: list[Path] = []
    real = sources_module.stream_source

    def spy(path: Path, **kwargs):
        calls.append(path)
        return real(path, **kwargs)

    monkeypatch.setattr("loopgnn_ros.data.sources.stream_source", spy)
    return calls


def test_miss_then_hit_then_invalidation(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    source = _folder(tmp_path)
    cache_dir = tmp_path / "cache"
    reads = _count_reads(monkeypatch)
    direct = load_sequence(source)
    first = load_sequence(source, cache_dir=cache_dir)
    assert len(reads) == 1 and first.cache_path is not None and first.cache_path.parent == cache_dir
    meta = json.loads((first.cache_path / "meta.json").read_text())
    assert meta["fingerprint"] == fingerprint(source) and meta["count"] == 5
    second = load_sequence(source, cache_dir=cache_dir)
    assert len(reads) == 1  # hit: the source was not read again
    assert second.cache_path == first.cache_path
    for seq in (first, second):
        assert np.array_equal(seq.stamps_ns, direct.stamps_ns)
        assert np.allclose(seq.poses, direct.poses) and np.allclose(seq.gt_poses, direct.gt_poses)
        assert seq.intrinsics == direct.intrinsics and seq.dataset == "td2" and seq.name == "kf"
        assert np.array_equal(seq.image(4), direct.image(4))
    # the source changes: the entry is stale and extracted again
    gt_file = sorted(source.glob("*_gt_abs_pose.npy"))[2]
    np.save(gt_file, make_pose([50.0, 0.0, 0.0]))
    stat = gt_file.stat()
    os.utime(gt_file, ns=(stat.st_atime_ns, stat.st_mtime_ns + 10**9))
    third = load_sequence(source, cache_dir=cache_dir)
    assert len(reads) == 2 and third.cache_path == first.cache_path
    assert third.gt_poses is not None and third.gt_poses[2, 0, 3] == 50.0
    assert load_sequence(source, cache_dir=cache_dir).gt_poses[2, 0, 3] == 50.0
    assert len(reads) == 2
    assert not list(cache_dir.glob(".*tmp*"))


def test_parameters_select_entries_and_damage_is_repaired(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    source = _folder(tmp_path, 3)
    cache = KeyframeCache(tmp_path / "cache")
    a = load_cached(cache, source)
    b = load_cached(cache, source, SourceSpec(dataset="td2"))
    assert a.cache_path != b.cache_path
    assert a.cache_path is not None
    (a.cache_path / "images" / "000001.png").unlink()
    reads = _count_reads(monkeypatch)
    repaired = load_cached(cache, source)
    assert len(reads) == 1 and (a.cache_path / "images" / "000001.png").is_file()
    assert np.array_equal(repaired.image(1), load_sequence(source).image(1))
    (a.cache_path / "meta.json").write_text("{not json")
    assert cache.load(source, SourceSpec().cache_parameters(source)) is None


def test_image_folder_loop_matrix_is_cached_and_tracked(tmp_path: Path) -> None:
    folder = tmp_path / "imgs"
    folder.mkdir()
    for i in range(4):
        write_rgb(folder / f"{i}.png", np.full((20, 30, 3), 40 * i, dtype=np.uint8))
    matrix = np.zeros((4, 4))
    matrix[3, 0] = 1
    np.save(tmp_path / "gt.npy", matrix)
    cache_dir = tmp_path / "cache"
    seq = load_sequence(folder, SourceSpec(loop_gt=tmp_path / "gt.npy"), cache_dir=cache_dir)
    assert seq.loop_gt is not None and seq.loop_gt[0, 3] and seq.gt_poses is None
    with np.load(seq.cache_path / "keyframes.npz", allow_pickle=False) as arrays:
        assert "loop_gt" in arrays.files and "gt_poses" not in arrays.files
    matrix[2, 1] = 1
    np.save(tmp_path / "gt.npy", matrix)
    again = load_sequence(folder, SourceSpec(loop_gt=tmp_path / "gt.npy"), cache_dir=cache_dir)
    assert again.loop_gt is not None and again.loop_gt[1, 2]


def test_bag_is_cached_streaming(tmp_path: Path, nclt_bag) -> None:
    cache_dir = tmp_path / "cache"
    cached = load_sequence(nclt_bag.path, cache_dir=cache_dir)
    direct = load_sequence(nclt_bag.path)
    assert cached.cache_path is not None and len(cached) == len(direct) == nclt_bag.keyframes
    assert np.array_equal(cached.stamps_ns, direct.stamps_ns)
    assert np.allclose(cached.gt_poses, direct.gt_poses)
    assert np.allclose([k.covariance for k in cached.keyframes], [k.covariance for k in direct.keyframes])
    assert np.array_equal(cached.image(len(cached) - 1), direct.image(len(direct) - 1))
    hit = load_sequence(nclt_bag.path, cache_dir=cache_dir)
    assert hit.cache_path == cached.cache_path


def test_prepared_size_selects_the_entry(tmp_path: Path) -> None:
    from loopgnn_ros.data.cache import LEGACY_PREPARED_SIZE

    source = _folder(tmp_path, 3)
    spec = SourceSpec()
    assert LEGACY_PREPARED_SIZE == (512, 512)
    assert spec.cache_parameters(source) == spec.cache_parameters(source, (512, 512))  # old keys kept
    assert spec.cache_parameters(source, (512, 288))["prepared_size"] == [512, 288]
    cache = KeyframeCache(tmp_path / "cache")
    square = load_cached(cache, source)
    # the same keyframes at TD2's aspect ratio: a dataset file whose prepare height is 0
    text = (Path(config_dir()) / "datasets" / "td2.yaml").read_text()
    aspect_yaml = tmp_path / "td2_aspect.yaml"
    aspect_yaml.write_text(text.replace("  height: 512", "  height: 0"))
    aspect = load_cached(cache, source, SourceSpec(dataset=str(aspect_yaml)))
    assert aspect.cache_path != square.cache_path
    meta = json.loads((aspect.cache_path / "meta.json").read_text())
    assert meta["parameters"]["prepared_size"] == [512, 288]
    assert square.image(0).shape == (512, 512, 3) and aspect.image(0).shape == (288, 512, 3)
    assert (aspect.intrinsics.width, aspect.intrinsics.height) == (512, 288)
    assert aspect.intrinsics.fx == pytest.approx(238.8) and aspect.intrinsics.cy == pytest.approx(144.0)
    again = load_cached(cache, source, SourceSpec(dataset=str(aspect_yaml)))
    assert again.cache_path == aspect.cache_path and again.image(0).shape == (288, 512, 3)


def test_feature_file_names_carry_a_new_size(tmp_path: Path) -> None:
    from loopgnn_ros.core.types import CameraIntrinsics
    from loopgnn_ros.data.sequence import KeyframeSequence
    from loopgnn_ros.learn.methods.sequence_data import SequenceData
    from loopgnn_ros.learn.methods.settings import EvalSettings

    names = []
    for width, height in ((512, 512), (512, 288)):
        seq = load_sequence(_folder(tmp_path / f"{height}", 2))
        seq = KeyframeSequence(
            name="s",
            intrinsics=CameraIntrinsics(1.0, 1.0, 0.0, 0.0, width, height),
            body_t_camera=seq.body_t_camera,
            keyframes=seq.keyframes,
            gt_poses=None,
            loop_gt=None,
        )
        for backend in ("torch", "onnxruntime"):
            settings = EvalSettings(cache_dir=tmp_path / "c", extractor_backend=backend)
            names.append(SequenceData(seq, settings, np.zeros((2, 2), bool))._cache_path("xfeat").name)
    assert names[0].startswith("features_xfeat_2048_") and "512x" not in names[0]  # the old name
    assert names[1].startswith("features_xfeat-onnxruntime_2048_") and "512x" not in names[1]
    assert names[2].startswith("features_xfeat_2048_512x288_")
    assert names[3].startswith("features_xfeat-onnxruntime_2048_512x288_")
