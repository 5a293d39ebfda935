"""DBoW2-style bag of binary words: a hierarchical k-majority vocabulary tree over ORB descriptors.

The tree has ``branching`` children per node and ``depth`` levels (DBoW2 defaults for ORB-SLAM are
k=10, L=6; the paper's scale needs far fewer words, k=10, L=3 gives up to 1000). Each level is
clustered with k-majority (k-means under the Hamming distance, centres = bitwise majority, k-means++
seeding). Words are weighted tf-idf (idf from the training images), vectors are L1-normalised and
compared with DBoW2's L1 score ``s(v, w) = 1 - 0.5 |v - w|_1 = sum_i min(v_i, w_i)`` in [0, 1].
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from loopgnn_ros.learn.methods.runners import cliques_to_pairs
from loopgnn_ros.learn.methods.scores import PairScores
from loopgnn_ros.learn.methods.sequence_data import MethodUnavailableError, SequenceData

__all__ = ["BowMethod", "BowVocabulary", "bow_similarity", "hamming_distances", "shipped_bow_path"]

_LOG = logging.getLogger(__name__)
_POPCOUNT = np.array([bin(i).count("1") for i in range(256)], dtype=np.uint16)
_FORMAT = "loopgnn-bow-v1"

UInt8Array = npt.NDArray[np.uint8]
FloatArray = npt.NDArray[np.float32]


def shipped_bow_path() -> Path:
    """Return the path of the shipped ORB vocabulary tree (``loopgnn_ros/weights/bow_orb.npz``)."""
    return Path(__file__).resolve().parents[2] / "weights" / "bow_orb.npz"


def hamming_distances(a: UInt8Array, b: UInt8Array) -> npt.NDArray[np.int32]:
    """Return the ``[N x M]`` Hamming distances between packed binary descriptors ``[N x B]``, ``[M x B]``."""
    xor = np.bitwise_xor(a[:, None, :], b[None, :, :])
    return _POPCOUNT[xor].sum(axis=-1, dtype=np.int32)


def _majority(descriptors: UInt8Array) -> UInt8Array:
    bits = np.unpackbits(descriptors, axis=1)
    return np.packbits(bits.mean(axis=0) >= 0.5)


def _k_majority(
    descriptors: UInt8Array, k: int, rng: np.random.Generator, iterations: int
) -> tuple[UInt8Array, npt.NDArray[np.int64]]:
    """Cluster packed binary descriptors into ``k`` groups; return ``(centres [k x B], labels [N])``."""
    n = descriptors.shape[0]
    centres = [descriptors[int(rng.integers(n))]]
    nearest = hamming_distances(descriptors, centres[0][None])[:, 0].astype(np.float64)
    for _ in range(1, k):  # k-means++ seeding on squared Hamming distances
        weights = nearest**2
        total = weights.sum()
        if total <= 0:
            break
        pick = int(rng.choice(n, p=weights / total))
        centres.append(descriptors[pick])
        nearest = np.minimum(nearest, hamming_distances(descriptors, descriptors[pick][None])[:, 0])
    c = np.stack(centres)
    labels = np.zeros(n, dtype=np.int64)
    for it in range(iterations):
        new_labels = np.argmin(hamming_distances(descriptors, c), axis=1)
        if it > 0 and np.array_equal(new_labels, labels):
            break
        labels = new_labels
        c = np.stack(
            [_majority(descriptors[labels == j]) if np.any(labels == j) else c[j] for j in range(c.shape[0])]
        )
    return c, labels


@dataclass(frozen=True)
class BowVocabulary:
    """A vocabulary tree: node centres, children table, leaf (word) ids and idf weights.

    Attributes:
        centres: ``[M x B]`` uint8 packed binary centre of every node (row 0 = root, unused).
        children: ``[M x k]`` int32 child node ids, -1 where absent.
        word_of_node: ``[M]`` int32 word id of leaf nodes, -1 for inner nodes.
        idf: ``[W]`` float32 inverse document frequency of each word.
    """

    centres: UInt8Array
    children: npt.NDArray[np.int32]
    word_of_node: npt.NDArray[np.int32]
    idf: FloatArray

    @property
    def n_words(self) -> int:
        """Return the number of words (leaves)."""
        return int(self.idf.shape[0])

    @classmethod
    def fit(
        cls,
        descriptor_sets: Sequence[np.ndarray],
        *,
        branching: int = 10,
        depth: int = 3,
        seed: int = 0,
        max_descriptors: int = 100_000,
        iterations: int = 10,
    ) -> BowVocabulary:
        """Build the tree on the descriptors of training images and weight words by their idf.

        Args:
            descriptor_sets: per training image, ``[N x B]`` uint8 packed binary descriptors (ORB: B=32).
            branching: children per node (k).
            depth: levels below the root (L).
            seed: seed of the sampling and the k-means++ initialisation.
            max_descriptors: descriptors sampled for clustering (the idf uses every image in full).
            iterations: k-majority iterations per node.

        Raises:
            ValueError: if there are no descriptors or they are not packed uint8 binary ones.
        """
        sets = [np.asarray(d) for d in descriptor_sets]
        if not sets or sum(d.shape[0] for d in sets) == 0:
            raise ValueError(
                "no descriptors to build a BoW vocabulary from: give ORB features of training images"
            )
        for d in sets:
            if d.dtype != np.uint8 or d.ndim != 2:
                raise ValueError(
                    f"BoW needs packed binary uint8 [N x B] descriptors (ORB), got {d.dtype} {d.shape}"
                )
        rng = np.random.default_rng(seed)
        data = np.concatenate([d for d in sets if d.shape[0]], axis=0)
        if data.shape[0] > max_descriptors:
            data = data[rng.choice(data.shape[0], max_descriptors, replace=False)]
        centres: list[UInt8Array] = [np.zeros(data.shape[1], dtype=np.uint8)]
        children: list[list[int]] = [[-1] * branching]
        level_of: list[int] = [0]
        stack: list[tuple[int, UInt8Array]] = [(0, data)]
        while stack:
            node, members = stack.pop()
            if level_of[node] >= depth or members.shape[0] <= 1:
                continue
            k = min(branching, members.shape[0])
            c, labels = _k_majority(members, k, rng, iterations)
            for j in range(c.shape[0]):
                child = len(centres)
                centres.append(c[j])
                children.append([-1] * branching)
                level_of.append(level_of[node] + 1)
                children[node][j] = child
                stack.append((child, members[labels == j]))
        child_arr = np.asarray(children, dtype=np.int32)
        is_leaf = np.all(child_arr < 0, axis=1)
        is_leaf[0] = len(centres) == 1
        word_of_node = np.full(len(centres), -1, dtype=np.int32)
        word_of_node[is_leaf] = np.arange(int(is_leaf.sum()), dtype=np.int32)
        vocab = cls(
            centres=np.stack(centres).astype(np.uint8),
            children=child_arr,
            word_of_node=word_of_node,
            idf=np.zeros(int(is_leaf.sum()), dtype=np.float32),
        )
        # idf = log(N / n_i) over training images; words never seen get log(N) (rare = informative)
        doc_freq = np.zeros(vocab.n_words, dtype=np.float64)
        for d in sets:
            if d.shape[0]:
                doc_freq[np.unique(vocab.words(d))] += 1.0
        idf = np.log(len(sets) / np.maximum(doc_freq, 1.0)).astype(np.float32)
        _LOG.info(
            "BoW vocabulary: %d words from %d descriptors of %d images",
            vocab.n_words,
            data.shape[0],
            len(sets),
        )
        return cls(vocab.centres, vocab.children, vocab.word_of_node, idf)

    def words(self, descriptors: np.ndarray) -> npt.NDArray[np.int32]:
        """Return the word id of each descriptor ``[N x B]`` by descending the tree greedily."""
        d = np.asarray(descriptors, dtype=np.uint8)
        node = np.zeros(d.shape[0], dtype=np.int32)
        while True:
            kids = self.children[node]  # [N x k]
            active = np.any(kids >= 0, axis=1)
            if not np.any(active):
                break
            idx = np.nonzero(active)[0]
            k = kids[idx]
            cand = self.centres[np.maximum(k, 0)]  # [n x k x B]
            dist = _POPCOUNT[np.bitwise_xor(d[idx, None, :], cand)].sum(axis=-1, dtype=np.int32)
            dist[k < 0] = np.iinfo(np.int32).max
            node[idx] = k[np.arange(idx.size), np.argmin(dist, axis=1)]
        return self.word_of_node[node]

    def transform(self, descriptors: np.ndarray) -> FloatArray:
        """Return the L1-normalised tf-idf BoW vector ``[W]`` of one image (zeros if featureless)."""
        vec = np.zeros(self.n_words, dtype=np.float32)
        if descriptors.shape[0] == 0:
            return vec
        counts = np.bincount(self.words(descriptors), minlength=self.n_words).astype(np.float32)
        vec = counts / counts.sum() * self.idf
        total = float(vec.sum())
        return vec / total if total > 0 else vec

    def transform_batch(self, descriptor_sets: Sequence[np.ndarray]) -> FloatArray:
        """Return ``[B x W]`` BoW vectors."""
        if not descriptor_sets:
            return np.zeros((0, self.n_words), dtype=np.float32)
        return np.stack([self.transform(d) for d in descriptor_sets])

    def save(self, path: Path) -> None:
        """Save as ``.npz`` (no pickle)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(
            path,
            format=np.array(_FORMAT),
            centres=self.centres,
            children=self.children,
            word_of_node=self.word_of_node,
            idf=self.idf,
        )

    @classmethod
    def load(cls, path: Path) -> BowVocabulary:
        """Load a vocabulary saved by :meth:`save`.

        Raises:
            FileNotFoundError: if the file does not exist.
            ValueError: if it is not a BoW vocabulary file.
        """
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(
                f"no BoW vocabulary at {path}: build one with BowVocabulary.fit(...).save()"
            )
        try:
            with np.load(path, allow_pickle=False) as data:
                if str(data["format"]) != _FORMAT:
                    raise ValueError(f"unknown format {data['format']}")
                vocab = cls(
                    centres=data["centres"].astype(np.uint8),
                    children=data["children"].astype(np.int32),
                    word_of_node=data["word_of_node"].astype(np.int32),
                    idf=data["idf"].astype(np.float32),
                )
        except (KeyError, ValueError, OSError) as exc:
            raise ValueError(f"{path} is not a loopgnn BoW vocabulary ({exc})") from exc
        if (
            vocab.children.shape[0] != vocab.centres.shape[0]
            or int(vocab.word_of_node.max()) + 1 != vocab.n_words
        ):
            raise ValueError(f"{path}: inconsistent BoW vocabulary arrays")
        return vocab


