import numpy as np
import pytest

from loopgnn_ros.learn.methods.bow import BowVocabulary, bow_similarity, hamming_distances


def _noisy(proto: np.ndarray, n: int, flips: int, rng: np.random.Generator) -> np.ndarray:
    bits = np.unpackbits(np.repeat(proto[None], n, axis=0), axis=1)
    for row in bits:
        row[rng.choice(bits.shape[1], flips, replace=False)] ^= 1
    return np.packbits(bits, axis=1)


@pytest.fixture(scope="module")
def world():
    rng = np.random.default_rng(3)
    protos = rng.integers(0, 256, size=(6, 32), dtype=np.uint8)
    # image type A uses prototypes 0-2, type B 3-5; 8 training images of each
    images = []
    for i in range(16):
        group = protos[:3] if i % 2 == 0 else protos[3:]
        images.append(np.concatenate([_noisy(p, 40, 6, rng) for p in group]))
    vocab = BowVocabulary.fit(images, branching=3, depth=2, seed=0)
    return rng, protos, images, vocab


def test_hamming_known_answer():
    a = np.array([[0b00000000, 0xFF], [0b10101010, 0x00]], dtype=np.uint8)
    b = np.array([[0b00000001, 0xFF]], dtype=np.uint8)
    np.testing.assert_array_equal(hamming_distances(a, b), [[1], [5 + 8]])


def test_tree_shape_and_words(world):
    _, _, images, vocab = world
    assert 6 <= vocab.n_words <= 9
    words = vocab.words(images[0])
    assert words.min() >= 0 and words.max() < vocab.n_words
    # noisy copies of one prototype land in one word; different prototypes in different words
    per_proto = [np.bincount(words[40 * j : 40 * (j + 1)]).argmax() for j in range(3)]
    assert len(set(per_proto)) == 3
    for j in range(3):
        assert np.mean(words[40 * j : 40 * (j + 1)] == per_proto[j]) > 0.95


def test_idf_and_l1_score(world):
    rng, protos, images, vocab = world
    # every word occurs in half of the 16 training images: idf = log 2 for each used word
    used = np.unique(np.concatenate([vocab.words(d) for d in images]))
    np.testing.assert_allclose(vocab.idf[used], np.log(2.0), rtol=0.2)
    va = vocab.transform(_noisy(protos[0], 50, 6, rng))
    vb = vocab.transform(np.concatenate([_noisy(p, 20, 6, rng) for p in protos[3:]]))
    vab = vocab.transform(np.concatenate([_noisy(p, 20, 6, rng) for p in protos[:3]]))
    assert va.sum() == pytest.approx(1.0)
    db = np.stack([va, vb, vab])
    scores = bow_similarity(va, db)
    np.testing.assert_allclose(scores, 1.0 - 0.5 * np.abs(db - va).sum(axis=1), atol=1e-6)
    assert scores[0] == pytest.approx(1.0)
    assert scores[1] == pytest.approx(0.0, abs=0.05)
    assert scores[2] > 0.2
    assert np.all(bow_similarity(np.zeros_like(va), db) == 0)


def test_save_load_round_trip(tmp_path, world):
    _, _, images, vocab = world
    path = tmp_path / "bow.npz"
    vocab.save(path)
    again = BowVocabulary.load(path)
    np.testing.assert_array_equal(again.words(images[1]), vocab.words(images[1]))
    np.testing.assert_allclose(again.idf, vocab.idf)
    np.savez(tmp_path / "other.npz", x=np.zeros(3))
    with pytest.raises(ValueError, match="not a loopgnn BoW"):
        BowVocabulary.load(tmp_path / "other.npz")
    with pytest.raises(FileNotFoundError):
        BowVocabulary.load(tmp_path / "missing.npz")


def test_fit_rejects_float_descriptors():
    with pytest.raises(ValueError, match="binary"):
        BowVocabulary.fit([np.zeros((10, 64), dtype=np.float32)])
    with pytest.raises(ValueError, match="no descriptors"):
        BowVocabulary.fit([])
