import cv2
import numpy as np

from loopgnn_ros.cli import main
from loopgnn_ros.core.vlad import VladVocabulary


def _write_images(folder, n=6):
    rng = np.random.default_rng(0)
    folder.mkdir()
    for i in range(n):
        img = cv2.resize(
            rng.integers(0, 256, (40, 40, 3), dtype=np.uint8), (160, 160), interpolation=cv2.INTER_NEAREST
        )
        cv2.imwrite(str(folder / f"{i:03d}.png"), img)


def test_fit_vocab_on_image_folder(tmp_path):
    _write_images(tmp_path / "imgs")
    out = tmp_path / "vocab.npz"
    code = main(
        [
            "fit-vocab",
            str(tmp_path / "imgs"),
            "--extractor",
            "orb",
            "--clusters",
            "4",
            "--batch-size",
            "4",
            "--out",
            str(out),
        ]
    )
    assert code == 0
    vocab = VladVocabulary.load(out)
    assert vocab.extractor == "orb" and vocab.binary and vocab.metric == "euclidean"
    assert vocab.centers.shape == (4, 256)


def test_fit_vocab_without_inputs_fails(tmp_path):
    assert main(["fit-vocab", "--out", str(tmp_path / "v.npz")]) == 2
    assert not (tmp_path / "v.npz").exists()


def test_fit_vocab_bow_writes_a_tree_the_bow_baseline_loads(tmp_path):
    from loopgnn_ros.core.features import create_extractor
    from loopgnn_ros.learn.methods.bow import BowVocabulary

    _write_images(tmp_path / "imgs")
    out = tmp_path / "bow.npz"
    # --bow always uses ORB, whatever --extractor says
    argv = ["fit-vocab", str(tmp_path / "imgs"), "--bow", "--extractor", "xfeat", "--out", str(out)]
    assert main(argv) == 0
    tree = BowVocabulary.load(out)
    assert 1 < tree.n_words <= 1000
    image = cv2.imread(str(tmp_path / "imgs" / "000.png"))
    descriptors = create_extractor("orb", max_keypoints=500).extract(image).descriptors
    words = tree.transform_batch([descriptors])
    assert words.shape == (1, tree.n_words) and np.isclose(np.linalg.norm(words[0], ord=1), 1.0)


def test_fit_vocab_saves_a_pca_and_keep_centres_refits_only_it(tmp_path):
    from loopgnn_ros.core.detector import vocabulary_sha

    _write_images(tmp_path / "imgs", n=8)
    first, second = tmp_path / "v.npz", tmp_path / "w.npz"
    argv = ["fit-vocab", str(tmp_path / "imgs"), "--extractor", "orb", "--clusters", "4"]
    assert main([*argv, "--pca-dim", "3", "--out", str(first)]) == 0
    vocab = VladVocabulary.load(first)
    assert vocab.projection is not None and vocab.projection.dim == 3 and not vocab.projection.whiten
    assert vocab.projection.input_dim == vocab.dim == 4 * 256
    # refit only the projection (whitened, 5-D) on the same frames: the centres and their sha stay
    assert (
        main([*argv, "--keep-centres", str(first), "--pca-dim", "5", "--whiten", "--out", str(second)]) == 0
    )
    kept = VladVocabulary.load(second)
    np.testing.assert_array_equal(kept.centers, vocab.centers)
    assert vocabulary_sha(kept) == vocabulary_sha(vocab)
    assert kept.projection is not None and kept.projection.dim == 5 and kept.projection.whiten
    # the leading directions of the same data agree up to sign and whitening scale
    cos = np.abs(np.sum(kept.projection.components[:, :3] * vocab.projection.components, axis=0))
    cos /= np.linalg.norm(kept.projection.components[:, :3], axis=0) * np.linalg.norm(
        vocab.projection.components, axis=0
    )
    np.testing.assert_allclose(cos, 1.0, atol=1e-3)
