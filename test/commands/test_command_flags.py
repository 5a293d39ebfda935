"""The flags every sub-command shares: --no-progress where bars are drawn, --out where a file is written,
and one cache flag (--cache-dir, alias --cache) with a default cache for evaluate and train."""

from __future__ import annotations

import argparse
import importlib
from pathlib import Path

import pytest

from loopgnn_ros.cli import COMMANDS
from loopgnn_ros.commands.sources import cache_dir_of
from loopgnn_ros.data.cache import default_cache_dir

WITH_BARS = ("synth", "extract", "fit-vocab", "train", "evaluate", "bench", "demo")
WRITING = ("synth", "extract", "fit-vocab", "train")


def _parser(name: str) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=f"loopgnn {name}")
    importlib.import_module(COMMANDS[name][0]).add_arguments(parser)
    return parser


@pytest.mark.parametrize("name", WITH_BARS)
def test_no_progress_everywhere(name: str) -> None:
    assert "--no-progress" in _parser(name).format_help()


@pytest.mark.parametrize("name", WRITING)
def test_out_is_required_where_a_file_is_written(name: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        _parser(name).parse_args(["--synthetic", "td2"] if name in ("train", "fit-vocab") else ["x"])
    assert "--out" in capsys.readouterr().err


@pytest.mark.parametrize("name", ["evaluate", "train"])
def test_one_cache_flag_with_a_default(name: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    out = ["--out", "x.pt"] if name == "train" else []
    parser = _parser(name)
    assert cache_dir_of(parser.parse_args(["x", *out])) == default_cache_dir() == tmp_path / "loopgnn_cache"
    for flag in ("--cache-dir", "--cache"):
        assert cache_dir_of(parser.parse_args(["x", flag, str(tmp_path / "c"), *out])) == tmp_path / "c"
    assert cache_dir_of(parser.parse_args(["x", "--no-cache", *out])) is None
    monkeypatch.delenv("LOOPGNN_CACHE_DIR")
    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.delenv("XDG_CACHE_HOME", raising=False)
    assert default_cache_dir() == tmp_path / ".cache" / "loopgnn_ros"


def test_no_progress_hides_bars_of_a_tqdm_imported_before_it() -> None:
    import os
    import subprocess
    import sys

    script = (
        "import tqdm\n"  # imported first, as the library code does before the flag is read
        "from loopgnn_ros.commands.sources import disable_progress_bars\n"
        "if DISABLE: disable_progress_bars()\n"
        "for _ in tqdm.tqdm(range(3), desc='busy-bar', leave=False): pass\n"
    )
    for disable in (False, True):
        run = subprocess.run(
            [sys.executable, "-c", script.replace("DISABLE", str(disable))],
            capture_output=True,
            text=True,
            check=True,
            env={k: v for k, v in os.environ.items() if k != "TQDM_DISABLE"},
        )
        assert ("busy-bar" in run.stderr) is not disable
