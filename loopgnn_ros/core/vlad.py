"""VLAD: vocabulary fitting (spherical k-means or k-means) and global descriptor encoding.

Cosine vocabularies (deep descriptors such as XFeat) are fitted with spherical k-means: descriptors
and centres are unit vectors and a descriptor belongs to the centre of highest cosine. Encoding sums
the residuals of the unit descriptors to their (unit) centre. Euclidean vocabularies (SIFT) use
scikit-learn's k-means. ORB's packed binary descriptors are unpacked to ``{0, 1}`` floats (256-D)
and treated as Euclidean: the squared L2 distance of bit vectors is their Hamming distance.

Every VLAD vector is intra-normalised (each cluster block to unit L2) and then L2-normalised as a
whole; an image without descriptors encodes to the zero vector.
"""

from __future__ import annotations

import hashlib
import io
import logging
import os
import zipfile
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import numpy.typing as npt

from loopgnn_ros.core.projection import VladProjection

__all__ = [
    "FORMAT_VERSION",
    "VladVocabulary",
    "descriptor_matrix",
    "shipped_vocabulary_path",
    "vocabulary_sha",
]

_LOG = logging.getLogger(__name__)

#: version of the ``.npz`` layout written by ``VladVocabulary.save``
FORMAT_VERSION = 1
_MAGIC = "loopgnn-vlad"
_EPS = 1e-12
_INIT_SAMPLE = 20_000  # k-means++ seeding runs on at most this many descriptors

F32 = npt.NDArray[np.float32]


def shipped_vocabulary_path(extractor: str = "xfeat") -> Path:
    """Return the path of the vocabulary shipped in the package for ``extractor``."""
    return Path(__file__).resolve().parents[1] / "weights" / f"vlad_{extractor}.npz"


def descriptor_matrix(descriptors: np.ndarray, *, binary: bool | None = None) -> F32:
    """Return descriptors as a float32 ``[N x D]`` matrix; packed binary uint8 rows are unpacked to bits."""
    arr = np.asarray(descriptors)
    if arr.ndim == 1 and arr.size == 0:
        arr = arr.reshape(0, 0)
    if arr.ndim != 2:
        raise ValueError(f"descriptors must be an N x D matrix, got shape {arr.shape}")
    is_binary = arr.dtype == np.uint8 if binary is None else binary
    if is_binary:
        if arr.dtype != np.uint8:
            raise ValueError(f"binary descriptors must be packed uint8, got {arr.dtype}")
        return np.unpackbits(arr, axis=1).astype(np.float32)
    return np.ascontiguousarray(arr, dtype=np.float32)


def _normalize_rows(x: F32) -> F32:
    """Return ``x`` with unit-L2 rows (zero rows stay zero)."""
    norms = np.linalg.norm(x, axis=1, keepdims=True)
    return (x / np.maximum(norms, _EPS)).astype(np.float32, copy=False)


def _cluster_sums(x: F32, labels: npt.NDArray[np.int64], n_clusters: int) -> F32:
    """Return the ``[C x D]`` per-cluster sums of the rows of ``x`` (one-hot matmul, fast in BLAS)."""
    onehot = np.zeros((n_clusters, len(labels)), np.float32)
    onehot[labels, np.arange(len(labels))] = 1.0
    return onehot @ x


