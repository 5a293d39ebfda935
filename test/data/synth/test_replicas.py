"""Replica aliasing: level none is today's world bit for bit, and heavy replicas fool RANSAC."""

from __future__ import annotations

import hashlib
import json

import numpy as np
import pytest

from loopgnn_ros.data.synth.bagwriter import read_synth_info, write_synth_bag
from loopgnn_ros.data.synth.generator import SynthSequence, make_sequence
from loopgnn_ros.data.synth.replicas import ALIASING_LEVELS, MIN_SEPARATION_M, add_replicas

# digests of the world and of frame 40 with the generator as it was before aliasing levels existed; the nclt
# frame since the preset renders NCLT's real camera (upright 616 x 808, camera 5's extrinsic): same world
TODAY = {
    ("td2", "test"): (
        "109d7ac80a229498200d35d6f35799bc43107a6a",
        "15483f640bc05bbb1f78d349eee437984e3b74e1",
    ),
    ("nclt", "val"): (
        "f71ea0e83bad429cf2cd97da664a71e0cbe0b3de",
        "4343ef741020ec633ae2500375d960c2fd0e2ab1",
    ),
}


def _world_digest(seq: SynthSequence) -> str:
    h = hashlib.sha1()
    for f in seq.world.faces:
        h.update(np.round(f.corners, 9).tobytes())
        h.update(f"{f.family}{f.seed}{f.shade:.9f}{f.object_id}".encode())
    for o in seq.world.objects:
        h.update(np.round(o.center, 9).tobytes())
        h.update(f"{o.kind}{o.family}{o.yaw:.9f}{o.size}{o.motif}".encode())
    return h.hexdigest()


@pytest.mark.parametrize(("preset", "split"), sorted(TODAY))
def test_level_none_reproduces_todays_world(preset: str, split: str) -> None:
    seq = make_sequence(preset, seed=3, n_frames=80, split=split, aliasing="none")
    assert seq.replicas == [] and seq.name == f"synth_{preset}_{split}_0003"
    world, image = TODAY[(preset, split)]
    assert _world_digest(seq) == world
    assert hashlib.sha1(seq.render(40).tobytes()).hexdigest() == image


def test_copies_are_exact_and_far_from_their_originals() -> None:
    seq = make_sequence("td2", seed=0, n_frames=80, split="val", aliasing="heavy")
    assert seq.name.endswith("_heavy") and len(seq.replicas) >= 4
    faces = {}
    for face in seq.world.faces:
        faces.setdefault(face.object_id, []).append(face)
    objects = {o.id: o for o in seq.world.objects}
    for replica in seq.replicas:
        assert len(replica.sources) == len(replica.copies) >= 1
        original = np.mean([objects[i].center for i in replica.sources], axis=0)
        assert np.linalg.norm(replica.apply(original) - original) >= MIN_SEPARATION_M
        for source, copy in zip(replica.sources, replica.copies, strict=True):
            a, b = faces[source], faces[copy]
            assert [(f.family, f.seed, f.shade) for f in a] == [(f.family, f.seed, f.shade) for f in b]
            for fa, fb in zip(a, b, strict=True):  # same geometry, moved rigidly
                np.testing.assert_allclose(replica.apply(fa.corners[:, :2]), fb.corners[:, :2], atol=1e-9)
                np.testing.assert_allclose(fa.corners[:, 2], fb.corners[:, 2])
    with pytest.raises(ValueError, match="aliasing"):
        add_replicas(seq.world, seq.network, "extreme", 0)
    assert set(ALIASING_LEVELS) == {"none", "moderate", "heavy"}


def _replica_views(seq: SynthSequence, limit: int) -> list[tuple[int, int]]:
    """Return frame pairs that see an original and its copy from the same relative viewpoint."""
    cams = np.array([seq.camera_pose(i) for i in range(seq.n_frames)])
    pos, forward = cams[:, :2, 3], cams[:, :2, 2]
    yaw = np.arctan2(forward[:, 1], forward[:, 0])
    objects = {o.id: o for o in seq.world.objects}
    pairs = []
    for replica in seq.replicas:
        source = np.mean([objects[i].center for i in replica.sources], axis=0)
        mapped = replica.apply(pos)
        for i in np.flatnonzero(np.linalg.norm(pos - source, axis=1) < 14.0)[::6]:
            turn = np.abs((yaw - yaw[i] - replica.rotation + np.pi) % (2 * np.pi) - np.pi)
            near = np.flatnonzero((np.linalg.norm(pos - mapped[i], axis=1) < 2.0) & (turn < np.radians(15)))
            if near.size:
                pairs.append((int(i), int(near[np.argmin(np.linalg.norm(pos[near] - mapped[i], axis=1))])))
    return pairs[:limit]


