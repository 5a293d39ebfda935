"""PCA projection (optionally whitened) of VLAD descriptors: the reduced space retrieval searches.

Fitted with the vocabulary (``loopgnn fit-vocab``) on the VLAD descriptors of its fit frames and stored in
the vocabulary file. A projected row is ``(x - mean) @ components``, re-normalised to unit L2 so that an
inner product is a cosine. With whitening each principal direction is divided by the square root of its
variance (plus a small floor), the standard step of VLAD and NetVLAD retrieval.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

__all__ = ["VladProjection"]

F32 = npt.NDArray[np.float32]
_EPS = 1e-12
#: prefix of the projection's arrays in a vocabulary ``.npz``
PREFIX = "pca_"


@dataclass(frozen=True, eq=False)
class VladProjection:
    """A ``D -> d`` linear map of VLAD rows: PCA directions, optionally whitened.

    Attributes:
        mean: ``[D]`` mean of the fit rows (subtracted first).
        components: ``[D x d]`` principal directions, best first (divided by ``sqrt(eigenvalue +
            floor)`` when ``whiten``).
        eigenvalues: ``[d]`` variance of the fit rows along each direction.
        whiten: whether ``components`` are whitened.
    """

    mean: F32
    components: F32
    eigenvalues: F32
    whiten: bool = False

    def __post_init__(self) -> None:
        d_in, d_out = self.components.shape
        if self.mean.shape != (d_in,) or self.eigenvalues.shape != (d_out,) or d_out < 1:
            raise ValueError(
                f"inconsistent projection: mean {self.mean.shape}, components {self.components.shape}, "
                f"eigenvalues {self.eigenvalues.shape}"
            )
        if not (np.all(np.isfinite(self.components)) and np.all(np.isfinite(self.mean))):
            raise ValueError("projection has non-finite values")

    @property
    def input_dim(self) -> int:
        """Return the VLAD dimension D."""
        return int(self.components.shape[0])

    @property
    def dim(self) -> int:
        """Return the reduced dimension d."""
        return int(self.components.shape[1])

    @classmethod
    def fit(
        cls, rows: npt.ArrayLike, dim: int, *, whiten: bool = False, floor: float = 1e-2
    ) -> VladProjection:
        """Fit the ``dim`` leading principal directions of ``rows`` (``[N x D]``, N > dim).

        ``floor`` (a fraction of the largest eigenvalue) regularises whitening: directions of tiny
        variance are not blown up.

        Raises:
            ValueError: if there are too few rows or ``dim`` exceeds the data's rank bound.
        """
        x = np.asarray(rows, dtype=np.float64)
        if x.ndim != 2 or dim < 1 or dim >= min(x.shape):
            raise ValueError(f"cannot fit a {dim}-D projection on rows of shape {x.shape}: need N, D > dim")
        mean = x.mean(axis=0)
        _, singular, vt = np.linalg.svd(x - mean, full_matrices=False)
        eigenvalues = singular[:dim] ** 2 / max(len(x) - 1, 1)
        components = vt[:dim].T
        if whiten:
            components = components / np.sqrt(eigenvalues + floor * eigenvalues[0] + _EPS)
        return cls(
            mean.astype(np.float32),
            np.ascontiguousarray(components, np.float32),
            eigenvalues.astype(np.float32),
            whiten,
        )

    def transform(self, rows: npt.ArrayLike, *, normalise: bool = True) -> F32:
        """Return the projected ``[N x d]`` rows (a ``[D]`` row gives ``[d]``), unit L2 unless told."""
        x = np.asarray(rows, dtype=np.float32)
        if x.shape[-1] != self.input_dim:
            raise ValueError(f"rows have dimension {x.shape[-1]}, the projection expects {self.input_dim}")
        y = (x - self.mean) @ self.components
        if normalise:
            norms = np.linalg.norm(y, axis=-1, keepdims=True)
            y = y / np.maximum(norms, _EPS)
        return np.ascontiguousarray(y, dtype=np.float32)

    def arrays(self) -> dict[str, np.ndarray]:
        """Return the arrays a vocabulary file stores (keys prefixed ``pca_``)."""
        return {
            f"{PREFIX}mean": self.mean,
            f"{PREFIX}components": self.components,
            f"{PREFIX}eigenvalues": self.eigenvalues,
            f"{PREFIX}whiten": np.array(self.whiten),
        }

    def leading(self, dim: int) -> VladProjection:
        """Return the projection onto the ``dim`` leading directions (this one when ``dim`` is all of them).

        Raises:
            ValueError: if ``dim`` is not in ``[1, self.dim]``.
        """
        if not 1 <= dim <= self.dim:
            raise ValueError(f"the projection has {self.dim} directions, cannot keep {dim}")
        if dim == self.dim:
            return self
        components = np.ascontiguousarray(self.components[:, :dim])
        return VladProjection(self.mean, components, self.eigenvalues[:dim].copy(), self.whiten)

    @classmethod
    def from_arrays(cls, data: Mapping[str, np.ndarray]) -> VladProjection | None:
        """Return the projection stored in a vocabulary file's arrays, or None when it has none."""
        if f"{PREFIX}components" not in data:
            return None
        return cls(
            np.asarray(data[f"{PREFIX}mean"], np.float32),
            np.ascontiguousarray(data[f"{PREFIX}components"], np.float32),
            np.asarray(data[f"{PREFIX}eigenvalues"], np.float32),
            bool(data[f"{PREFIX}whiten"]),
        )