def _spherical_kmeans(x: F32, n_clusters: int, seed: int, max_iter: int = 50, tol: float = 1e-5) -> F32:
    """Cluster unit rows of ``x`` by cosine: k-means++ init, mean direction updates, unit centres."""
    from sklearn.cluster import kmeans_plusplus

    rng = np.random.default_rng(seed)
    init = x if len(x) <= _INIT_SAMPLE else x[rng.choice(len(x), size=_INIT_SAMPLE, replace=False)]
    centers, _ = kmeans_plusplus(init, n_clusters, random_state=seed)
    centers = _normalize_rows(centers.astype(np.float32))
    previous = -np.inf
    for iteration in range(max_iter):
        sims = x @ centers.T
        labels = np.argmax(sims, axis=1)
        objective = float(sims[np.arange(len(x)), labels].sum())
        sums = _cluster_sums(x, labels, n_clusters)
        counts = np.bincount(labels, minlength=n_clusters)
        empty = np.flatnonzero(counts == 0)
        if empty.size:
            # re-seed empty clusters with the points worst represented by their centre
            sums[empty] = x[np.argsort(sims[np.arange(len(x)), labels])[: empty.size]]
        centers = _normalize_rows(sums)
        if objective - previous <= tol * max(abs(objective), 1.0) and not empty.size:
            _LOG.debug("spherical k-means converged after %d iterations", iteration + 1)
            break
        previous = objective
    return centers


