"""``loopgnn call``: call a node's ``std_srvs/Trigger`` service without the ros2 CLI (rclpy client)."""

from __future__ import annotations

import argparse
import sys

__all__ = ["SERVICES", "add_arguments", "call_trigger", "run"]

#: service -> the node that serves it by default
SERVICES = {"save_map": "detector", "save_trajectory": "pose_graph"}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the call options to ``parser``."""
    parser.add_argument(
        "service", choices=tuple(SERVICES), help="save_map (detector) | save_trajectory (pose_graph)"
    )
    parser.add_argument(
        "--node", default=None, help="node name or /namespace/name (default: the service's node)"
    )
    parser.add_argument(
        "--timeout", type=float, default=10.0, help="seconds to wait for the service and its answer"
    )


def call_trigger(service: str, timeout_s: float, context: object | None = None) -> tuple[bool, str]:
    """Call the ``std_srvs/Trigger`` service ``service``; return its ``(success, message)``.

    Raises:
        TimeoutError: if the service is not there or does not answer within ``timeout_s``.
    """
    import rclpy
    from std_srvs.srv import Trigger

    node = rclpy.create_node("loopgnn_call", context=context)  # type: ignore[arg-type]
    try:
        client = node.create_client(Trigger, service)
        if not client.wait_for_service(timeout_sec=timeout_s):
            raise TimeoutError(
                f"no service {service} after {timeout_s:g} s: is the node running (same ROS_DOMAIN_ID)?"
            )
        future = client.call_async(Trigger.Request())
        rclpy.spin_until_future_complete(node, future, timeout_sec=timeout_s)
        if not future.done() or future.result() is None:
            raise TimeoutError(f"{service} did not answer within {timeout_s:g} s")
        response = future.result()
        return bool(response.success), str(response.message)
    finally:
        node.destroy_node()


def run(args: argparse.Namespace) -> int:
    """Call the service and print its answer; return 0 on success, 1 if the node reports failure."""
    import rclpy

    node = args.node or SERVICES[args.service]
    service = f"{node.rstrip('/')}/{args.service}" if node.startswith("/") else f"/{node}/{args.service}"
    rclpy.init(args=["loopgnn_call"])
    try:
        success, message = call_trigger(service, args.timeout)
    finally:
        rclpy.try_shutdown()
    sys.stdout.write(f"{service}: {message}\n")
    return 0 if success else 1
