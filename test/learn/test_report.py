import json
import re

import numpy as np
import pytest

from loopgnn_ros.learn.evaluate import METRIC_KEYS, EvaluationResult, MethodRun, SequenceResult, mean_metrics
from loopgnn_ros.learn.methods import PairScores
from loopgnn_ros.learn.report import format_table, plot_efficiency, plot_pr_curves, write_json


def _run(name, ap, mr, verified, rpe=None):
    pairs = PairScores(
        query=np.array([5, 6, 7, 8]),
        match=np.array([0, 1, 2, 3]),
        score=np.array([0.9, 0.8, 0.7, 0.1]),
        verified=np.array([verified] * 4),
    )
    metrics = {
        "ap": ap,
        "mr": mr,
        "ap_all": ap / 2,
        "mr_all": mr / 2,
        "pairs_scored": 4,
        "pairs_verified": 4 if verified else 0,
        "rpe_deg": rpe,
        "ate": None if rpe is None else 0.25,
        "seconds": 1.5,
    }
    return MethodRun(name, pairs, np.array([True, False, True, False]), 2, metrics)


@pytest.fixture
def result():
    a = SequenceResult(
        "seq_a",
        9,
        2,
        {"vlad": _run("vlad", 0.8, 0.5, False), "xfeat-ransac": _run("x", 0.6, 0.0, True, 10.0)},
    )
    b = SequenceResult(
        "seq_b", 9, 2, {"vlad": _run("vlad", 0.4, 0.25, False)}, skipped={"loopgnn": "no checkpoint"}
    )
    return EvaluationResult([a, b])


def test_mean_metrics_skips_nulls():
    mean = mean_metrics([{"ap": 0.2, "rpe_deg": None}, {"ap": 0.6, "rpe_deg": 4.0}])
    assert set(mean) == set(METRIC_KEYS)
    assert mean["ap"] == pytest.approx(0.4) and mean["rpe_deg"] == 4.0 and mean["ate"] is None


def test_table_lists_sequences_mean_and_skips(result):
    text = format_table(result)
    assert "seq_a: 9 keyframes, 2 ground-truth loop pairs" in text
    assert "skipped loopgnn: no checkpoint" in text
    assert "mean over 2 sequences" in text
    vlad_mean = [line for line in text.splitlines() if line.startswith("vlad")][-1].split()
    # AP and MR in percent, means over sequences; no pose for vlad
    assert vlad_mean[1:5] == ["60.00", "37.50", "30.00", "18.75"] and vlad_mean[5:7] == ["-", "-"]
    ransac = next(line for line in text.splitlines() if line.startswith("xfeat-ransac")).split()
    assert ransac[5:9] == ["10.000", "0.250", "4", "4"]


def test_table_and_json_carry_the_operating_point(result, tmp_path):
    run = result.sequences[0].runs["xfeat-ransac"]
    run.metrics.update(
        closures=7,
        closures_true=5,
        closures_false=2,
        closure_precision=5 / 7,
        closure_recall=0.5,
        closure_recall_all=0.25,
    )
    text = format_table(result)
    head = re.split(r"\s{2,}", next(line for line in text.splitlines() if line.startswith("Model")))
    cells = next(line for line in text.splitlines() if line.startswith("xfeat-ransac")).split()
    assert cells[head.index("closures")] == "7" and cells[head.index("false")] == "2"
    vlad = next(line for line in text.splitlines() if line.startswith("vlad")).split()
    assert vlad[head.index("closures")] == "-" and vlad[head.index("false")] == "-"
    write_json(result, tmp_path / "r.json")
    data = json.loads((tmp_path / "r.json").read_text())
    row = data["sequences"]["seq_a"]["xfeat-ransac"]
    assert set(row) == set(METRIC_KEYS)
    assert (row["closures"], row["closures_true"], row["closures_false"]) == (7, 5, 2)
    assert row["closure_precision"] == pytest.approx(5 / 7) and row["closure_recall_all"] == 0.25
    assert data["sequences"]["seq_a"]["vlad"]["closures"] is None


def test_json_schema(result, tmp_path):
    path = tmp_path / "out" / "r.json"
    write_json(result, path)
    data = json.loads(path.read_text())
    assert set(data) == {"sequences", "mean", "skipped"}
    assert set(data["sequences"]["seq_a"]) == {"vlad", "xfeat-ransac"}
    assert set(data["sequences"]["seq_a"]["vlad"]) == set(METRIC_KEYS)
    assert data["sequences"]["seq_a"]["vlad"]["rpe_deg"] is None
    assert data["mean"]["vlad"]["ap"] == pytest.approx(0.6)
    assert data["mean"]["xfeat-ransac"]["ap"] == pytest.approx(0.6)  # only on seq_a
    assert data["skipped"] == {"seq_b": {"loopgnn": "no checkpoint"}}


def test_plots_are_written(result, tmp_path):
    png = plot_pr_curves(result.sequences[0], tmp_path)
    assert png.name == "pr_seq_a.png" and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    curve = [{"pairs_verified": n, "ap": a} for n, a in ((10, 0.2), (100, 0.6), (1000, 0.9))]
    curves = {"loopgnn-ransac": curve, "top-N only": curve[:2]}
    eff = plot_efficiency("seq_a", curves, {"pairs_verified": 5000, "ap": 0.85}, tmp_path / "eff.png")
    assert eff.stat().st_size > 1000
