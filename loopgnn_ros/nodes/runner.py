"""Run an rclpy node as a console script (the ros2/demos ``main()`` idiom)."""

from __future__ import annotations

import logging
import sys
from collections.abc import Callable, Sequence
from typing import Any

__all__ = ["run_node"]


def run_node(
    create_node: Callable[[], Any],
    name: str,
    startup_errors: tuple[type[BaseException], ...],
    argv: Sequence[str] | None = None,
) -> None:
    """Spin the node ``create_node()`` until shutdown, then ``shutdown()`` and destroy it, and exit.

    Ctrl-C and an external shutdown end it cleanly (status 0); one of ``startup_errors`` is logged as
    "cannot start the <name>" and exits with status 2.
    """
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

    args = list(sys.argv if argv is None else argv)
    logging.basicConfig(level=logging.INFO, format="[%(levelname)s] %(name)s: %(message)s")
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
    except startup_errors as exc:
        logging.getLogger(name.replace(" ", "_")).error("cannot start the %s: %s", name, exc)
        code = 2
    finally:
        if node is not None:
            node.shutdown()
            node.destroy_node()
        rclpy.try_shutdown()
    sys.exit(code)
