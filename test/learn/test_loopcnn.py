from dataclasses import replace

import cv2
import numpy as np
import pytest
import torch

from loopgnn_ros.learn.image_sets import INPUT_SIZE, ImageSet
from loopgnn_ros.learn.whole_image import load_describer
from loopgnn_ros.learn.whole_image.loopcnn import (
    AugmentSettings,
    LoopCnnDescriber,
    LoopCnnTrainConfig,
    fit_pca_whitening,
    whiten,
)
from loopgnn_ros.learn.whole_image.loopcnn_train import augment, place_cells, train_loopcnn

W, H = INPUT_SIZE
N_PLACES, PER_PLACE, STEP_PX = 4, 12, 8
PLACE_SPACING_M = 30.0


def _scene(rng: np.random.Generator) -> np.ndarray:
    """A wide canvas of random rectangles, circles and lines on a coloured gradient: one place."""
    width = W + PER_PLACE * STEP_PX + 16
    ramp = np.linspace(0.0, 1.0, width)[None, :, None]
    low, high = rng.uniform(0, 255, 3), rng.uniform(0, 255, 3)
    canvas = np.broadcast_to(low + (high - low) * ramp, (H, width, 3)).astype(np.uint8).copy()
    for _ in range(14):
        colour = tuple(int(c) for c in rng.integers(0, 256, 3))
        x, y = int(rng.integers(0, width)), int(rng.integers(0, H))
        kind = rng.integers(0, 3)
        if kind == 0:
            cv2.rectangle(
                canvas, (x, y), (x + int(rng.integers(10, 50)), y + int(rng.integers(10, 50))), colour, -1
            )
        elif kind == 1:
            cv2.circle(canvas, (x, y), int(rng.integers(5, 25)), colour, -1)
        else:
            cv2.line(canvas, (x, y), (int(rng.integers(0, width)), int(rng.integers(0, H))), colour, 3)
    return canvas


def _view(scene: np.ndarray, offset: int, gain: float = 1.0) -> np.ndarray:
    crop = scene[:, offset : offset + W].astype(np.float32) * gain
    return np.clip(crop, 0, 255).astype(np.uint8)


@pytest.fixture(scope="module")
def scenes():
    rng = np.random.default_rng(7)
    return [_scene(rng) for _ in range(N_PLACES)]


def _sequence(name: str, scenes, order: list[int], offset0: int = 0) -> ImageSet:
    """Keyframes sliding across the places in ``order``, 0.3 m apart, places 30 m apart."""
    images, positions = [], []
    for place in order:
        for j in range(PER_PLACE):
            images.append(_view(scenes[place], offset0 + j * STEP_PX))
            positions.append([PLACE_SPACING_M * place + 0.3 * j, 0.05 * j, 0.0])
    return ImageSet(name, np.stack(images), np.asarray(positions, dtype=np.float64))


CONFIG = LoopCnnTrainConfig(
    epochs=8,
    lr=3e-3,
    batch_size=16,
    widths=(8, 16, 16),
    feature_dim=32,
    pca_dim=N_PLACES - 1,  # the classes span N_PLACES - 1 directions; whitening more amplifies noise
    patience=0,
    val_min_gap=2 * PER_PLACE,
)


