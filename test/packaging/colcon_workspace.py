"""Build a colcon workspace the way the README's colcon section says, with the clone at ``src/loopgnn_ros``.

The README's fenced blocks that follow a ``<!-- test/packaging: NAME -->`` marker are what these tests
run, literally: :func:`readme_block` extracts them. ``HOME`` is a temporary directory, so the README's
``~/ws`` is a fresh workspace; ``~/ws/src/loopgnn_ros`` is a copy of this checkout (tracked and untracked,
not ignored, files: what a clone of the working tree holds) whose ``.venv`` is the venv running the tests
(what ``make setup`` in the clone makes).
"""

from __future__ import annotations

import os
import shlex
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
README = ROOT / "README.md"

# Variables of the test process that must not leak into a workspace shell: the checkout on PYTHONPATH,
# prefixes of other builds, and the ROS wheels' re-exec guard (the install space's python re-execs itself).
_DROPPED = ("PYTHONPATH", "AMENT_PREFIX_PATH", "CMAKE_PREFIX_PATH", "COLCON_PREFIX_PATH", "VIRTUAL_ENV")
_DROPPED_PREFIXES = ("_ROS_WHEELS", "COLCON_", "PYTEST_")


@dataclass(frozen=True)
class Workspace:
    """A built workspace: its root and the environment of a shell that sourced ``install/setup.bash``."""

    root: Path
    env: dict[str, str]

    @property
    def install(self) -> Path:
        """Return the install space."""
        return self.root / "install"


def readme_block(name: str) -> str:
    """Return the fenced code block after the README marker ``<!-- test/packaging: name -->``."""
    lines = README.read_text(encoding="utf-8").splitlines()
    marker = f"<!-- test/packaging: {name} -->"
    start = lines.index(marker)
    fence = next(i for i in range(start + 1, len(lines)) if lines[i].startswith("```"))
    end = next(i for i in range(fence + 1, len(lines)) if lines[i].startswith("```"))
    return "\n".join(lines[fence + 1 : end]) + "\n"


def clean_env(home: Path) -> dict[str, str]:
    """Return the test process's environment without its Python path, prefixes and re-exec guard."""
    env = {k: v for k, v in os.environ.items() if k not in _DROPPED and not k.startswith(_DROPPED_PREFIXES)}
    env["HOME"] = str(home)
    env["PATH"] = "/usr/local/bin:/usr/bin:/bin"
    env["ROS_LOG_DIR"] = str(home / "ros_log")
    return env


def copy_clone(dest: Path) -> None:
    """Copy the files a clone of this working tree holds to ``dest`` and link its ``.venv`` to ours."""
    listed = subprocess.run(
        ["git", "-C", str(ROOT), "ls-files", "--cached", "--others", "--exclude-standard", "-z"],
        check=True,
        capture_output=True,
    ).stdout.decode()
    for rel in filter(None, listed.split("\0")):
        source = ROOT / rel
        if source.is_file():
            (dest / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(source, dest / rel)
    (dest / ".venv").symlink_to(sys.prefix, target_is_directory=True)


def build_workspace(home: Path) -> Workspace:
    """Run the README's pip-only colcon block in ``home/ws``; return the sourced environment."""
    copy_clone(home / "ws" / "src" / "loopgnn_ros")
    env_file = home / "workspace.env"
    script = readme_block("colcon build") + f'env -0 > "{env_file}"\n'
    result = subprocess.run(
        ["bash", "-e", "-o", "pipefail", "-c", script],
        env=clean_env(home),
        capture_output=True,
        text=True,
        timeout=900,
        check=False,
    )
    if result.returncode != 0:
        raise AssertionError(
            f"the README's colcon block failed ({result.returncode}):\n{script}\n"
            f"stdout:\n{result.stdout[-4000:]}\nstderr:\n{result.stderr[-4000:]}"
        )
    pairs = (item.split("=", 1) for item in env_file.read_text().split("\0") if "=" in item)
    return Workspace(root=home / "ws", env=dict(pairs))


def ros2_run_argv(ws: Workspace, line: str) -> list[str]:
    """Return the command ``ros2 run PKG EXE ARGS...`` runs: ``<prefix of PKG>/lib/PKG/EXE ARGS...``.

    The prefix comes from the ament index of the sourced workspace, as ``ros2 run`` finds it.
    """
    words = shlex.split(line)
    assert words[:2] == ["ros2", "run"] and len(words) >= 4, f"not a 'ros2 run PKG EXE' line: {line}"
    package, executable, args = words[2], words[3], words[4:]
    from ament_index_python.packages import get_package_prefix

    saved = os.environ.get("AMENT_PREFIX_PATH")
    os.environ["AMENT_PREFIX_PATH"] = ws.env["AMENT_PREFIX_PATH"]
    try:
        prefix = Path(get_package_prefix(package))
    finally:
        if saved is None:
            del os.environ["AMENT_PREFIX_PATH"]
        else:
            os.environ["AMENT_PREFIX_PATH"] = saved
    path = prefix / "lib" / package / executable
    assert path.is_file() and os.access(path, os.X_OK), f"ros2 run would not find {path}"
    return [str(path), *args]
