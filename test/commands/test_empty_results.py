"""Warnings where a result would be empty: a synthetic world without a revisit, an input without loops."""

from __future__ import annotations

import logging
from pathlib import Path

import cv2
import numpy as np
import pytest

from loopgnn_ros.cli import main
from loopgnn_ros.data.synth.generator import make_sequence
from loopgnn_ros.data.synth.revisit import first_revisit_frame, frames_for_first_revisit


class _StopError(Exception):
    pass


def test_synth_warns_without_a_revisit_and_says_how_many_frames_it_needs(
    tmp_path: Path, caplog: pytest.LogCaptureFixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    sequence = make_sequence("td2", seed=0, n_frames=400, split="test", aliasing="heavy")
    assert first_revisit_frame(sequence) is None
    needed = frames_for_first_revisit(sequence)
    assert needed is not None
    longer = make_sequence("td2", seed=0, n_frames=needed, split="test", aliasing="heavy")
    shorter = make_sequence("td2", seed=0, n_frames=needed - 1, split="test", aliasing="heavy")
    assert first_revisit_frame(longer) == needed - 1 and first_revisit_frame(shorter) is None

    def no_render(*args: object, **kwargs: object) -> None:
        raise _StopError  # the warning comes before any frame is rendered

    monkeypatch.setattr("loopgnn_ros.data.synth.bagwriter.write_synth_bag", no_render)
    caplog.set_level(logging.INFO)
    for frames, warned in ((400, True), (needed, False)):
        caplog.clear()
        with pytest.raises(_StopError):
            main(["--debug", "synth", "--frames", str(frames), "--out", str(tmp_path / f"x{frames}.bag")])
        text = f"{frames} frames never revisit a place (no loop to detect or evaluate); "
        text += f"the first revisit needs {needed} frames"
        assert (text in caplog.text) is warned, caplog.text


def _image_folder(tmp_path: Path) -> tuple[Path, Path]:
    folder = tmp_path / "images"
    folder.mkdir()
    rng = np.random.default_rng(0)
    for i in range(30):
        cv2.imwrite(str(folder / f"{i:04d}.png"), rng.integers(0, 255, (96, 128, 3), dtype=np.uint8))
    loops = tmp_path / "loops.npy"
    np.save(loops, np.zeros((30, 30), dtype=bool))
    return folder, loops


def test_evaluate_refuses_an_input_without_loops_unless_allowed(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    folder, loops = _image_folder(tmp_path)
    plots = tmp_path / "plots"
    args = ["evaluate", str(folder), "--loop-gt", str(loops), "--methods", "vlad", "--no-progress"]
    assert main([*args, "--plots", str(plots)]) == 1
    err = capsys.readouterr().err
    assert f"no ground-truth loops in {folder}: AP/MR undefined" in err and "--allow-empty" in err
    assert main([*args, "--plots", str(plots), "--allow-empty"]) == 0
    assert f"no ground-truth loops in {folder}" in capsys.readouterr().err
    assert not list(plots.glob("*.png"))  # no empty plot