@dataclass(frozen=True, eq=False)
class VladVocabulary:
    """A VLAD vocabulary: ``[C x D]`` float32 centres, their metric and the extractor they belong to.

    Attributes:
        centers: ``[C x D]`` float32 centres (unit rows when ``metric == "cosine"``).
        metric: ``"cosine"`` (spherical k-means) or ``"euclidean"`` (k-means; ORB bits included).
        extractor: name of the extractor whose descriptors were clustered.
        binary: descriptors are packed uint8 bit strings, unpacked to ``{0, 1}`` before use (ORB).
        projection: PCA of the VLAD rows the reduced-space retrieval searches (None: not fitted; a
            vocabulary file without one loads with None). Not part of :func:`vocabulary_sha`: the map
            stores raw VLAD rows and the index is rebuilt from them with whatever projection is loaded.
    """

    centers: F32
    metric: str
    extractor: str
    binary: bool = False
    projection: VladProjection | None = None

    def __post_init__(self) -> None:
        if self.metric not in ("cosine", "euclidean"):
            raise ValueError(f"vocabulary metric must be 'cosine' or 'euclidean', got {self.metric!r}")
        if self.centers.ndim != 2 or self.centers.shape[0] < 1:
            raise ValueError(f"centres must be a non-empty C x D matrix, got shape {self.centers.shape}")
        if self.projection is not None and self.projection.input_dim != self.dim:
            raise ValueError(
                f"projection expects {self.projection.input_dim}-D rows, the VLAD vectors are {self.dim}-D"
            )

    def with_projection(self, projection: VladProjection | None) -> VladVocabulary:
        """Return this vocabulary (same centres) with ``projection``."""
        return replace(self, projection=projection)

    @property
    def n_clusters(self) -> int:
        """Return the number of centres C."""
        return int(self.centers.shape[0])

    @property
    def descriptor_dim(self) -> int:
        """Return the (unpacked) descriptor dimension D."""
        return int(self.centers.shape[1])

    @property
    def dim(self) -> int:
        """Return the VLAD dimension ``C * D``."""
        return self.n_clusters * self.descriptor_dim

    @classmethod
    def fit(
        cls,
        descriptors: Sequence[np.ndarray],
        *,
        n_clusters: int = 64,
        metric: str,
        extractor: str,
        seed: int = 0,
        max_descriptors: int = 200_000,
    ) -> VladVocabulary:
        """Fit a vocabulary on the descriptors of many images.

        Args:
            descriptors: one ``[N_i x D]`` array per image (float32, or packed uint8 for ORB).
            n_clusters: number of centres (64 in the paper).
            metric: ``cosine`` (spherical k-means), ``euclidean`` (k-means) or ``hamming`` (ORB bits,
                clustered as Euclidean on unpacked bits).
            extractor: extractor name stored with the vocabulary.
            seed: seed of the subsampling and the k-means++ initialisation.
            max_descriptors: at most this many descriptors (sampled uniformly) are clustered.
        """
        if metric not in ("cosine", "euclidean", "hamming"):
            raise ValueError(f"metric must be cosine, euclidean or hamming, got {metric!r}")
        arrays = [np.asarray(d) for d in descriptors if np.asarray(d).size > 0]
        if not arrays:
            raise ValueError("no descriptors to fit a vocabulary on: check the input images")
        binary = metric == "hamming" or arrays[0].dtype == np.uint8
        x = np.concatenate([descriptor_matrix(d, binary=binary) for d in arrays], axis=0)
        rng = np.random.default_rng(seed)
        if len(x) > max_descriptors:
            x = x[np.sort(rng.choice(len(x), size=max_descriptors, replace=False))]
        if len(x) < n_clusters:
            raise ValueError(f"{len(x)} descriptors cannot make {n_clusters} clusters: use more images")
        _LOG.info("fitting %d %s VLAD centres on %d x %d descriptors", n_clusters, metric, *x.shape)
        if metric == "cosine":
            centers = _spherical_kmeans(_normalize_rows(x), n_clusters, seed)
            vocab_metric = "cosine"
        else:
            from sklearn.cluster import KMeans

            km = KMeans(n_clusters=n_clusters, n_init=1, random_state=seed, max_iter=100)
            centers = km.fit(x).cluster_centers_.astype(np.float32)
            vocab_metric = "euclidean"
        return cls(np.ascontiguousarray(centers, np.float32), vocab_metric, extractor, binary)

    def _prepare(self, descriptors: np.ndarray) -> F32:
        """Return descriptors as float rows in the vocabulary's space (unpacked, unit for cosine)."""
        x = descriptor_matrix(descriptors, binary=self.binary)
        if x.shape[0] == 0:
            return np.zeros((0, self.descriptor_dim), np.float32)
        if x.shape[1] != self.descriptor_dim:
            raise ValueError(
                f"descriptors have dimension {x.shape[1]} but the {self.extractor} vocabulary expects "
                f"{self.descriptor_dim}: use the vocabulary fitted for this extractor"
            )
        return _normalize_rows(x) if self.metric == "cosine" else x

    def _assign_prepared(self, x: F32) -> npt.NDArray[np.int64]:
        """Return the nearest centre of prepared rows."""
        if self.metric == "cosine":
            return np.argmax(x @ self.centers.T, axis=1).astype(np.int64)
        d2 = (x * x).sum(1, keepdims=True) - 2.0 * (x @ self.centers.T) + (self.centers**2).sum(1)[None]
        return np.argmin(d2, axis=1).astype(np.int64)

    def assign(self, descriptors: np.ndarray) -> npt.NDArray[np.int64]:
        """Return the hard assignment ``[N]`` (index of the nearest centre) of each descriptor."""
        return self._assign_prepared(self._prepare(descriptors))

    def encode(self, descriptors: np.ndarray) -> F32:
        """Return the ``[C*D]`` float32 VLAD vector (intra-normalised, then L2); no descriptors -> zeros."""
        x = self._prepare(descriptors)
        out = np.zeros((self.n_clusters, self.descriptor_dim), np.float32)
        if x.shape[0] == 0:
            return out.reshape(-1)
        labels = self._assign_prepared(x)
        out = _cluster_sums(x, labels, self.n_clusters)
        counts = np.bincount(labels, minlength=self.n_clusters).astype(np.float32)
        out -= counts[:, None] * self.centers
        flat = _normalize_rows(out).reshape(-1)
        norm = float(np.linalg.norm(flat))
        return flat / norm if norm > _EPS else np.zeros_like(flat)

    def encode_batch(self, descriptor_sets: Sequence[np.ndarray]) -> F32:
        """Return the ``[B x C*D]`` VLAD vectors of several descriptor sets."""
        out = np.zeros((len(descriptor_sets), self.dim), np.float32)
        for i, descriptors in enumerate(descriptor_sets):
            out[i] = self.encode(descriptors)
        return out

    def _arrays(self) -> dict[str, np.ndarray]:
        arrays: dict[str, np.ndarray] = {
            "magic": np.array(_MAGIC),
            "format_version": np.array(FORMAT_VERSION, np.int64),
            "centers": self.centers.astype(np.float32),
            "metric": np.array(self.metric),
            "extractor": np.array(self.extractor),
            "binary": np.array(self.binary),
            "n_clusters": np.array(self.n_clusters, np.int64),
            "descriptor_dim": np.array(self.descriptor_dim, np.int64),
        }
        if self.projection is not None:  # optional arrays: older readers ignore them
            arrays.update(self.projection.arrays())
        return arrays

    def save(self, path: Path) -> None:
        """Write the vocabulary to ``path`` as a pickle-free ``.npz`` with its metadata."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp")
        with open(tmp, "wb") as fh:
            np.savez(fh, **self._arrays())  # type: ignore[arg-type]
        os.replace(tmp, path)

    def to_bytes(self) -> bytes:
        """Return the ``.npz`` bytes :meth:`save` would write (a map stores an adapted vocabulary so)."""
        buffer = io.BytesIO()
        np.savez(buffer, **self._arrays())  # type: ignore[arg-type]
        return buffer.getvalue()

    @classmethod
    def load(cls, path: Path) -> VladVocabulary:
        """Read a vocabulary written by ``save``.

        Raises:
            FileNotFoundError: no file at ``path``.
            ValueError: the file is truncated, not an ``.npz`` or not a loopgnn VLAD vocabulary.
        """
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"no VLAD vocabulary at {path}: fit one with `loopgnn fit-vocab`")
        return cls._read(path, str(path), f"refit it with `loopgnn fit-vocab ... --out {path}`")

    @classmethod
    def from_bytes(cls, data: bytes, label: str = "stored vocabulary") -> VladVocabulary:
        """Read the bytes of :meth:`to_bytes`; ``label`` names their origin in errors.

        Raises:
            ValueError: the bytes are truncated or not a loopgnn VLAD vocabulary.
        """
        return cls._read(io.BytesIO(data), label, "rebuild the map (point map_path at a new file)")

    @classmethod
    def _read(cls, source: Path | io.BytesIO, label: str, hint: str) -> VladVocabulary:
        try:
            with np.load(source, allow_pickle=False) as data:
                files = set(data.files)
                if "magic" not in files or str(data["magic"]) != _MAGIC:
                    raise ValueError(f"{label} is not a loopgnn VLAD vocabulary: {hint}")
                version = int(data["format_version"])
                if version != FORMAT_VERSION:
                    raise ValueError(
                        f"{label} has vocabulary format {version}, expected {FORMAT_VERSION}: {hint}"
                    )
                centers = np.ascontiguousarray(data["centers"], dtype=np.float32)
                metric = str(data["metric"])
                extractor = str(data["extractor"])
                binary = bool(data["binary"])
                n_clusters = int(data["n_clusters"])
                descriptor_dim = int(data["descriptor_dim"])
                projection = VladProjection.from_arrays(data)
        except ValueError as exc:
            if label in str(exc):
                raise
            raise ValueError(f"{label} is corrupt or truncated ({exc}): {hint}") from exc
        except (OSError, EOFError, KeyError, zipfile.BadZipFile) as exc:
            raise ValueError(
                f"{label} is corrupt, truncated or not a VLAD vocabulary ({exc}): {hint}"
            ) from exc
        if centers.shape != (n_clusters, descriptor_dim) or not np.all(np.isfinite(centers)):
            raise ValueError(f"{label} has inconsistent or non-finite centres {centers.shape}: {hint}")
        if projection is not None and projection.input_dim != n_clusters * descriptor_dim:
            raise ValueError(f"{label} has a projection of {projection.input_dim}-D rows: {hint}")
        return cls(centers, metric, extractor, binary, projection)


def vocabulary_sha(vocabulary: VladVocabulary) -> str:
    """Return a SHA-256 fingerprint of a vocabulary's centres and metric (what a map is tied to)."""
    digest = hashlib.sha256()
    digest.update(vocabulary.metric.encode())
    digest.update(np.ascontiguousarray(vocabulary.centers, dtype=np.float32).tobytes())
    return digest.hexdigest()
