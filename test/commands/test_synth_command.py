import logging
from pathlib import Path

import numpy as np
import pytest

from loopgnn_ros.cli import main
from loopgnn_ros.data.bags import bag_topics
from loopgnn_ros.data.sources import load_sequence

pytestmark = pytest.mark.slow


def test_synth_then_extract(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.INFO)
    out = tmp_path / "nclt.mcap"
    assert (
        main(
            ["synth", "--preset", "nclt", "--seed", "3", "--frames", "12", "--out", str(out), "--no-progress"]
        )
        == 0
    )
    bag = tmp_path / "nclt"
    assert (bag / "metadata.yaml").is_file() and list(bag.glob("*.mcap"))
    assert bag_topics(bag)["/images/raw5"] == "sensor_msgs/msg/Image"
    text = caplog.text
    assert f"wrote {bag} (ros2-mcap)" in text
    assert "12 frames over 2.2 s" in text
    assert "keyframes every 0.50 m" in text and "ground-truth loop pairs" in text
    assert "frames/s end to end" in text
    # refusing to overwrite
    assert main(["synth", "--preset", "nclt", "--frames", "12", "--out", str(bag), "--no-progress"]) == 1

    caplog.clear()
    cache = tmp_path / "cache"
    assert main(["extract", str(bag), "--out", str(cache), "--no-progress"]) == 0
    assert "keyframes (nclt)" in caplog.text
    entries = [p for p in cache.iterdir() if not p.name.startswith(".")]
    assert len(entries) == 1 and (entries[0] / "meta.json").is_file()
    seq = load_sequence(bag, cache_dir=cache)
    assert seq.cache_path == entries[0]
    assert np.array_equal(seq.stamps_ns, load_sequence(bag).stamps_ns)


def test_extract_reports_bad_input(tmp_path: Path) -> None:
    assert main(["extract", str(tmp_path / "absent.bag"), "--out", str(tmp_path / "c")]) == 1


def test_synth_aliasing_defaults_to_the_split(tmp_path: Path) -> None:
    from loopgnn_ros.data.synth.bagwriter import read_synth_info

    runs = {
        "td2_test": ["--preset", "td2", "--split", "test"],  # heavy by default
        "td2_train": ["--preset", "td2", "--split", "train"],  # none
        "td2_test_none": ["--preset", "td2", "--split", "test", "--aliasing", "none"],
    }
    levels = {}
    for name, args in runs.items():
        out = tmp_path / f"{name}.bag"
        assert main(["synth", *args, "--frames", "3", "--out", str(out), "--no-progress"]) == 0
        info = read_synth_info(out)
        assert info is not None
        levels[name] = (info["aliasing"], info["name"])
    assert levels == {
        "td2_test": ("heavy", "synth_td2_test_0000_heavy"),
        "td2_train": ("none", "synth_td2_train_0000"),
        "td2_test_none": ("none", "synth_td2_test_0000"),
    }
    with pytest.raises(SystemExit):
        main(["synth", "--aliasing", "extreme", "--out", str(tmp_path / "x.bag")])
