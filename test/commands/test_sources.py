"""The input flags, seeds and defaults the commands share (``loopgnn_ros.commands.sources``)."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest

from loopgnn_ros.commands import evaluate, fit_vocab, train
from loopgnn_ros.commands.sources import (
    SourceError,
    add_seeds_argument,
    add_source_arguments,
    iter_sequences,
)
from loopgnn_ros.core.index import RetrievalConfig
from loopgnn_ros.learn.methods import EvalSettings


def _parser(module) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser()
    module.add_arguments(parser)
    return parser


def test_seeds_take_one_form_and_still_read_commas() -> None:
    parser = argparse.ArgumentParser()
    add_seeds_argument(parser, "--seeds", [0], "seeds")
    assert parser.parse_args([]).seeds == [0]
    assert parser.parse_args(["--seeds", "0", "1", "2"]).seeds == [0, 1, 2]
    assert parser.parse_args(["--seeds", "0,1"]).seeds == [0, 1]
    assert parser.parse_args(["--seeds"]).seeds == []
    with pytest.raises(SystemExit):
        parser.parse_args(["--seeds", "one"])
    args = _parser(fit_vocab).parse_args(["--out", "v.npz", "--synthetic", "td2", "--seeds", "0", "1"])
    assert args.seeds == [0, 1]
    args = _parser(train).parse_args(["--train-seeds", "0", "1", "2", "--val-seeds", "5", "--out", "m.pt"])
    assert args.train_seeds == [0, 1, 2] and args.val_seeds == [5]


def test_commands_default_to_the_dataclasses() -> None:
    retrieval, settings = RetrievalConfig(), EvalSettings()
    ev = _parser(evaluate).parse_args(["seq.bag"])
    assert (ev.min_neighbours, ev.neighbours, ev.exclude_recent) == (
        retrieval.min_neighbours,
        retrieval.max_neighbours,
        retrieval.exclude_recent,
    )
    assert (ev.extractor, ev.max_keypoints, ev.device) == (settings.extractor, settings.max_keypoints, "cpu")
    assert (ev.ransac_fraction, ev.ransac_threshold, ev.ransac_budget, ev.ransac_running_budget) == (
        settings.ransac_fraction,
        settings.ransac_threshold,
        settings.ransac_budget,
        settings.ransac_running_budget,
    )
    tr = _parser(train).parse_args(["--out", "m.pt"])
    assert (tr.retrieval_ratio, tr.min_neighbours, tr.max_neighbours, tr.exclude_recent) == (
        retrieval.retrieval_ratio,
        retrieval.min_neighbours,
        retrieval.max_neighbours,
        retrieval.exclude_recent,
    )


def test_iter_sequences_names_the_unreadable_input(tmp_path: Path) -> None:
    parser = argparse.ArgumentParser()
    add_source_arguments(parser, features=False)
    args = parser.parse_args([str(tmp_path / "absent.bag")])
    with pytest.raises(SourceError, match=r"cannot read .*absent\.bag") as info:
        list(iter_sequences(args))
    assert info.value.path == tmp_path / "absent.bag" and isinstance(info.value.cause, FileNotFoundError)
