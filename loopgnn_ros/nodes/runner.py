"""Run an rclpy node as a console script (the ros2/demos ``main()`` idiom).

Before rclpy starts: ``-h``/``--help`` prints the node's parameters, topics and services, ``--version``
the package version, and both exit 0; an unknown argument before ``--ros-args`` is a one-line error.
Errors at start-up or while running are one line (``--debug`` adds the traceback). SIGINT (Ctrl-C) and
SIGTERM stop the node gracefully, also while it is busy: spinning stops, then the node's ``shutdown()`` runs
while the ROS context is still valid (the detector finishes and publishes the keyframe in work and flushes
its map, the pose graph adds what it received), and the process exits with status 0. A second signal
during that shutdown stops the process at once.
"""

from __future__ import annotations

import logging
import signal
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

__all__ = ["parse_script_args", "run_node"]

_OWN_FLAGS = ("-h", "--help", "--version", "--debug")
_SPIN_PERIOD_S = 0.1  # how often spinning looks at a pending signal


class _Signals:
    """The first SIGINT or SIGTERM, noted by the handler and acted on by the spin loop between callbacks.

    The handler only notes the signal: an exception raised from it would surface inside whatever the main
    thread runs at that moment (in the middle of a gtsam or OpenCV call, pybind11 turns it into a
    RuntimeError) instead of at a point where stopping is safe.
    """

    received: str | None = None

    @classmethod
    def on_signal(cls, signum: int, frame: object) -> None:
        # a second signal while the node shuts down: the default behaviour (terminate / KeyboardInterrupt)
        signal.signal(signal.SIGINT, signal.default_int_handler)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        cls.received = signal.Signals(signum).name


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
    from rclpy.signals import SignalHandlerOptions

    log = logging.getLogger(name.replace(" ", "_"))
    # rclpy's own handlers would invalidate the context at once, before the node could finish its work
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    _Signals.received = None
    previous = {sig: signal.signal(sig, _Signals.on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    node = None
    code = 0
    try:
        node = create_node()
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        while rclpy.ok() and _Signals.received is None:
            executor.spin_once(timeout_sec=_SPIN_PERIOD_S)
        if _Signals.received is not None:
            node.get_logger().info(f"{_Signals.received}: stopping the {name}")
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
        try:
            if node is not None:
                node.shutdown()
                node.destroy_node()
        finally:
            rclpy.try_shutdown()
            for sig, handler in previous.items():
                signal.signal(sig, handler)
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
