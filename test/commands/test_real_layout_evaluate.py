"""``loopgnn evaluate`` on each real form, tiny: raw NCLT session, nclt2ros bag, TD2 bag, released folder.

All four hold the same two-lap drive, so each must find its 60 keyframes and retrieve the revisits.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import real_layouts as rl

from loopgnn_ros.cli import main

FORMS = {
    "raw-nclt": ("nclt", rl.DATE, rl.write_nclt_session),
    "nclt2ros": ("2012-01-22.bag", "2012-01-22", rl.write_nclt2ros_bag),
    "td2": ("figure_8.bag", "figure_8", rl.write_td2_bag),
    "released": ("2012-02-12", "2012-02-12", rl.write_released_nclt_keyframes),
}


@pytest.mark.slow
@pytest.mark.parametrize("form", sorted(FORMS))
def test_evaluate_reads_each_real_form(tmp_path: Path, form: str, capsys: pytest.CaptureFixture[str]) -> None:
    name, sequence, write = FORMS[form]
    write(tmp_path / name)
    result = tmp_path / "r.json"
    args = ["evaluate", str(tmp_path / name), "--methods", "vlad", "--no-cache", "--no-progress"]
    assert main([*args, "--max-keypoints", "256", "--json", str(result)]) == 0
    out = capsys.readouterr()
    assert "60 keyframes, 153 ground-truth loop pairs" in out.out + out.err
    row = json.loads(result.read_text())["sequences"][sequence]["vlad"]
    assert row["pairs_scored"] > 0 and 0.3 < row["ap"] <= 1.0  # the revisits look like the first lap
