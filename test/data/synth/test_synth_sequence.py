"""Synthetic sequences: determinism, hood, keypoints, revisits, drift, aliasing, splits."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from loopgnn_ros.core.geometry import invert
from loopgnn_ros.data.datasets import load_dataset_config
from loopgnn_ros.data.synth import SynthFrame, SynthSequence, make_sequence
from loopgnn_ros.data.synth.generator import _hood
from loopgnn_ros.data.synth.textures import get_family, make_texture


def pair_stats(poses: np.ndarray, min_gap: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return distance, rotation angle (deg) and an index-gap mask over all frame pairs."""
    xyz = poses[:, :3, 3]
    dist = np.linalg.norm(xyz[:, None] - xyz[None], axis=2)
    rot = poses[:, :3, :3]
    trace = np.einsum("iab,jab->ij", rot, rot)
    angle = np.degrees(np.arccos(np.clip((trace - 1) / 2, -1, 1)))
    idx = np.arange(len(poses))
    return dist, angle, np.abs(idx[:, None] - idx[None]) > min_gap


@pytest.fixture(scope="module")
def td2_seq() -> SynthSequence:
    return make_sequence("td2", seed=3, n_frames=30)


@pytest.fixture(scope="module")
def nclt_seq() -> SynthSequence:
    return make_sequence(load_dataset_config("nclt"), seed=1, n_frames=30, split="val")


def test_same_seed_same_frames_and_different_seed_different(td2_seq: SynthSequence) -> None:
    a = td2_seq
    b = make_sequence("td2", seed=3, n_frames=30)
    c = make_sequence("td2", seed=4, n_frames=30)
    fa, fb = a.frame(5), b.frame(5)
    assert isinstance(fa, SynthFrame)
    assert np.array_equal(fa.image, fb.image)
    assert np.array_equal(a.gt_poses, b.gt_poses)
    assert np.array_equal(a.odom_poses, b.odom_poses)
    assert fa.stamp_ns == fb.stamp_ns
    assert not np.allclose(a.gt_poses, c.gt_poses)
    assert np.abs(fa.image.astype(int) - c.frame(5).image.astype(int)).mean() > 10


def test_frames_iterator_matches_contract(nclt_seq: SynthSequence) -> None:
    seq = nclt_seq
    config = seq.dataset
    frames = []
    for f in seq.frames():
        frames.append(f)
        if len(frames) == 3:
            break
    assert len(seq) == 30
    assert seq.trajectory == "route" and seq.split == "val" and seq.name == "synth_nclt_val_0001"
    for i, f in enumerate(frames):
        assert f.image.shape == (config.height, config.width, 3) and f.image.dtype == np.uint8
        assert f.gt_pose.shape == (4, 4) and f.odom_pose.shape == (4, 4) and f.odom_twist.shape == (6,)
        assert f.stamp_ns == frames[0].stamp_ns + round(i * 1e9 / config.frame_rate_hz)
    assert np.allclose(frames[0].odom_pose[:2, 3], 0.0)


def test_twist_integrates_to_the_odometry_motion() -> None:
    seq = make_sequence("td2", seed=0, n_frames=80)
    dt = 1.0 / seq.dataset.frame_rate_hz
    odom, twist = seq.odom_poses, seq.odom_twists
    for k in (5, 40, 70):
        rel = invert(odom[k]) @ odom[k + 1]
        assert np.allclose(rel[:3, 3], twist[k, :3] * dt, atol=1e-9)
    speed = np.linalg.norm(twist[:, :3], axis=1)
    assert speed.min() > 1.0
    assert speed.max() < 6.5
    assert speed.max() - speed.min() > 0.3  # speed changes


def test_camera_pose_uses_the_dataset_extrinsic() -> None:
    seq = make_sequence("td2", seed=0, n_frames=5)
    assert np.allclose(seq.camera_pose(2), seq.gt_poses[2] @ seq.dataset.body_t_camera)


