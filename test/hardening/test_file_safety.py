"""Safety of files: weights-only checkpoints, no pickle anywhere, bound SQL parameters, read-only bags."""

from __future__ import annotations

import ast
import hashlib
import os
import pathlib
from pathlib import Path

import numpy as np
import pytest
import torch

REPO = Path(__file__).resolve().parents[2]
SOURCES = sorted(
    p
    for root in ("loopgnn_ros", "msg_adapters")
    for p in (REPO / root).rglob("*.py")
    if ".venv" not in p.parts
)
_PICKLE_MODULES = {"pickle", "cPickle", "_pickle", "dill", "cloudpickle", "joblib", "shelve", "marshal"}


def _trees() -> list[tuple[Path, ast.AST]]:
    return [(path, ast.parse(path.read_text(encoding="utf-8"), str(path))) for path in SOURCES]


def _keyword(call: ast.Call, name: str) -> ast.expr | None:
    return next((k.value for k in call.keywords if k.arg == name), None)


def _is_attr_call(call: ast.Call, attr: str, owner: str | None = None) -> bool:
    func = call.func
    if not isinstance(func, ast.Attribute) or func.attr != attr:
        return False
    return owner is None or (isinstance(func.value, ast.Name) and func.value.id == owner)


def test_the_source_tree_is_parsed() -> None:
    names = {p.relative_to(REPO).as_posix() for p in SOURCES}
    assert {"loopgnn_ros/core/store.py", "loopgnn_ros/core/model/checkpoint.py"} <= names
    assert len(SOURCES) > 40


