"""Round trip of a 160 x 120 fisheye-like image folder through ``loopgnn evaluate`` (reader, cache, rows)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "data"))
from fisheye_frames import texture, with_rim

from loopgnn_ros.cli import main
from loopgnn_ros.data.folders import read_rgb, write_rgb

N_LAP = 12
STEP = 24


def _corridor(tmp_path: Path) -> tuple[Path, Path]:
    """Write two laps of one strip of texture behind a lens rim; lap 2 revisits lap 1 shifted by 3 px."""
    rng = np.random.default_rng(4)
    strip = texture(rng, 120, STEP * N_LAP + 170)
    folder = tmp_path / "corridor"
    folder.mkdir()
    loops = np.zeros((2 * N_LAP, 2 * N_LAP), dtype=bool)
    for lap in range(2):
        for j in range(N_LAP):
            x = STEP * j + 3 * lap
            write_rgb(folder / f"{lap * N_LAP + j:04d}.png", with_rim(strip[:, x : x + 160]))
    for j in range(N_LAP):
        loops[N_LAP + j, j] = True
    np.save(tmp_path / "loops.npy", loops)
    return folder, tmp_path / "loops.npy"


def _evaluate(folder: Path, loops: Path, out: Path, cache: Path, *extra: str) -> int:
    args = [folder, "--loop-gt", loops, "--methods", "vlad,xfeat-ransac", "--extractor", "orb"]
    args += ["--max-keypoints", "300", "--exclude-recent", "4", "--retrieval-ratio", "0.25"]
    args += ["--min-neighbours", "3", "--neighbours", "6", "--cache", cache, "--json", out, "--no-progress"]
    return main(["evaluate", *map(str, args), *extra])


def _entry(cache: Path, width: int, height: int) -> tuple[Path, dict]:
    for meta_path in cache.glob("*/meta.json"):
        meta = json.loads(meta_path.read_text())
        if (meta["intrinsics"]["width"], meta["intrinsics"]["height"]) == (width, height):
            return meta_path.parent, meta
    raise AssertionError(f"no {width} x {height} cache entry in {cache}")


@pytest.mark.slow
def test_evaluate_keeps_the_folder_aspect_and_intrinsics(tmp_path: Path) -> None:
    folder, loops = _corridor(tmp_path)
    cache, out = tmp_path / "cache", tmp_path / "kept.json"
    assert _evaluate(folder, loops, out, cache) == 0
    rows = json.loads(out.read_text())["sequences"]["corridor"]
    assert rows["vlad"]["pairs_scored"] > 0 and rows["xfeat-ransac"]["pairs_verified"] > 0
    assert rows["xfeat-ransac"]["closures_true"] >= 1  # revisits verified in the prepared 512 x 384 frames
    entry, meta = _entry(cache, 512, 384)
    focal = 3.2 * 80.0 / np.tan(np.radians(30.0))  # the assumed 60 deg field of view, 160 px scaled to 512
    assert meta["intrinsics"] == pytest.approx(
        {"fx": focal, "fy": focal, "cx": 256.0, "cy": 192.0, "width": 512, "height": 384}
    )
    assert meta["parameters"]["image_folder"] == {"image_size": "default", "rim_mask": "auto"}
    first = read_rgb(entry / "images" / "000000.png")
    assert first.shape == (384, 512, 3)
    raw_corner = read_rgb(folder / "0000.png")[2, 2]  # the dark rim ...
    assert int(first[6, 6].mean()) > int(raw_corner.mean()) + 40  # ... filled from the frame's content
    features = next(entry.glob("features_orb_300_*.npz"))
    with np.load(features) as data:
        assert {tuple(s) for s in data["sizes"].tolist()} == {(512, 384)}
    # the stretch image folders had before, on request: its own entry, fx and fy scaled apart
    assert _evaluate(folder, loops, tmp_path / "square.json", cache, "--image-size", "512x512") == 0
    _, square = _entry(cache, 512, 512)
    assert square["intrinsics"]["fy"] == pytest.approx(focal * 512 / 384)
    assert square["parameters"]["image_folder"]["image_size"] == "512x512"