def test_hood_is_drawn_only_in_the_hood_rows(td2_seq: SynthSequence) -> None:
    config = load_dataset_config("td2")
    row0, _, mask = _hood(config.width, config.height, config.valid_rows)
    assert row0 == config.valid_rows
    rows = row0 + np.nonzero(mask.any(axis=1))[0]
    assert rows.min() >= config.valid_rows and rows.max() == config.height - 1
    image = td2_seq.frame(1).image
    hood = image[config.valid_rows + 30 :, 300:700]
    scene = image[: config.valid_rows]
    assert hood.mean() < 75 and hood.std() < 15
    assert scene.std() > 25


def test_nclt_has_no_hood(nclt_seq: SynthSequence) -> None:
    image = nclt_seq.frame(0).image
    assert image[-40:].std() > 10  # ground, not a flat hood


@pytest.mark.parametrize("dataset", ["td2", "nclt"])
def test_frames_have_keypoints_for_orb_and_sift(
    dataset: str, td2_seq: SynthSequence, nclt_seq: SynthSequence
) -> None:
    seq = td2_seq if dataset == "td2" else nclt_seq
    config = seq.dataset
    image = seq.frame(20).image.copy()
    image[config.valid_rows :] = 0
    prepared = cv2.resize(image, (512, 512), interpolation=cv2.INTER_AREA)
    grey = cv2.cvtColor(prepared, cv2.COLOR_RGB2GRAY)
    orb = cv2.ORB_create(nfeatures=2000).detect(grey, None)
    sift = cv2.SIFT_create().detect(grey, None)
    assert len(orb) > 300
    assert len(sift) > 200


@pytest.mark.parametrize(
    ("dataset", "trajectory"), [("td2", "figure8"), ("td2", "reverse_loop"), ("nclt", "route")]
)
def test_laps_revisit_places(dataset: str, trajectory: str) -> None:
    seq = make_sequence(dataset, seed=0, n_frames=1000, trajectory=trajectory)
    dist, angle, gap = pair_stats(seq.gt_poses, min_gap=150)
    loops = (dist < 4.0) & (angle < 30.0) & gap
    assert loops.sum() > 100
    if trajectory != "figure8":  # driven the other way: close but not a loop by the 30 deg rule
        assert ((dist < 4.0) & (angle > 150.0) & gap).sum() > 100


def test_odometry_drifts_like_vio() -> None:
    seq = make_sequence("nclt", seed=0, n_frames=1000)
    gt, odom = seq.gt_poses, seq.odom_poses
    aligned = (gt[0] @ invert(odom[0]))[None] @ odom
    err = np.linalg.norm(aligned[:, :3, 3] - gt[:, :3, 3], axis=1)
    path = np.linalg.norm(np.diff(gt[:, :3, 3], axis=0), axis=1).sum()
    assert 0.005 * path < err[-1] < 0.10 * path
    assert err[500:].mean() > err[:500].mean()
    assert err[:20].max() < 0.5
    # roll and pitch stay observable: small tilt error
    tilt_err = np.abs(np.arcsin(np.clip(odom[:, 2, 0], -1, 1)) - np.arcsin(np.clip(gt[:, 2, 0], -1, 1)))
    assert np.degrees(tilt_err).max() < 1.0


def test_td2_odometry_drifts_several_metres_over_laps() -> None:
    seq = make_sequence("td2", seed=0, n_frames=1000)
    gt, odom = seq.gt_poses, seq.odom_poses
    aligned = (gt[0] @ invert(odom[0]))[None] @ odom
    err = np.linalg.norm(aligned[:, :3, 3] - gt[:, :3, 3], axis=1)
    assert 2.0 < err.max() < 30.0


