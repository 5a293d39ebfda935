"""Calc (whole-image auto-encoder): HOG and warps known-answer, training, invariance, checkpoints, its row."""

from __future__ import annotations

import json
import shlex
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from loopgnn_ros.learn.image_sets import INPUT_SIZE, ImageSet, resize_for_network
from loopgnn_ros.learn.whole_image import load_describer, shipped_whole_image_path
from loopgnn_ros.learn.whole_image.calc import CalcConfig, CalcDescriber, CalcEncoder
from loopgnn_ros.learn.whole_image.calc_train import CalcTrainConfig, train_calc
from loopgnn_ros.learn.whole_image.hog import HOG_BINS, HOG_BLOCKS, HOG_DIM, hog_descriptors
from loopgnn_ros.learn.whole_image.validation import place_recall_at_1
from loopgnn_ros.learn.whole_image.warp import random_homography, warp_image

W, H = INPUT_SIZE


def _scene(seed: int) -> np.ndarray:
    """Return a 120 x 160 RGB image of random rectangles and circles (a place)."""
    rng = np.random.default_rng(seed)
    img = np.full((H, W, 3), 100, np.uint8)
    for _ in range(25):
        x, y = int(rng.integers(0, W)), int(rng.integers(0, H))
        colour = tuple(int(c) for c in rng.integers(0, 256, 3))
        if rng.random() < 0.5:
            cv2.circle(img, (x, y), int(rng.integers(4, 16)), colour, -1)
        else:
            cv2.rectangle(
                img, (x, y), (x + int(rng.integers(6, 30)), y + int(rng.integers(6, 30))), colour, -1
            )
    return img


def _blocks(image: np.ndarray) -> np.ndarray:
    return hog_descriptors(image[None])[0].reshape(HOG_BLOCKS[1], HOG_BLOCKS[0], 4, HOG_BINS)


def test_hog_known_answers() -> None:
    assert HOG_DIM == 19 * 14 * 4 * 9 == 9576
    flat = np.full((H, W), 128, np.uint8)
    assert not hog_descriptors(flat[None]).any()  # no gradient, no votes
    vertical = flat.copy()
    vertical[:, 84:] = 220  # a vertical edge between columns 83 and 84: gradient along x, 0 degrees
    block = _blocks(vertical)[6, 9]  # the blocks over the edge (cells 9 and 10 across)
    assert np.allclose(block.sum(axis=0)[[0, 8]], block.sum(axis=0)[0]) and block.sum() > 0
    assert np.allclose(block.sum(axis=0)[1:8], 0)  # 0 degrees votes half to the 10 and half to the 170 bin
    assert np.isclose(np.linalg.norm(block), 1.0, atol=1e-4)  # L2-Hys normalised
    assert not _blocks(vertical)[6, 0].any()  # far from the edge: nothing
    horizontal = flat.copy()
    horizontal[60:] = 220  # gradient along y: 90 degrees, between the 80 and 100 bins
    hblock = _blocks(horizontal)[6, 9].sum(axis=0)
    assert np.isclose(hblock[4], hblock.max()) and np.allclose(np.delete(hblock, 4), 0)
    with pytest.raises(ValueError, match="uint8"):
        hog_descriptors(np.zeros((1, 64, 64), np.uint8))


def test_warps_known_answers() -> None:
    rng = np.random.default_rng(0)
    np.testing.assert_allclose(random_homography(rng, W, H, 0.0), np.eye(3), atol=1e-9)
    image = cv2.cvtColor(_scene(1), cv2.COLOR_RGB2GRAY)
    np.testing.assert_array_equal(warp_image(image, np.eye(3)), image)
    for _ in range(20):  # every corner lands within max_shift of where it was
        hom = random_homography(rng, W, H, 0.1)
        corners = np.array([[0, 0, 1], [W - 1, 0, 1], [W - 1, H - 1, 1], [0, H - 1, 1]], float).T
        moved = hom @ corners
        shift = np.abs(moved[:2] / moved[2] - corners[:2])
        assert np.all(shift[0] <= 0.1 * W + 1e-6) and np.all(shift[1] <= 0.1 * H + 1e-6)
    shift_x = np.array([[1, 0, 5], [0, 1, 0], [0, 0, 1]], float)  # 5 px to the right
    np.testing.assert_array_equal(warp_image(image, shift_x)[:, 5:], image[:, :-5])
    with pytest.raises(ValueError, match="max_shift"):
        random_homography(rng, W, H, 0.5)


