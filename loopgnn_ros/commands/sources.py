"""The input flags the data commands share, and the one loop that reads their input sequences.

`add_source_arguments` declares the INPUT sequences, ``--dataset`` (and ``--loop-gt``), how an image
folder is prepared (``--image-size``, ``--rim-mask``) and, for the commands that extract features,
``--extractor``, ``--max-keypoints``, ``--device`` and ``--extractor-backend`` with the defaults of
`EvalSettings`.
`iter_sequences` loads the inputs through `loopgnn_ros.data.sources.load_sequence`.
`add_seeds_argument` gives every command the same seed list: ``--seeds 0 1 2`` (``0,1,2`` is read too).
"""

from __future__ import annotations

import argparse
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from loopgnn_ros.data.preparation import DEFAULT_IMAGE_SIZE, RIM_MASKS, ImageSize

if TYPE_CHECKING:
    from loopgnn_ros.data.sequence import KeyframeSequence
    from loopgnn_ros.data.sources import SourceSpec

__all__ = [
    "SourceError",
    "add_cache_arguments",
    "add_nclt_arguments",
    "add_seeds_argument",
    "add_source_arguments",
    "cache_dir_of",
    "disable_progress_bars",
    "iter_sequences",
    "source_spec",
]

_INPUTS_HELP = "bags, raw NCLT sessions, keyframe folders or image folders (with --loop-gt)"


class SourceError(Exception):
    """An input sequence cannot be read (it does not exist, or its reader rejects it)."""

    def __init__(self, path: Path, cause: Exception) -> None:
        super().__init__(f"cannot read {path}: {cause}")
        self.path = path
        self.cause = cause


def add_source_arguments(
    parser: argparse.ArgumentParser,
    *,
    nargs: str = "+",
    inputs_help: str = _INPUTS_HELP,
    loop_gt: bool = True,
    features: bool = True,
) -> None:
    """Declare the INPUT sequences, ``--dataset``, ``--loop-gt`` and the feature-extractor flags.

    Args:
        parser: the sub-command's parser.
        nargs: ``+`` (at least one input) or ``*`` (inputs optional, e.g. beside ``--synthetic``).
        inputs_help: help text of the INPUT positional.
        loop_gt: declare ``--loop-gt`` (the loop matrix of an image folder).
        features: declare ``--extractor``, ``--max-keypoints``, ``--device`` and ``--extractor-backend``.
    """
    parser.add_argument("inputs", nargs=nargs, type=Path, metavar="INPUT", help=inputs_help)
    parser.add_argument(
        "--dataset", default=None, help="dataset config of the inputs (td2, nclt or a YAML); default: detect"
    )
    if loop_gt:
        parser.add_argument("--loop-gt", type=Path, default=None, help="loop matrix of an image folder")
    _add_image_folder_arguments(parser)
    add_nclt_arguments(parser)
    if features:
        from loopgnn_ros.core.features.base import BACKENDS
        from loopgnn_ros.learn.methods.settings import EvalSettings

        defaults = EvalSettings()
        parser.add_argument(
            "--extractor", default=defaults.extractor, help="local feature extractor (default: %(default)s)"
        )
        parser.add_argument(
            "--max-keypoints",
            type=int,
            default=defaults.max_keypoints,
            help="keypoints per image (default: %(default)s)",
        )
        parser.add_argument(
            "--device",
            default=defaults.device,
            help="torch device of learned models and deep extractors (default: %(default)s)",
        )
        parser.add_argument(
            "--extractor-backend",
            choices=BACKENDS,
            default=defaults.extractor_backend,
            help="runtime of the XFeat network: auto = onnxruntime when loopgnn_ros/weights/xfeat.onnx "
            "matches the torch weights, else torch (default: %(default)s)",
        )