def bow_similarity(query: FloatArray, database: FloatArray) -> FloatArray:
    """Return DBoW2's L1 score ``1 - 0.5 |q - d|_1`` of a query vector ``[W]`` against rows ``[M x W]``.

    For L1-normalised non-negative vectors this equals ``sum_i min(q_i, d_i)``; only the query's
    non-zero words contribute, which keeps the cost at ``M x nnz(q)``. Zero vectors score 0.
    """
    nz = np.nonzero(query)[0]
    if database.shape[0] == 0 or nz.size == 0:
        return np.zeros(database.shape[0], dtype=np.float32)
    return np.minimum(database[:, nz], query[nz][None, :]).sum(axis=1).astype(np.float32)


class BowMethod:
    """DBoW2-style baseline on ORB features with its own retrieval: top-k% by BoW score.

    The candidate set (past keyframes or all, minus the recent window) and the neighbour count are
    the same as for the VLAD methods; only the ranking differs.
    """

    name = "bow"
    verifies = False

    def run(self, data: SequenceData) -> PairScores:
        """Score the BoW-retrieved pairs of one sequence."""
        import time

        feats = data.features("orb")
        vocab = self._vocabulary(data, feats)
        tic = time.perf_counter()
        vectors = vocab.transform_batch([f.descriptors for f in feats])
        sim = np.stack([bow_similarity(v, vectors) for v in vectors]) if len(vectors) else np.zeros((0, 0))
        pairs = cliques_to_pairs(data, data.neighbourhoods(sim), lambda q, c: sim[q, c], self.name)
        pairs.seconds = time.perf_counter() - tic
        return pairs

    @staticmethod
    def _vocabulary(data: SequenceData, feats: Sequence[object]) -> BowVocabulary:
        key = ("bow-vocabulary",)
        if key in data.memo:
            vocab: BowVocabulary = data.memo[key]
            return vocab
        given = data.settings.bow_vocabulary
        path = given or shipped_bow_path()
        if path.is_file():
            vocab = BowVocabulary.load(path)
        elif given is not None or not data.settings.allow_fit:
            raise MethodUnavailableError(f"no BoW vocabulary at {path}: build one with BowVocabulary.fit")
        else:
            _LOG.warning(
                "no BoW vocabulary at %s: fitting one on %s itself (not held out; pass --bow-vocabulary)",
                path,
                data.name,
            )
            vocab = BowVocabulary.fit([f.descriptors for f in data.features("orb")])
        data.memo[key] = vocab
        return vocab
