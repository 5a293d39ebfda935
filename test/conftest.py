"""Shared pytest fixtures for tests that run real ROS 2 nodes and DDS traffic.

Several developers (and CI) run tests on one machine at the same time, so every ROS test must use its
own DDS domain. Use the fixtures here rather than calling ``rclpy.init()`` yourself::

    @pytest.mark.ros
    def test_talks(ros_context, ros_process, spin_until):
        node = rclpy.create_node("listener", context=ros_context)
        child = ros_process(["-c", PUBLISHER_CODE])        # inherits ROS_DOMAIN_ID
        assert spin_until(node, lambda: received, timeout_s=20.0)

* ``ros_domain``: a ROS_DOMAIN_ID that no other test on this machine holds (an exclusive file lock
  under the temp dir), exported to the test process and every child it starts; discovery is kept
  on localhost. Also sets ``HOME`` and ``ROS_LOG_DIR`` when missing (rclpy needs them).
* ``ros_context``: an rclpy Context initialised on that domain, shut down after the test.
* ``spin_until``: spin a node or executor until a predicate holds or a timeout passes (bounded waits).
* ``ros_process``: start ``python ARGS...`` with the test's environment; stopped (SIGINT, then kill)
  after the test, so no Fast DDS process outlives it.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from loopgnn_ros.learn.bench import free_domain  # one domain-lock scheme for tests and bench


@pytest.fixture
def ros_domain(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> Iterator[int]:
    """Export a ROS_DOMAIN_ID unique on this machine (and localhost-only discovery); yield it."""
    with free_domain() as domain:
        monkeypatch.setenv("ROS_DOMAIN_ID", str(domain))
        monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        monkeypatch.delenv("ROS_STATIC_PEERS", raising=False)
        if not os.environ.get("HOME"):
            monkeypatch.setenv("HOME", str(tmp_path))
        if not os.environ.get("ROS_LOG_DIR"):
            monkeypatch.setenv("ROS_LOG_DIR", str(tmp_path / "ros_log"))
        yield domain


@pytest.fixture
def ros_context(ros_domain: int) -> Iterator[Any]:
    """Yield an rclpy Context initialised on ``ros_domain``; shut it down afterwards."""
    import rclpy
    from rclpy.context import Context

    context = Context()
    rclpy.init(context=context, domain_id=ros_domain)
    try:
        yield context
    finally:
        context.try_shutdown()


@pytest.fixture
def spin_until() -> Callable[..., bool]:
    """Return ``spin_until(node_or_executor, predicate, timeout_s=10.0) -> bool`` (True if it held)."""
    from rclpy.executors import Executor, SingleThreadedExecutor

    def _spin_until(target: Any, predicate: Callable[[], bool], timeout_s: float = 10.0) -> bool:
        owned = not isinstance(target, Executor)
        executor = SingleThreadedExecutor(context=target.context) if owned else target
        if owned:
            executor.add_node(target)
        try:
            deadline = time.monotonic() + timeout_s
            while not predicate():
                if time.monotonic() > deadline:
                    return False
                executor.spin_once(timeout_sec=0.05)
            return True
        finally:
            if owned:
                executor.remove_node(target)
                executor.shutdown()

    return _spin_until


@pytest.fixture
def ros_process(ros_domain: int) -> Iterator[Callable[..., subprocess.Popen[str]]]:
    """Return ``start(args, **popen_kwargs)`` running ``sys.executable *args``; stop all at teardown."""
    started: list[subprocess.Popen[str]] = []

    def _start(args: list[str], **kwargs: Any) -> subprocess.Popen[str]:
        kwargs.setdefault("stdout", subprocess.PIPE)
        kwargs.setdefault("stderr", subprocess.PIPE)
        kwargs.setdefault("text", True)
        process = subprocess.Popen([sys.executable, *args], env=dict(os.environ), **kwargs)
        started.append(process)
        return process

    yield _start
    for process in started:
        if process.poll() is None:
            process.send_signal(signal.SIGINT)
    for process in started:
        try:
            process.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            process.kill()
            process.communicate()


@pytest.fixture(autouse=True)
def _own_cache(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    """Give every test its own default cache (`loopgnn evaluate` / `train` cache by default)."""
    monkeypatch.setenv("LOOPGNN_CACHE_DIR", str(tmp_path / "loopgnn_cache"))