def _image_size(text: str) -> ImageSize:
    try:
        return ImageSize.parse(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from exc


def _add_image_folder_arguments(parser: argparse.ArgumentParser) -> None:
    """Declare how an image folder is prepared: ``--image-size`` and ``--rim-mask``."""
    parser.add_argument(
        "--image-size",
        type=_image_size,
        default=None,
        metavar="SIZE",
        help="size image folders are prepared at: N = long side N px, aspect ratio kept (default "
        f"{DEFAULT_IMAGE_SIZE}; with --dataset: the dataset's size), 'native', or WxH exactly (512x512 "
        "stretches as image folders were before); bags and keyframe folders always take their dataset's size",
    )
    parser.add_argument(
        "--rim-mask",
        choices=RIM_MASKS,
        default=None,
        help="auto (default): if an image folder's frames share a dark circular lens border (fisheye-like "
        "lens), fill it from each frame's content before extraction; off: keep it",
    )


def add_nclt_arguments(parser: argparse.ArgumentParser) -> None:
    """Declare how a raw NCLT session is read: ``--camera`` and ``--date``."""
    parser.add_argument(
        "--camera",
        type=int,
        choices=range(6),
        default=None,
        metavar="N",
        help="Ladybug3 camera 0-5 of raw NCLT sessions (default 5; others need cam_params K_camN, x_lb3_cN)",
    )
    parser.add_argument(
        "--date", default=None, help="date of a raw NCLT session folder that holds several (YYYY-MM-DD)"
    )


class _Seeds(argparse.Action):
    """Collect seeds given as ``0 1 2`` (or the older ``0,1,2``) into one list of ints."""

    def __call__(
        self,
        parser: argparse.ArgumentParser,
        namespace: argparse.Namespace,
        values: str | Sequence[Any] | None,
        option_string: str | None = None,
    ) -> None:
        items = [values] if isinstance(values, str) else list(values or [])
        try:
            seeds = [int(part) for item in items for part in str(item).split(",") if part.strip()]
        except ValueError:
            parser.error(f"{option_string} takes integer seeds, got {' '.join(map(str, items))!r}")
        setattr(namespace, self.dest, seeds)


def add_seeds_argument(parser: argparse.ArgumentParser, flag: str, default: Sequence[int], text: str) -> None:
    """Declare a list of synthetic sequence seeds, written ``FLAG 0 1 2``."""
    shown = " ".join(str(s) for s in default)
    parser.add_argument(
        flag,
        nargs="*",
        action=_Seeds,
        default=list(default),
        metavar="SEED",
        help=f"{text} (default: {shown})",
    )


def source_spec(args: argparse.Namespace, *, keyframe_distance_m: float | None = None) -> SourceSpec:
    """Return how to read the inputs named on the command line (dataset, loop matrix, image folders)."""
    from loopgnn_ros.data.sources import SourceSpec

    return SourceSpec(
        dataset=args.dataset,
        loop_gt=getattr(args, "loop_gt", None),
        keyframe_distance_m=keyframe_distance_m,
        image_size=getattr(args, "image_size", None),
        rim_mask=getattr(args, "rim_mask", None),
        camera=getattr(args, "camera", None),
        date=getattr(args, "date", None),
    )


def add_cache_arguments(parser: argparse.ArgumentParser, what: str) -> None:
    """Declare ``--cache-dir`` (alias ``--cache``) and ``--no-cache``: the cache flags of evaluate, train."""
    parser.add_argument(
        "--cache-dir",
        "--cache",
        dest="cache_dir",
        type=Path,
        default=None,
        help=f"{what} cache (default: $LOOPGNN_CACHE_DIR or ~/.cache/loopgnn_ros)",
    )
    parser.add_argument("--no-cache", action="store_true", help="do not read or write the cache")


def cache_dir_of(args: argparse.Namespace) -> Path | None:
    """Return the cache folder the cache flags name (None with ``--no-cache``)."""
    from loopgnn_ros.data.cache import default_cache_dir

    if getattr(args, "no_cache", False):
        return None
    return args.cache_dir or default_cache_dir()


def disable_progress_bars() -> None:
    """Hide every tqdm bar of this process, those of the library code included.

    ``TQDM_DISABLE`` covers child processes and a tqdm imported later; tqdm reads it once, at import, so
    the class already imported is switched off as well.
    """
    import os
    from functools import partialmethod

    import tqdm.std

    os.environ["TQDM_DISABLE"] = "1"
    if not getattr(tqdm.std.tqdm, "_loopgnn_disabled", False):
        tqdm.std.tqdm.__init__ = partialmethod(tqdm.std.tqdm.__init__, disable=True)  # type: ignore[method-assign]
        tqdm.std.tqdm._loopgnn_disabled = True  # type: ignore[attr-defined]


def iter_sequences(
    args: argparse.Namespace,
    *,
    cache_dir: Path | None = None,
    keyframe_distance_m: float | None = None,
    progress: bool = False,
) -> Iterator[tuple[Path, KeyframeSequence]]:
    """Load the INPUT sequences one at a time, yielding each with its path.

    Raises:
        SourceError: if an input does not exist or cannot be read.
    """
    from loopgnn_ros.data.sources import load_sequence

    spec = source_spec(args, keyframe_distance_m=keyframe_distance_m)
    for path in args.inputs:
        try:
            sequence = load_sequence(path, spec, cache_dir=cache_dir, progress=progress)
        except (FileNotFoundError, ValueError) as exc:
            raise SourceError(path, exc) from exc
        yield path, sequence
