"""Run an rclpy node as a console script (the ros2/demos ``main()`` idiom).

Before rclpy starts: ``-h``/``--help`` prints the node's parameters, topics and services, ``--version``
the package version, and both exit 0; an unknown argument before ``--ros-args`` is a one-line error.
Errors at start-up or while running are one line (``--debug`` adds the traceback); Ctrl-C stops the
node cleanly, also while it is busy.
"""

from __future__ import annotations

import logging
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

__all__ = ["parse_script_args", "run_node"]

_OWN_FLAGS = ("-h", "--help", "--version", "--debug")


def parse_script_args(prog: str, argv: Sequence[str]) -> set[str]:
    """Return the script's own flags among ``argv[1:]`` (before ``--ros-args``).

    Raises:
        SystemExit: with status 2 and a one-line message for an unknown argument.
    """
    own: list[str] = []
    for arg in argv[1:]:
        if arg == "--ros-args":
            break
        own.append(arg)
    unknown = [a for a in own if a not in _OWN_FLAGS]
    if unknown:
        sys.stderr.write(
            f"{prog}: unknown argument {unknown[0]} (node parameters go after --ros-args: "
            f"{prog} --ros-args -p NAME:=VALUE; see {prog} --help)\n"
        )
        raise SystemExit(2)
    return set(own)


def run_node(
    create_node: Callable[[], Any],
    name: str,
    startup_errors: tuple[type[BaseException], ...],
    argv: Sequence[str] | None = None,
    help_text: Callable[[str], str] | None = None,
) -> None:
    """Spin the node ``create_node()`` until shutdown, then ``shutdown()`` and destroy it, and exit.

    Ctrl-C and an external shutdown end it cleanly (status 0); one of ``startup_errors`` is logged as
    "cannot start the <name>" and exits with status 2; any other error is one line with status 1.
    """
    from loopgnn_ros.console import package_version, setup_console

    args = list(sys.argv if argv is None else argv)
    script = Path(args[0]).name if args else ""
    prog = (
        script if script and script not in ("-c",) and not script.endswith(".py") else name.replace(" ", "_")
    )
    flags = parse_script_args(prog, args)
    if flags & {"-h", "--help"}:
        sys.stdout.write(help_text(prog) if help_text else f"usage: {prog} [--ros-args ...]\n")
        raise SystemExit(0)
    if "--version" in flags:
        sys.stdout.write(f"{prog} (loopgnn_ros) {package_version()}\n")
        raise SystemExit(0)
    debug = "--debug" in flags
    setup_console(fmt="[%(levelname)s] %(name)s: %(message)s")
    sys.exit(_spin(create_node, name, startup_errors, [a for a in args if a != "--debug"], debug))


def _spin(
    create_node: Callable[[], Any],
    name: str,
    startup_errors: tuple[type[BaseException], ...],
    args: list[str],
    debug: bool,
) -> int:
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

    log = logging.getLogger(name.replace(" ", "_"))
    rclpy.init(args=args)
    node = None
    code = 0
    try:
        node = create_node()
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception as exc:
        if node is None:
            text = str(exc) if isinstance(exc, startup_errors) else f"{type(exc).__name__}: {exc}"
            log.error("cannot start the %s: %s", name, text, exc_info=debug)
            code = 2
        else:
            code = _failed(log, name, exc, debug)
    finally:
        if node is not None:
            node.shutdown()
            node.destroy_node()
        rclpy.try_shutdown()
    return code


def _failed(log: logging.Logger, name: str, exc: BaseException, debug: bool) -> int:
    """Log an error of a running node in one line (0 if it only came from Ctrl-C's shutdown)."""
    import rclpy

    if not rclpy.ok():  # a callback ran into the context Ctrl-C just shut down: a clean stop
        return 0
    log.error("the %s failed: %s: %s (run with --debug for the traceback)", name, type(exc).__name__, exc)
    if debug:
        log.exception("traceback")
    return 1
