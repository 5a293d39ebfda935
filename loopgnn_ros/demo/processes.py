"""Node processes of a live demo session: console scripts, ROS environment, ``--ros-args``."""

from __future__ import annotations

import json
import logging
import os
import random
import shutil
import signal
import subprocess
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

__all__ = ["NodeProcess", "console_script", "random_domain_id", "ros_args", "ros_env"]

_LOG = logging.getLogger(__name__)


_ENTRY_POINTS = {
    "detector": "loopgnn_ros.nodes.detector_node",
    "pose_graph": "loopgnn_ros.nodes.pose_graph_node",
    "replay": "loopgnn_ros.nodes.replay_node",
    "loopgnn": "loopgnn_ros.cli",
}


def console_script(name: str) -> list[str]:
    """Return the command of a console script: the venv's (or PATH's) script, else ``python -c`` its main.

    Raises:
        KeyError: if ``name`` is not one of the package's node scripts.
    """
    local = Path(sys.executable).parent / name
    if local.is_file():
        return [str(local)]
    found = shutil.which(name)
    if found is not None:
        return [found]
    module = _ENTRY_POINTS[name]
    code = f"import sys; from {module} import main; sys.argv[0] = {name!r}; sys.exit(main())"
    return [sys.executable, "-c", code]


def ros_env(domain_id: int) -> dict[str, str]:
    """Return the environment of a node process in ROS domain ``domain_id`` (localhost discovery only)."""
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(domain_id)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    root = str(Path(__file__).resolve().parents[2])  # so that a checkout without `pip install -e` works
    env["PYTHONPATH"] = os.pathsep.join(p for p in (root, env.get("PYTHONPATH", "")) if p)
    env.setdefault("HOME", "/root")
    env.setdefault("ROS_LOG_DIR", "/tmp/roslog")
    env["PYTHONUNBUFFERED"] = "1"
    env.setdefault("OMP_NUM_THREADS", "1")
    return env


def random_domain_id() -> int:
    """Return a random ROS domain id away from 0 and the tests' 100..232 (isolates the demo's traffic)."""
    return random.SystemRandom().randint(20, 99)


@dataclass
class NodeProcess:
    """A node started as a separate process, with its output in a log file."""

    name: str
    command: list[str]
    env: dict[str, str]
    log_path: Path
    process: subprocess.Popen[bytes] | None = None

    def start(self) -> NodeProcess:
        """Start the process."""
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        log = self.log_path.open("ab")
        self.process = subprocess.Popen(self.command, env=self.env, stdout=log, stderr=subprocess.STDOUT)
        log.close()
        _LOG.info("started %s (pid %d), log %s", self.name, self.process.pid, self.log_path)
        return self

    def running(self) -> bool:
        """Return True while the process is alive."""
        return self.process is not None and self.process.poll() is None

    def stop(self, timeout: float = 30.0) -> int | None:
        """Stop with SIGINT (a clean rclpy shutdown), escalating to SIGTERM then SIGKILL."""
        proc = self.process
        if proc is None:
            return None
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
            if proc.poll() is not None:
                break
            proc.send_signal(sig)
            try:
                proc.wait(timeout=timeout if sig == signal.SIGINT else 5.0)
            except subprocess.TimeoutExpired:
                _LOG.warning("%s did not stop on %s", self.name, sig.name)
        return proc.poll()

    def tail(self, lines: int = 30) -> str:
        """Return the last lines of the log."""
        if not self.log_path.is_file():
            return ""
        return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-lines:])


def ros_args(
    params: Mapping[str, bool | int | float | str],
    remaps: Mapping[str, str] | None = None,
    params_files: Sequence[str | Path] = (),
) -> list[str]:
    """Return ``--ros-args`` arguments: parameter files (later ones win), then parameters and remappings."""
    out = ["--ros-args"]
    for path in params_files:
        out += ["--params-file", str(path)]
    for name, value in params.items():
        text = ("true" if value else "false") if isinstance(value, bool) else str(value)
        if isinstance(value, str):
            text = json.dumps(value) if (value == "" or value.lower() in ("true", "false")) else value
        out += ["-p", f"{name}:={text}"]
    for src, dst in (remaps or {}).items():
        out += ["-r", f"{src}:={dst}"]
    return out
