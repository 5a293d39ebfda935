"""``loopgnn ate`` on known trajectories: a rigidly moved copy scores 0, an alternating offset scores it."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from loopgnn_ros.cli import main
from loopgnn_ros.commands.ate import ate
from loopgnn_ros.core.geometry import make_pose
from loopgnn_ros.core.posegraph import write_tum

N = 80


def _circle() -> list[np.ndarray]:
    angles = np.linspace(0.0, 2 * np.pi, N, endpoint=False)
    return [make_pose([10 * np.cos(a), 10 * np.sin(a), 0.0]) for a in angles]


def test_ate_known_answers(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    stamps = [1_000_000_000 + i * 100_000_000 for i in range(N)]
    gt = _circle()
    moved = make_pose([3.0, -2.0, 1.0], np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]))
    write_tum(tmp_path / "gt.tum", stamps, gt)
    write_tum(tmp_path / "rigid.tum", stamps, [moved @ p for p in gt])
    offset = [p.copy() for p in gt]
    for i, p in enumerate(offset):
        p[2, 3] += 0.25 if i % 2 else -0.25
    write_tum(tmp_path / "offset.tum", stamps, offset)
    assert ate(tmp_path / "rigid.tum", tmp_path / "gt.tum").rmse_m == pytest.approx(0.0, abs=1e-6)
    result = ate(tmp_path / "offset.tum", tmp_path / "gt.tum")
    assert result.rmse_m == pytest.approx(0.25, abs=1e-3) and result.matched == N

    plot = tmp_path / "plots" / "ate.png"
    args = [
        "ate",
        str(tmp_path / "offset.tum"),
        "--ground-truth",
        str(tmp_path / "gt.tum"),
        "--plot",
        str(plot),
    ]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert f"ATE 0.250 m (RMSE, SE(3)-aligned) over {N} poses" in out
    assert plot.is_file() and plot.stat().st_size > 1000
    assert main(["ate", str(tmp_path / "missing.tum"), "--ground-truth", str(tmp_path / "gt.tum")]) == 2
