"""The ``loopgnn`` command: one entry point for data, training, evaluation, benchmark and demo.

Each sub-command lives in ``loopgnn_ros.commands.<name>`` and provides
``add_arguments(parser)`` and ``run(args) -> int``. Modules are imported only when their
sub-command runs, so ``loopgnn --help`` is instant and a missing optional stage fails clearly.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import shlex
import sys
from collections.abc import Sequence

from loopgnn_ros.console import setup_console

__all__ = ["COMMANDS", "main"]

#: sub-command -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "synth": ("loopgnn_ros.commands.synth", "generate a synthetic TD2/NCLT-style bag"),
    "extract": (
        "loopgnn_ros.commands.extract",
        "extract keyframes and local features into a cache",
    ),
    "convert": ("loopgnn_ros.commands.convert", "convert a raw NCLT session into a ROS 2 (or ROS 1) bag"),
    "export-onnx": (
        "loopgnn_ros.commands.export_onnx",
        "export the XFeat network to ONNX (the onnxruntime extractor backend)",
    ),
    "fit-vocab": ("loopgnn_ros.commands.fit_vocab", "fit a VLAD vocabulary on training keyframes"),
    "train": ("loopgnn_ros.commands.train", "train LoopGNN / Pair-NetVLAD on labelled sequences"),
    "evaluate": (
        "loopgnn_ros.commands.evaluate",
        "evaluate methods (Table I, ablations, efficiency)",
    ),
    "bench": ("loopgnn_ros.commands.bench", "benchmark per-stage latency, memory and throughput"),
    "demo": ("loopgnn_ros.commands.demo", "run detector + pose graph on a synthetic bag over DDS"),
    "call": ("loopgnn_ros.commands.call", "call save_map / save_trajectory of a running node"),
    "ate": ("loopgnn_ros.commands.ate", "score a TUM trajectory against ground truth (evo), with a plot"),
}


def _build_parser() -> argparse.ArgumentParser:
    from loopgnn_ros.console import package_version

    parser = argparse.ArgumentParser(prog="loopgnn", description=__doc__.splitlines()[0])
    parser.add_argument("-v", "--verbose", action="store_true", help="log debug messages")
    parser.add_argument("--debug", action="store_true", help="show the traceback of an error")
    parser.add_argument("--version", action="version", version=f"loopgnn (loopgnn_ros) {package_version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (_, text) in COMMANDS.items():
        sub.add_parser(name, help=text, add_help=False)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``loopgnn`` command line and return its exit code."""
    args_list = list(sys.argv[1:] if argv is None else argv)
    parser = _build_parser()
    head, rest = parser.parse_known_args(args_list)
    if head.command is None:
        parser.print_help()
        return 2
    setup_console(verbose=head.verbose)
    module_name, text = COMMANDS[head.command]
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        if exc.name != module_name:
            raise
        sys.stderr.write(f"loopgnn {head.command}: not built yet ({module_name} is missing)\n")
        return 3
    sub_parser = argparse.ArgumentParser(prog=f"loopgnn {head.command}", description=text)
    module.add_arguments(sub_parser)
    sub_args = sub_parser.parse_args(rest)
    # what a command's outputs (a trained checkpoint) record of their origin
    sub_args.command_line = shlex.join(["loopgnn", *args_list])
    try:
        return int(module.run(sub_args) or 0)
    except KeyboardInterrupt:
        return 130
    except Exception as exc:  # one line naming what was wrong; --debug for the traceback
        if head.debug:
            raise
        kind = "" if isinstance(exc, (ValueError, OSError)) else f"{type(exc).__name__}: "
        logging.getLogger("loopgnn_ros.cli").error(
            "loopgnn %s: %s%s (run with --debug for the traceback)", head.command, kind, exc
        )
        return 2


if __name__ == "__main__":
    sys.exit(main())