@pytest.mark.slow
def test_heavy_replicas_fool_ransac() -> None:
    from loopgnn_ros.core.features import create_extractor
    from loopgnn_ros.core.image import prepare_image
    from loopgnn_ros.core.verify import VerificationConfig, verify_pair

    seq = make_sequence("td2", seed=0, n_frames=1200, split="val", aliasing="heavy")
    pairs = _replica_views(seq, limit=4)
    assert pairs, "the drive passes no original and its copy from the same viewpoint"
    extractor = create_extractor("xfeat", max_keypoints=2048)
    K = seq.dataset.intrinsics.scaled(512, 512).matrix
    fooled = []
    for i, j in pairs:
        images = [prepare_image(seq.render(k), 512, 512, seq.dataset.valid_rows) for k in (i, j)]
        a, b = extractor.extract_batch(images)
        result = verify_pair(a, b, K, K, "cosine", VerificationConfig())
        apart = float(np.linalg.norm(seq.gt_poses[i][:3, 3] - seq.gt_poses[j][:3, 3]))
        if result.accepted and result.inlier_ratio >= 0.5 and apart >= 10.0:
            fooled.append((i, j, apart, result.inlier_ratio))
    assert fooled, f"no replica view pair of {pairs} was accepted by RANSAC"


def test_bag_records_the_generator_settings(tmp_path) -> None:
    seq = make_sequence("nclt", seed=1, n_frames=4, split="val", aliasing="moderate")
    report = write_synth_bag(seq, tmp_path / "moderate", progress=False)
    info = read_synth_info(report.path)
    assert info is not None and info["aliasing"] == "moderate" and info["seed"] == 1
    assert info["name"] == seq.name and info["frames"] == 4
    metadata = (report.path / "metadata.yaml").read_text()
    assert "loopgnn.synth" in metadata and json.dumps("moderate") in metadata.replace("\\", "")


def test_ground_patch_moves_the_ground_rigidly() -> None:
    from loopgnn_ros.data.synth.ground import GROUND_TEXEL_M, GroundPatch, apply_ground_patches

    rng = np.random.default_rng(0)
    texture = rng.integers(0, 255, (800, 800, 3)).astype(np.uint8)
    origin = np.array([-10.0, -5.0])
    angle, shift = np.pi / 2, np.array([12.0, -1.0])
    center_src = np.array([-3.0, 3.0])
    rot = np.array([[0.0, -1.0], [1.0, 0.0]])
    center_dst = rot @ center_src + shift
    patch = GroundPatch((float(center_dst[0]), float(center_dst[1])), 2.0, angle, (12.0, -1.0))
    out = apply_ground_patches(texture, origin, (patch,))

    def texel(xy: np.ndarray) -> tuple[int, int]:
        col, row = np.round((xy - origin) / GROUND_TEXEL_M).astype(int)
        return int(row), int(col)

    for offset in ([0.0, 0.0], [0.5, -0.3], [-0.8, 0.6]):  # inside the disc (1 m from its rim or more)
        src = center_src + offset
        moved, source = out[texel(rot @ src + shift)].astype(int), texture[texel(src)].astype(int)
        np.testing.assert_allclose(moved, source, atol=1)  # OpenCV's fixed-point bilinear warp
    far = center_dst + np.array([3.0, 0.0])  # outside the disc: untouched
    np.testing.assert_array_equal(out[texel(far)], texture[texel(far)])


def test_a_footprint_at_the_layout_edge_is_skipped_not_an_index_error() -> None:
    # train seed 3 places an object whose grown footprint ends one cell short of the raster's edge
    seq = make_sequence("td2", seed=3, n_frames=4, split="train", aliasing="heavy")
    assert len(seq.replicas) >= 4
