"""PCA projection of VLAD: fit (known answers), whitening, and the vocabulary file round trip."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from loopgnn_ros.core.detector import vocabulary_sha
from loopgnn_ros.core.projection import VladProjection
from loopgnn_ros.core.vlad import VladVocabulary


def _low_rank(n: int = 600, d: int = 64, rank: int = 5, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Return rows ``mean + Z @ B`` (B: ``rank`` orthonormal rows, decreasing scales) plus tiny noise."""
    rng = np.random.default_rng(seed)
    basis = np.linalg.qr(rng.standard_normal((d, rank)))[0].T  # [rank x d], orthonormal rows
    scales = 8.0 / 2.0 ** np.arange(rank)  # well separated: the principal directions are identifiable
    z = rng.standard_normal((n, rank)) * scales
    mean = rng.standard_normal(d)
    return (mean + z @ basis + 1e-4 * rng.standard_normal((n, d))).astype(np.float32), basis


def test_pca_recovers_a_known_low_rank_subspace() -> None:
    rows, basis = _low_rank()
    projection = VladProjection.fit(rows, 5)
    # the fitted directions span the planted subspace: all principal angles ~0
    overlap = np.linalg.svd(basis @ projection.components, compute_uv=False)
    np.testing.assert_allclose(overlap, 1.0, atol=1e-4)
    # ... in the order of the planted scales, with their variances
    np.testing.assert_allclose(np.abs(basis @ projection.components), np.eye(5), atol=0.1)
    np.testing.assert_allclose(np.sqrt(projection.eigenvalues), 8.0 / 2.0 ** np.arange(5), rtol=0.1)
    np.testing.assert_allclose(projection.mean, rows.mean(0), atol=1e-5)
    # the projection keeps the geometry of the centred rows (distances are preserved)
    y = projection.transform(rows, normalise=False)
    centred = rows - rows.mean(0)
    np.testing.assert_allclose(np.linalg.norm(y, axis=1), np.linalg.norm(centred, axis=1), rtol=1e-3)
    unit = projection.transform(rows[:3])
    np.testing.assert_allclose(np.linalg.norm(unit, axis=1), 1.0, atol=1e-6)
    assert projection.transform(rows[0]).shape == (5,)


def test_whitened_output_has_identity_covariance() -> None:
    rows, _ = _low_rank(n=2000, rank=6)
    projection = VladProjection.fit(rows, 6, whiten=True, floor=0.0)
    y = projection.transform(rows, normalise=False)
    np.testing.assert_allclose(np.cov(y.T), np.eye(6), atol=1e-3)
    plain = VladProjection.fit(rows, 6).transform(rows, normalise=False)
    assert np.cov(plain.T)[0, 0] > 10 * np.cov(plain.T)[5, 5]  # not whitened: the planted scales stay


def test_fit_refuses_a_dimension_above_the_rank_bound() -> None:
    rows, _ = _low_rank(n=20)
    with pytest.raises(ValueError, match="cannot fit"):
        VladProjection.fit(rows, 20)
    with pytest.raises(ValueError, match="dimension"):
        VladProjection.fit(rows, 4).transform(np.zeros(3))


def _vocabulary() -> VladVocabulary:
    rng = np.random.default_rng(3)
    centers = rng.standard_normal((8, 16)).astype(np.float32)
    return VladVocabulary(centers / np.linalg.norm(centers, axis=1, keepdims=True), "cosine", "xfeat")


def test_vocabulary_round_trip_with_projection_and_same_sha(tmp_path: Path) -> None:
    vocabulary = _vocabulary()
    rng = np.random.default_rng(4)
    vlads = vocabulary.encode_batch([rng.standard_normal((40, 16)).astype(np.float32) for _ in range(60)])
    projection = VladProjection.fit(vlads, 12, whiten=True)
    with_pca = vocabulary.with_projection(projection)
    with_pca.save(tmp_path / "v.npz")
    loaded = VladVocabulary.load(tmp_path / "v.npz")
    assert loaded.projection is not None and loaded.projection.whiten
    for name in ("mean", "components", "eigenvalues"):
        np.testing.assert_array_equal(getattr(loaded.projection, name), getattr(projection, name))
    np.testing.assert_array_equal(loaded.projection.transform(vlads), projection.transform(vlads))
    np.testing.assert_array_equal(loaded.centers, vocabulary.centers)
    # the projection is not part of what a map is tied to: same centres, same sha
    assert vocabulary_sha(loaded) == vocabulary_sha(vocabulary)
    with pytest.raises(ValueError, match="projection expects"):
        vocabulary.with_projection(VladProjection.fit(vlads[:, :64], 4))


def test_vocabulary_file_without_projection_still_loads(tmp_path: Path) -> None:
    vocabulary = _vocabulary()
    path = tmp_path / "old.npz"
    # the layout written before projections existed (format 1, no pca_* arrays)
    np.savez(
        path,
        magic=np.array("loopgnn-vlad"),
        format_version=np.array(1, np.int64),
        centers=vocabulary.centers,
        metric=np.array("cosine"),
        extractor=np.array("xfeat"),
        binary=np.array(False),
        n_clusters=np.array(8, np.int64),
        descriptor_dim=np.array(16, np.int64),
    )
    loaded = VladVocabulary.load(path)
    assert loaded.projection is None
    np.testing.assert_array_equal(loaded.centers, vocabulary.centers)
