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
    assert bag_topics(bag)["/cam5"] == "sensor_msgs/msg/Image"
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
