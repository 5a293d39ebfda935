"""What the ONNX Runtime backends share: session options, loading, file digests and export metadata.

Used by XFeat's network (:mod:`loopgnn_ros.core.features.xfeat_onnx`) and the clique network
(:mod:`loopgnn_ros.core.model.gnn_onnx`). Each ``.onnx`` records the SHA-256 of the torch weights it was
exported from, so a stale export is refused instead of silently giving other results.
"""

from __future__ import annotations

import functools
import hashlib
import importlib.util
import logging
from pathlib import Path
from typing import Any

import torch

from loopgnn_ros.core.features.base import BACKENDS

__all__ = [
    "OnnxUnavailableError",
    "fall_back",
    "memoised_sha256",
    "open_session",
    "record_metadata",
    "session_options",
    "wants_onnxruntime",
]

_LOG = logging.getLogger(__name__)
_WARNED: set[str] = set()


class OnnxUnavailableError(RuntimeError):
    """An ONNX Runtime backend cannot run: no package, no (or a corrupt) file, or other weights."""


def wants_onnxruntime(setting: str, requested: str, device: str) -> bool:
    """Return whether the backend ``requested`` for ``setting`` tries ONNX Runtime on ``device``.

    ``torch`` never does, nor ``auto`` on a non-CPU device (torch is meant there).

    Raises:
        ValueError: an unknown backend, or ``onnxruntime`` asked for on a non-CPU device.
    """
    if requested not in BACKENDS:
        raise ValueError(f"{setting}={requested!r} is not one of {', '.join(BACKENDS)}")
    if requested == "torch":
        return False
    if torch.device(device).type != "cpu":
        if requested == "onnxruntime":
            raise ValueError(f"{setting}=onnxruntime runs on the CPU only, not on device {device!r}")
        return False
    return True


def fall_back(setting: str, requested: str, reason: str, what: str) -> None:
    """Handle an ONNX Runtime backend that cannot run: an error if asked for, else one warning per reason.

    Raises:
        OnnxUnavailableError: ``requested`` is ``onnxruntime`` (the message says why it cannot run).
    """
    if requested == "onnxruntime":
        raise OnnxUnavailableError(f"{setting}=onnxruntime: {reason}")
    if reason not in _WARNED:
        _WARNED.add(reason)
        _LOG.warning("%s runs in torch (%s=auto): %s", what, setting, reason)


@functools.lru_cache(maxsize=16)
def _sha_of(path: str, mtime_ns: int, size: int) -> str:
    digest = hashlib.sha256()
    with Path(path).open("rb") as stream:
        for chunk in iter(lambda: stream.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def memoised_sha256(path: Path) -> str:
    """Return the hex SHA-256 of a file (memoised while its modification time and size are unchanged)."""
    stat = Path(path).stat()
    return _sha_of(str(Path(path).resolve()), stat.st_mtime_ns, stat.st_size)


def session_options(num_threads: int) -> Any:
    """Return ORT session options: ``num_threads`` non-spinning intra-op threads, sequential, ALL opts."""
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.intra_op_num_threads = max(int(num_threads), 1)
    options.inter_op_num_threads = 1
    options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    options.log_severity_level = 3  # errors only: ORT's warnings are about its own graph rewrites
    # idle pool threads sleep instead of spinning: spinning ones took the shared cores from the
    # verification thread and from torch (README "Performance", extraction)
    options.add_session_config_entry("session.intra_op.allow_spinning", "0")
    return options


def open_session(path: Path, num_threads: int, what: str, how_to_make: str) -> Any:
    """Return an ORT CPU session of ``path``, the ``what`` network; ``how_to_make`` tells how to write it.

    Raises:
        OnnxUnavailableError: no onnxruntime, no file, or a file ORT cannot load.
    """
    if importlib.util.find_spec("onnxruntime") is None:
        raise OnnxUnavailableError(
            "the onnxruntime package is not installed (pip install -r requirements.txt)"
        )
    if not path.is_file():
        raise OnnxUnavailableError(f"no {what} ONNX file at {path}: {how_to_make}")
    import onnxruntime as ort

    try:
        options = session_options(num_threads)
        return ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
    except Exception as exc:  # ORT raises its own exception types for unreadable or invalid models
        raise OnnxUnavailableError(f"ONNX Runtime cannot load {path}: {exc}") from exc


def record_metadata(path: Path, values: dict[str, str]) -> None:
    """Add ``values`` to the metadata of the ONNX model at ``path`` and check it (rewrites the file).

    Raises:
        ImportError: the ``onnx`` package is missing (``pip install -r requirements.txt``).
    """
    import onnx

    model = onnx.load(str(path))
    for key, value in values.items():
        entry = model.metadata_props.add()
        entry.key, entry.value = key, value
    model.producer_name = "loopgnn_ros export-onnx"
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