@pytest.fixture(scope="module")
def trained(scenes):
    train = [_sequence("tiny-train", scenes, list(range(N_PLACES)))]
    # the validation sequence revisits place 0 after the others, seen from a slightly different offset
    val = [_sequence("tiny-val", scenes, [0, 1, 2, 3, 0], offset0=STEP_PX // 2)]
    return train_loopcnn(train, val, CONFIG, progress=False)


def test_training_loss_goes_down(trained):
    losses = [row["loss"] for row in trained.meta["history"]]
    assert len(losses) == CONFIG.epochs
    assert losses[-1] < 0.7 * losses[0]
    assert trained.meta["classes"] == N_PLACES
    recalls = [row["val_recall_at_1"] for row in trained.meta["history"]]
    assert 0.0 <= trained.meta["val_recall_at_1"] <= 1.0
    assert trained.meta["val_recall_at_1"] == max(recalls)  # the best epoch is kept
    assert trained.meta["val_sequences"] == ["tiny-val"]


def test_without_validation_the_last_epoch_is_kept(scenes):
    train = [_sequence("tiny-train", scenes, list(range(N_PLACES)))]
    describer = train_loopcnn(train, [], replace(CONFIG, epochs=2), progress=False)
    assert describer.meta["best_epoch"] == 2
    assert np.isnan(describer.meta["val_recall_at_1"])


def test_pca_whitening_known_answer():
    rng = np.random.default_rng(0)
    q, _ = np.linalg.qr(rng.normal(size=(6, 6)))
    variances = np.array([16.0, 9.0, 4.0, 1.0, 0.25, 0.01])
    features = rng.normal(size=(20000, 6)) * np.sqrt(variances) @ q.T + 5.0
    mean, projection = fit_pca_whitening(features, 4)
    np.testing.assert_allclose(mean, 5.0, atol=0.1)
    white = (features - mean) @ projection
    np.testing.assert_allclose(np.cov(white.T), np.eye(4), atol=0.03)
    # the columns are the top principal directions scaled by 1 / sigma
    np.testing.assert_allclose(np.linalg.norm(projection, axis=0), 1.0 / np.sqrt(variances[:4]), rtol=0.03)
    np.testing.assert_allclose(np.abs(projection[:, 0]) * 4.0, np.abs(q[:, 0]), atol=0.02)
    out = whiten(
        torch.as_tensor(features[:10], dtype=torch.float32),
        torch.as_tensor(mean),
        torch.as_tensor(projection),
    )
    np.testing.assert_allclose(torch.linalg.norm(out, dim=1).numpy(), 1.0, rtol=1e-5)
    with pytest.raises(ValueError, match="PCA dimension"):
        fit_pca_whitening(features[:3], 4)


def test_place_cells_known_answer():
    xy = [[1, 1, 0]] * 5 + [[12, 1, 0]] * 2 + [[1, 15, 0]] * 4 + [[np.nan] * 3]
    images = np.zeros((len(xy), H, W, 3), dtype=np.uint8)
    a = ImageSet("a", images, np.asarray(xy, dtype=np.float64))
    b = ImageSet("b", images[:5], np.asarray(xy[:5], dtype=np.float64))
    labels = place_cells([a, b], cell_m=10.0, min_images=3)
    # a: cells (0,0) x5 and (0,1) x4 kept, (1,0) x2 dropped, NaN unlabelled; b: its own class
    assert labels.n_classes == 3
    np.testing.assert_array_equal(labels.set_index, [0] * 9 + [1] * 5)
    np.testing.assert_array_equal(labels.image_index, [0, 1, 2, 3, 4, 7, 8, 9, 10, 0, 1, 2, 3, 4])
    np.testing.assert_array_equal(labels.label, [0] * 5 + [1] * 4 + [2] * 5)
    with pytest.raises(ValueError, match="min_cell_images"):
        place_cells([a], cell_m=10.0, min_images=50)


def test_place_cells_heading_bins():
    # out along +x and back along -x inside one 10 m cell: one place, two views of it
    x = np.concatenate([np.arange(10) * 0.5, 4.75 - np.arange(10) * 0.5])
    positions = np.column_stack([x, np.zeros((20, 2))])
    image_set = ImageSet("a", np.zeros((20, H, W, 3), dtype=np.uint8), positions)
    assert place_cells([image_set], cell_m=10.0, min_images=3).n_classes == 1
    labels = place_cells([image_set], cell_m=10.0, min_images=3, heading_bins=4)
    assert labels.n_classes == 2
    out, back = labels.label[labels.image_index < 9], labels.label[labels.image_index > 10]
    assert len(set(out)) == 1 and len(set(back)) == 1 and out[0] != back[0]


def test_augment_changes_images_a_little(scenes):
    images = np.stack([_view(scenes[0], 0), _view(scenes[1], 0)])
    out = augment(images, AugmentSettings(), np.random.default_rng(0))
    assert out.shape == images.shape and out.dtype == np.float32
    assert out.min() >= 0.0 and out.max() <= 255.0
    assert np.abs(out - images).mean() > 1.0
    same = np.corrcoef(out[0].ravel(), images[0].ravel())[0, 1]
    other = np.corrcoef(out[0].ravel(), images[1].ravel())[0, 1]
    assert same > other


def test_describer_output(trained, scenes):
    images = np.stack([_view(scenes[p], 3) for p in range(N_PLACES)])
    d = trained.describe(images)
    assert d.shape == (N_PLACES, CONFIG.pca_dim) and d.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, rtol=1e-5)
    np.testing.assert_array_equal(trained.describe(images), d)  # deterministic
    np.testing.assert_allclose(trained.describe(images[:1]), d[:1], atol=1e-5)  # batch-independent
    assert trained.describe(images[:0]).shape == (0, CONFIG.pca_dim)
    with pytest.raises(ValueError, match="uint8"):
        trained.describe(images.astype(np.float32))
    with pytest.raises(ValueError, match="resize_for_network"):
        trained.describe(images[:, :60])


def test_checkpoint_round_trip(trained, scenes, tmp_path):
    path = tmp_path / "loopcnn.pt"
    torch.save(trained.to_checkpoint(), path)
    raw = torch.load(path, weights_only=True)
    assert raw["model"] == "loopcnn"
    assert all(v.dtype == torch.float16 for v in raw["state_dict"].values() if v.is_floating_point())
    loaded = load_describer(path)
    assert isinstance(loaded, LoopCnnDescriber)
    assert loaded.name == "loopcnn" and loaded.meta["classes"] == N_PLACES
    images = np.stack([_view(scenes[p], 5) for p in range(N_PLACES)])
    np.testing.assert_array_equal(loaded.describe(images), trained.describe(images))
    with pytest.raises(ValueError, match="not a loopcnn checkpoint"):
        LoopCnnDescriber.from_checkpoint({"model": "calc"})


def test_descriptor_invariant_to_small_changes(trained, scenes):
    # an unseen offset between two training views, 15 % brighter, against the other places
    anchors = trained.describe(np.stack([_view(scenes[p], 2 * STEP_PX) for p in range(N_PLACES)]))
    moved = trained.describe(np.stack([_view(scenes[p], 2 * STEP_PX + 5, 1.15) for p in range(N_PLACES)]))
    similarity = anchors @ moved.T
    same = np.diag(similarity)
    other = np.where(np.eye(N_PLACES, dtype=bool), -np.inf, similarity)
    assert (same > other.max(axis=1)).all()  # each anchor's nearest moved image is its own
    assert (same > other.max(axis=0)).all()  # each moved image's nearest anchor is its own
    assert (same - other.max(axis=1)).min() > 0.3
