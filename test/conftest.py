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

import contextlib
import fcntl
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

#: Domain ids handed out; Fast DDS's default port mapping allows 0..232, 0 is everyone's default.
_DOMAIN_RANGE = range(100, 233)
_LOCK_DIR = Path(tempfile.gettempdir()) / "loopgnn_ros_domains"


@contextlib.contextmanager
def _lock_free_domain() -> Iterator[int]:
    """Hold an exclusive lock on a random unused domain id for the duration of the block."""
    _LOCK_DIR.mkdir(parents=True, exist_ok=True)
    candidates = list(_DOMAIN_RANGE)
    random.SystemRandom().shuffle(candidates)
    for domain in candidates:
        handle = (_LOCK_DIR / f"{domain}.lock").open("w")
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            handle.close()
            continue
        try:
            yield domain
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)
            handle.close()
        return
    raise RuntimeError(f"no free ROS domain id in {_DOMAIN_RANGE}: too many ROS tests running at once")


@pytest.fixture
def ros_domain(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> Iterator[int]:
    """Export a ROS_DOMAIN_ID unique on this machine (and localhost-only discovery); yield it."""
    with _lock_free_domain() as domain:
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