def _tiny_sets(n_places: int = 12, views: int = 3) -> list[ImageSet]:
    """Return one sequence of ``n_places`` places seen ``views`` times (shifted), positions 20 m apart."""
    images, positions = [], []
    for view in range(views):
        for place in range(n_places):
            image = np.roll(_scene(place), 3 * view, axis=1)
            images.append(image)
            positions.append([20.0 * place, 0.0, 0.0])
    return [ImageSet("tiny", np.stack(images), np.array(positions))]


def test_calc_loss_goes_down_and_the_best_epoch_is_kept() -> None:
    torch.manual_seed(0)
    config = CalcTrainConfig(
        epochs=10, batch_size=8, patience=0, network=CalcConfig(conv1=16, conv2=32, hidden=64)
    )
    describer = train_calc(_tiny_sets(), [], config, progress=False)
    meta = describer.meta
    assert meta["epochs_run"] == 10 and meta["best_epoch"] == 9  # no validation: the last epoch
    assert meta["train_loss_best"] < 0.8 * meta["train_loss_first"]
    out = describer.describe(_tiny_sets()[0].images)
    assert out.shape == (36, config.network.descriptor_dim) == (36, 1064) and out.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(out, axis=1), 1.0, atol=1e-5)
    np.testing.assert_array_equal(out, describer.describe(_tiny_sets()[0].images))  # deterministic
    with pytest.raises(ValueError, match="no training images"):
        train_calc([], [], config, progress=False)


def test_place_recall_known_answer() -> None:
    positions = np.array([[0, 0, 0], [50, 0, 0], [0, 1, 0], [50, 1, 0]], float)  # places A B A B
    good = np.array([[1, 0], [0, 1], [1, 0], [0, 1]], np.float32)
    bad = np.array([[1, 0], [0, 1], [0, 1], [1, 0]], np.float32)  # keyframes 0 and 3 look alike
    assert place_recall_at_1(good, positions, exclude=1) == 1.0
    # queries 0 and 3 pick the other place; 1 and 2 have one keyframe outside their window, the right one
    assert place_recall_at_1(bad, positions, exclude=1) == 0.5
    assert np.isnan(place_recall_at_1(good, positions, exclude=5))  # nothing outside the recent window


