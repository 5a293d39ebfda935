"""TUM trajectory files: one ``timestamp tx ty tz qx qy qz qw`` line per pose."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import numpy.typing as npt

from loopgnn_ros.core.geometry import matrix_to_quaternion

__all__ = ["write_tum"]


def write_tum(path: str | Path, stamps_ns: Sequence[int], poses: Sequence[npt.ArrayLike]) -> None:
    """Write a TUM trajectory file: one ``timestamp tx ty tz qx qy qz qw`` line per pose (seconds).

    Raises:
        ValueError: if the numbers of stamps and poses differ.
    """
    if len(stamps_ns) != len(poses):
        raise ValueError(f"{len(stamps_ns)} stamps but {len(poses)} poses: pass one stamp per pose")
    lines = []
    for stamp, pose in zip(stamps_ns, poses, strict=True):
        p = np.asarray(pose, dtype=np.float64)
        q = matrix_to_quaternion(p[:3, :3])
        sec, nsec = divmod(int(stamp), 1_000_000_000)
        t = p[:3, 3]
        lines.append(
            f"{sec}.{nsec:09d} {t[0]:.9f} {t[1]:.9f} {t[2]:.9f} {q[0]:.9f} {q[1]:.9f} {q[2]:.9f} {q[3]:.9f}\n"
        )
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("".join(lines), encoding="utf-8")