def test_no_pickle_import_anywhere() -> None:
    offenders = []
    for path, tree in _trees():
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                mods = [alias.name.split(".")[0] for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                mods = [(node.module or "").split(".")[0]]
            else:
                continue
            offenders += [f"{path}:{node.lineno} imports {m}" for m in mods if m in _PICKLE_MODULES]
    assert not offenders, offenders


def test_no_allow_pickle_and_torch_load_is_weights_only() -> None:
    offenders = []
    for path, tree in _trees():
        for node in ast.walk(tree):
            if not isinstance(node, ast.Call):
                continue
            allow = _keyword(node, "allow_pickle")
            if allow is not None and not (isinstance(allow, ast.Constant) and allow.value is False):
                offenders.append(f"{path}:{node.lineno} passes allow_pickle={ast.unparse(allow)}")
            if _is_attr_call(node, "load", "torch"):
                weights_only = _keyword(node, "weights_only")
                if not (isinstance(weights_only, ast.Constant) and weights_only.value is True):
                    offenders.append(f"{path}:{node.lineno} calls torch.load without weights_only=True")
            if _is_attr_call(node, "read_pickle") or _is_attr_call(node, "loads", "pickle"):
                offenders.append(f"{path}:{node.lineno} unpickles")
    assert not offenders, offenders


def _dynamic_sql(arg: ast.expr) -> str | None:
    """Return why an SQL argument is built from values at run time, or None if it is a constant."""
    if isinstance(arg, ast.JoinedStr) and any(isinstance(v, ast.FormattedValue) for v in arg.values):
        return "an f-string"
    if isinstance(arg, ast.BinOp) and isinstance(arg.op, (ast.Mod, ast.Add)):
        left, right = arg.left, arg.right
        if not (isinstance(left, ast.Constant) and isinstance(right, ast.Constant)):
            return "string formatting or concatenation"
    if isinstance(arg, ast.Call) and isinstance(arg.func, ast.Attribute) and arg.func.attr == "format":
        return "str.format"
    return None


def test_sqlite_statements_use_bound_parameters() -> None:
    offenders, statements = [], 0
    for path, tree in _trees():
        if "sqlite3" not in path.read_text(encoding="utf-8"):
            continue
        for node in ast.walk(tree):
            if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.args:
                if node.func.attr not in ("execute", "executemany", "executescript"):
                    continue
                statements += 1
                why = _dynamic_sql(node.args[0])
                if why:
                    offenders.append(
                        f"{path}:{node.lineno} builds SQL with {why}: {ast.unparse(node.args[0])}"
                    )
    assert statements >= 10  # the map store and the pose-graph store were both inspected
    assert not offenders, offenders


class _Payload:
    """An object whose unpickling would write a file: what a malicious checkpoint carries."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self) -> tuple[object, tuple[object, ...]]:
        return (pathlib.Path.write_text, (self.marker, "code ran"))


def test_checkpoint_with_a_pickled_object_is_refused(tmp_path: Path) -> None:
    from loopgnn_ros.core.model.checkpoint import (
        CHECKPOINT_FORMAT,
        CHECKPOINT_VERSION,
        CheckpointError,
        load_checkpoint,
        save_checkpoint,
    )
    from loopgnn_ros.core.model.loopgnn import LoopGNN, ModelConfig

    config = ModelConfig(n_clusters=4, node_dim=16, edge_dim=4, depth=1, heads=2, head_hidden=8)
    good = tmp_path / "good.pt"
    save_checkpoint(good, LoopGNN(config))
    model, info = load_checkpoint(good)
    assert info.model == config and isinstance(model, LoopGNN)

    marker = tmp_path / "marker.txt"
    payload = torch.load(good, weights_only=True)
    payload["meta_object"] = _Payload(marker)
    evil = tmp_path / "evil.pt"
    torch.save(payload, evil)
    assert payload["format"] == CHECKPOINT_FORMAT and payload["version"] == CHECKPOINT_VERSION
    with pytest.raises(CheckpointError, match="not a readable checkpoint"):
        load_checkpoint(evil)
    assert not marker.exists()  # the weights-only unpickler never ran the object's code


def test_vocabulary_files_are_not_unpickled(tmp_path: Path) -> None:
    from loopgnn_ros.core.vlad import VladVocabulary

    rng = np.random.default_rng(0)
    descs = rng.standard_normal((400, 8)).astype(np.float32)
    vocab = VladVocabulary.fit([descs], n_clusters=4, metric="cosine", extractor="xfeat")
    path = tmp_path / "vocab.npz"
    vocab.save(path)
    with np.load(path, allow_pickle=False) as data:  # a pickle-free archive: loads without pickle
        assert all(data[key].dtype != object for key in data.files)
    evil = tmp_path / "evil.npz"
    np.savez(evil, centers=np.array([object()], dtype=object))
    with pytest.raises(ValueError):
        VladVocabulary.load(evil)


def _digest(folder: Path) -> dict[str, tuple[str, int, int]]:
    """Return ``{relative path: (sha256, mode, mtime_ns)}`` of every file below or at ``folder``."""
    files = [folder] if folder.is_file() else sorted(p for p in folder.rglob("*") if p.is_file())
    out = {}
    for path in files:
        stat = path.stat()
        out[path.name if folder.is_file() else path.relative_to(folder).as_posix()] = (
            hashlib.sha256(path.read_bytes()).hexdigest(),
            stat.st_mode,
            stat.st_mtime_ns,
        )
    return out


@pytest.mark.parametrize("fmt", ["ros1", "ros2-sqlite3"])
def test_bags_are_opened_read_only(tmp_path: Path, fmt: str) -> None:
    from loopgnn_ros.data.sources import SourceSpec, load_sequence
    from loopgnn_ros.data.synth import make_sequence
    from loopgnn_ros.data.synth.bagwriter import write_synth_bag
    from loopgnn_ros.learn.bench import scaled_dataset

    sequence = make_sequence(scaled_dataset(0.25), seed=2, n_frames=3)
    report = write_synth_bag(sequence, tmp_path / "bags" / "drive", progress=False, fmt=fmt)
    bag = report.path
    targets = [bag] if bag.is_file() else [bag, *bag.iterdir()]
    for target in targets:
        os.chmod(target, 0o555 if target.is_dir() else 0o444)
    before = _digest(bag)
    listing = sorted(p.name for p in bag.parent.iterdir())
    loaded = load_sequence(
        bag, SourceSpec(dataset="td2", keyframe_distance_m=0.01), cache_dir=tmp_path / "cache"
    )
    assert len(loaded) >= 2
    assert _digest(bag) == before  # same bytes, mode and mtime
    assert sorted(p.name for p in bag.parent.iterdir()) == listing  # no journal or index files left