def test_perceptual_aliasing_by_construction() -> None:
    world = make_sequence("td2", seed=0, n_frames=10).world
    by_family: dict[str, list[np.ndarray]] = {}
    for obj in world.objects:
        by_family.setdefault(obj.family, []).append(obj.center)
    far_apart = [
        fam
        for fam, centers in by_family.items()
        if max(np.linalg.norm(a - b) for a in centers for b in centers) > 30.0
    ]
    assert len(far_apart) >= 3
    motifs = {}
    for obj in world.objects:
        if obj.motif >= 0:
            motifs.setdefault(obj.motif, set()).add(tuple(np.round(obj.center)))
    assert any(len(v) >= 4 for v in motifs.values())  # a motif placed at two places or more
    # two placements of one family look alike but are not the same texture
    fam = get_family("brick_red")
    a, b = make_texture(fam, 1, 8.0, 5.0), make_texture(fam, 2, 8.0, 5.0)
    assert np.abs(a[..., :3].astype(float).mean((0, 1)) - b[..., :3].astype(float).mean((0, 1))).max() < 20
    assert np.abs(a.astype(int) - b.astype(int)).mean() > 15


def test_splits_have_different_layouts_and_shared_families() -> None:
    train = make_sequence("td2", seed=0, n_frames=10, split="train")
    test = make_sequence("td2", seed=0, n_frames=10, split="test")
    assert not np.allclose(train.gt_poses[:, :3, 3], test.gt_poses[:, :3, 3])
    centers_train = {tuple(np.round(o.center, 1)) for o in train.world.objects}
    centers_test = {tuple(np.round(o.center, 1)) for o in test.world.objects}
    assert not centers_train & centers_test
    fam_train = {o.family for o in train.world.objects}
    fam_test = {o.family for o in test.world.objects}
    assert len(fam_train & fam_test) >= 6


def test_world_layout_does_not_depend_on_frame_count() -> None:
    short = make_sequence("td2", seed=5, n_frames=10)
    long = make_sequence("td2", seed=5, n_frames=300)
    assert [o.center.tolist() for o in short.world.objects] == [o.center.tolist() for o in long.world.objects]
    assert np.allclose(short.gt_poses[:5, :3, 3], long.gt_poses[:5, :3, 3], atol=1.0)


def test_bad_arguments_are_rejected() -> None:
    with pytest.raises(ValueError, match="split"):
        make_sequence("td2", seed=0, n_frames=5, split="dev")
    with pytest.raises(ValueError, match="trajectory"):
        make_sequence("td2", seed=0, n_frames=5, trajectory="spiral")
    with pytest.raises(ValueError, match="n_frames"):
        make_sequence("td2", seed=0, n_frames=0)
    with pytest.raises(IndexError):
        make_sequence("td2", seed=0, n_frames=5).render(5)


def test_occluders_move_between_laps_and_show_up_in_images() -> None:
    seq = make_sequence("td2", seed=0, n_frames=10)
    world = seq.world
    assert len(world.occluders) >= 4
    occ = world.occluders[0]
    k0, off0 = occ.state_at(0.0)
    k1, off1 = occ.state_at(occ.period_s)
    assert k0 != k1 or not np.allclose(off0, off1)
    before = np.vstack([f.corners for f in world.faces_at(0.0)])
    later = np.vstack([f.corners for f in world.faces_at(45.0)])
    assert before.shape == later.shape
    assert np.linalg.norm(before - later, axis=1).max() > 1.0
    # a camera looking at an occluder's first anchor sees it at the anchor's time only
    from loopgnn_ros.core.geometry import BODY_T_OPTICAL
    from loopgnn_ros.data.synth.render import Renderer

    renderer = Renderer(world, seq.dataset.intrinsics.scaled(256, 136))
    target = occ.anchors[k0] + off0
    yaw = occ.yaws[k0] + np.pi / 2  # look at the front from 3 m away
    pose = np.eye(4)
    pose[:3, :3] = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
    pose[:3, 3] = [*(target - 3.0 * np.array([np.cos(yaw), np.sin(yaw)])), 0.0]
    cam = pose @ BODY_T_OPTICAL
    cam[2, 3] = 1.2
    t_other = next(t for t in np.arange(0, 200, 1.0) if occ.state_at(float(t))[0] != k0)
    with_occ = renderer.render(cam, 0.0).astype(int)
    without = renderer.render(cam, float(t_other)).astype(int)
    diff = np.abs(with_occ - without).sum(axis=2)
    assert diff[30:110, 113:143].mean() > 30  # the occluder in the middle of the view
    assert diff[:, :60].mean() < 5  # the rest of the scene is unchanged