def test_checkpoint_round_trip_loads_with_weights_only(tmp_path: Path) -> None:
    torch.manual_seed(1)
    config = CalcConfig(conv1=8, conv2=16, hidden=32)
    describer = CalcDescriber(CalcEncoder(config), config, {"note": "test"})
    images = _tiny_sets(4, 1)[0].images
    for half, atol in ((False, 0.0), (True, 2e-3)):
        path = tmp_path / f"calc_{half}.pt"
        torch.save(describer.to_checkpoint(half=half), path)
        raw = torch.load(path, weights_only=True)
        assert raw["model"] == "calc" and raw["meta"] == {"note": "test"}
        loaded = load_describer(path)
        assert isinstance(loaded, CalcDescriber) and loaded.config == config
        np.testing.assert_allclose(loaded.describe(images), describer.describe(images), atol=atol)
    torch.save({"model": "something-else"}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="not a calc or loopcnn"):
        load_describer(tmp_path / "other.pt")
    (tmp_path / "broken.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="not a readable checkpoint"):
        load_describer(tmp_path / "broken.pt")


@pytest.mark.parametrize(("model", "max_bytes"), [("calc", 1_000_000), ("loopcnn", 2_000_000)])
def test_shipped_whole_image_models_are_small_and_invariant_to_small_warps(
    model: str, max_bytes: int
) -> None:
    """The shipped checkpoints: a place under small warps stays nearer itself than other places."""
    path = shipped_whole_image_path(model)
    assert path.is_file() and path.stat().st_size < max_bytes
    describer = load_describer(path)
    assert describer.name == model and describer.meta["train_sequences"] and describer.meta["best_epoch"] > 0
    from loopgnn_ros.core.image import prepare_image
    from loopgnn_ros.data.synth import make_sequence

    sequence = make_sequence("td2", seed=5, n_frames=400, split="test")
    config = sequence.dataset
    places = [
        resize_for_network(
            prepare_image(sequence.frame(i).image, config.prepare_width, config.prepare_height)
        )
        for i in range(0, 400, 80)
    ]
    rng = np.random.default_rng(3)
    warped = [
        np.stack([warp_image(p[:, :, c], random_homography(rng, W, H, 0.05)) for c in range(3)], axis=2)
        for p in places
    ]  # the same warp per channel would be better, but per-channel warps are harder: still near
    a, b = describer.describe(np.stack(places)), describer.describe(np.stack(warped))
    sim = a @ b.T
    assert np.all(np.argmax(sim, axis=1) == np.arange(len(places))), sim.round(3)


@pytest.mark.parametrize("model", ["calc", "loopcnn"])
def test_whole_image_rows_through_the_evaluator(model: str, tmp_path: Path) -> None:
    """Both rows of ``loopgnn evaluate``, under both protocols, with the JSON contract of every row."""
    from test_evaluate import _check_metrics, make_loop_sequence

    from loopgnn_ros.learn.evaluate import CLOSURE_KEYS, evaluate
    from loopgnn_ros.learn.methods import EvalSettings, create_method

    sequence = make_loop_sequence()
    for protocol in ("online", "paper"):
        settings = EvalSettings(protocol=protocol, progress=False)  # the shipped checkpoint
        result = evaluate([sequence], [create_method(model), create_method("vlad")], settings)
        runs = result.sequences[0].runs  # the same VLAD-retrieved pairs, ranked by another score
        assert runs[model].pairs.keys() == runs["vlad"].pairs.keys()
        data = result.to_json()
        row = data["sequences"][sequence.name][model]
        _check_metrics(row)
        assert row["pairs_scored"] > 0 and row["pairs_verified"] == 0 and row["rpe_deg"] is None
        assert all(row[k] is None for k in CLOSURE_KEYS)
        json.dumps(data, allow_nan=False)
    missing = EvalSettings(checkpoints=((model, tmp_path / "nope.pt"),), progress=False)
    skipped = evaluate([sequence], [create_method(model)], missing).to_json()["skipped"]
    assert f"loopgnn train --model {model}" in skipped[sequence.name][model]


def test_train_command_writes_a_calc_checkpoint_the_evaluator_loads(tmp_path: Path) -> None:
    """``loopgnn train --model calc`` on a short synthetic world: a checkpoint ``--calc-checkpoint`` takes."""
    from loopgnn_ros.cli import main

    out = tmp_path / "calc.pt"
    args = ["train", "--model", "calc", "--synthetic", "td2", "--frames", "120", "--train-seeds", "0"]
    args += [
        "--val-seeds",
        "100",
        "--epochs",
        "1",
        "--cache-dir",
        str(tmp_path),
        "--no-progress",
        "--out",
        str(out),
    ]
    assert main(args) == 0
    describer = load_describer(out)
    assert isinstance(describer, CalcDescriber) and describer.meta["epochs_run"] == 1
    assert (
        describer.meta["train_sequences"] == ["synth-td2-train-0-120"] and describer.meta["train_images"] > 10
    )
    assert describer.meta["command"] == shlex.join(["loopgnn", *args])  # the command that trained it
    assert list(tmp_path.glob("synth-td2-train-0-120-images160.npz"))  # the keyframes were cached
