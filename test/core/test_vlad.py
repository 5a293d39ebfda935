import numpy as np
import pytest

from loopgnn_ros.core.vlad import VladVocabulary, descriptor_matrix, shipped_vocabulary_path


def _clustered(rng, n_centres=8, d=16, per=60, spread=0.05):
    centres = rng.normal(size=(n_centres, d))
    centres /= np.linalg.norm(centres, axis=1, keepdims=True)
    x = np.repeat(centres, per, axis=0) + spread * rng.normal(size=(n_centres * per, d))
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    return centres.astype(np.float32), x.astype(np.float32)


@pytest.fixture(scope="module")
def vocab():
    rng = np.random.default_rng(0)
    _, x = _clustered(rng)
    return VladVocabulary.fit(np.array_split(x, 6), n_clusters=8, metric="cosine", extractor="xfeat", seed=0)


def test_spherical_kmeans_finds_unit_centres():
    rng = np.random.default_rng(0)
    truth, x = _clustered(rng)
    v = VladVocabulary.fit([x], n_clusters=8, metric="cosine", extractor="xfeat", seed=3)
    np.testing.assert_allclose(np.linalg.norm(v.centers, axis=1), 1.0, atol=1e-5)
    # each true centre is matched by a fitted one
    assert np.all((truth @ v.centers.T).max(axis=1) > 0.97)
    assert v.dim == 8 * 16 and v.metric == "cosine" and v.extractor == "xfeat"
    labels = v.assign(x)
    assert labels.shape == (len(x),)
    # points of one true cluster share a label
    assert all(len(np.unique(labels[i * 60 : (i + 1) * 60])) == 1 for i in range(8))


def test_fit_is_seeded():
    rng = np.random.default_rng(1)
    _, x = _clustered(rng)
    a = VladVocabulary.fit([x], n_clusters=8, metric="cosine", extractor="xfeat", seed=5)
    b = VladVocabulary.fit([x], n_clusters=8, metric="cosine", extractor="xfeat", seed=5)
    np.testing.assert_array_equal(a.centers, b.centers)


def test_encode_known_answer(vocab):
    # two descriptors in one cluster: block = normalised sum of residuals, all other blocks zero
    c = vocab.centers[2]
    e = np.zeros_like(c)
    e[0] = 1.0
    d1 = c + 0.05 * (e - (e @ c) * c)
    d2 = c - 0.02 * (e - (e @ c) * c)
    desc = np.stack([d1, d2]).astype(np.float32)
    assert np.all(vocab.assign(desc) == 2)
    unit = desc / np.linalg.norm(desc, axis=1, keepdims=True)
    block = (unit - c).sum(0)
    expected = np.zeros((8, 16), np.float32)
    expected[2] = block / np.linalg.norm(block)
    np.testing.assert_allclose(vocab.encode(desc), expected.reshape(-1), atol=1e-5)


def test_encode_unit_norm_intra_normalised_and_permutation_invariant(vocab):
    rng = np.random.default_rng(2)
    _, x = _clustered(rng)
    desc = x[rng.choice(len(x), 200, replace=False)]
    v = vocab.encode(desc)
    assert v.shape == (vocab.dim,) and v.dtype == np.float32
    assert np.linalg.norm(v) == pytest.approx(1.0, abs=1e-5)
    blocks = np.linalg.norm(v.reshape(8, 16), axis=1)
    nonzero = blocks[blocks > 1e-6]
    np.testing.assert_allclose(nonzero, nonzero[0], atol=1e-5)  # every used block has the same norm
    assert len(nonzero) == len(np.unique(vocab.assign(desc)))
    np.testing.assert_allclose(vocab.encode(desc[rng.permutation(len(desc))]), v, atol=1e-6)
    batch = vocab.encode_batch([desc, desc[:10], np.zeros((0, 16), np.float32)])
    assert batch.shape == (3, vocab.dim)
    np.testing.assert_allclose(batch[0], v, atol=1e-6)


def test_empty_descriptors_encode_to_zeros(vocab):
    v = vocab.encode(np.zeros((0, 16), np.float32))
    assert v.shape == (vocab.dim,) and not v.any()


def test_dimension_mismatch_is_clear(vocab):
    with pytest.raises(ValueError, match="dimension 5"):
        vocab.encode(np.ones((3, 5), np.float32))


def test_euclidean_and_binary_vocabularies():
    rng = np.random.default_rng(3)
    x = np.concatenate([rng.normal(loc=10 * i, size=(50, 8)) for i in range(4)]).astype(np.float32)
    v = VladVocabulary.fit([x], n_clusters=4, metric="euclidean", extractor="sift")
    assert v.metric == "euclidean" and v.centers.shape == (4, 8)
    assert sorted(np.round(np.sort(v.centers[:, 0]) / 10).astype(int).tolist()) == [0, 1, 2, 3]
    assert np.linalg.norm(v.encode(x)) == pytest.approx(1.0, abs=1e-5)
    bits = rng.integers(0, 256, (300, 32), dtype=np.uint8)
    assert descriptor_matrix(bits).shape == (300, 256)
    orb = VladVocabulary.fit([bits], n_clusters=4, metric="hamming", extractor="orb")
    assert orb.metric == "euclidean" and orb.binary and orb.centers.shape == (4, 256)
    assert orb.encode(bits).shape == (4 * 256,)
    # squared L2 of unpacked bits is the Hamming distance
    a, b = descriptor_matrix(bits[:1]), descriptor_matrix(bits[1:2])
    ham = int(np.unpackbits(np.bitwise_xor(bits[0], bits[1])).sum())
    assert float(((a - b) ** 2).sum()) == ham


def test_save_load_round_trip(vocab, tmp_path):
    path = tmp_path / "sub" / "vocab.npz"
    vocab.save(path)
    back = VladVocabulary.load(path)
    np.testing.assert_array_equal(back.centers, vocab.centers)
    assert (back.metric, back.extractor, back.binary) == (vocab.metric, vocab.extractor, vocab.binary)
    # no pickle anywhere in the file
    with np.load(path, allow_pickle=False) as data:
        assert {"centers", "metric", "extractor", "format_version", "n_clusters"} <= set(data.files)


def test_corrupt_and_foreign_files(vocab, tmp_path):
    good = tmp_path / "v.npz"
    vocab.save(good)
    truncated = tmp_path / "t.npz"
    truncated.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(ValueError, match="corrupt"):
        VladVocabulary.load(truncated)
    foreign = tmp_path / "f.npz"
    np.savez(foreign, centers=np.zeros((2, 2)))
    with pytest.raises(ValueError, match="not a loopgnn VLAD vocabulary"):
        VladVocabulary.load(foreign)
    text = tmp_path / "x.npz"
    text.write_text("hello")
    with pytest.raises(ValueError):
        VladVocabulary.load(text)
    with pytest.raises(FileNotFoundError, match="fit-vocab"):
        VladVocabulary.load(tmp_path / "missing.npz")


def test_shipped_vocabulary_loads():
    v = VladVocabulary.load(shipped_vocabulary_path("xfeat"))
    assert v.centers.shape == (64, 64) and v.centers.dtype == np.float32
    assert v.metric == "cosine" and v.extractor == "xfeat" and v.dim == 4096
    np.testing.assert_allclose(np.linalg.norm(v.centers, axis=1), 1.0, atol=1e-5)
