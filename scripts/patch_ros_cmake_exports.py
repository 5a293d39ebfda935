"""Point the ROS wheels' exported CMake targets at this interpreter's Python and numpy headers.

The ``ros-*`` wheels ship CMake export files (``share/<pkg>/cmake/*Export.cmake``) whose
``INTERFACE_INCLUDE_DIRECTORIES`` name the include dirs of the interpreter the wheels were built
with (``/opt/python/cp311-cp311/...``). CMake refuses imported targets with missing include dirs, so
building any interface package against them fails. This rewrites those entries to the include dirs
of the running interpreter. It is idempotent: a second run finds nothing to change.

Usage: ``VENV/bin/python scripts/patch_ros_cmake_exports.py VENV``
"""

from __future__ import annotations

import re
import sys
import sysconfig
from pathlib import Path

__all__ = ["main", "patch_exports"]

_PYTHON_INCLUDE = re.compile(r"[^\";]*/include/python3\.\d+")
_NUMPY_INCLUDE = re.compile(r"[^\";]*/site-packages/numpy/(?:_core|core)/include")
_KEY = "INTERFACE_INCLUDE_DIRECTORIES"


def _include_dirs() -> tuple[str, str]:
    """Return the Python and numpy include directories of the running interpreter."""
    import numpy

    python_include = sysconfig.get_paths()["include"]
    numpy_include = numpy.get_include()
    for path in (python_include, numpy_include):
        if not Path(path).is_dir():
            raise SystemExit(f"include dir {path} does not exist: install the Python headers (python3-dev)")
    return python_include, numpy_include


def _patch_line(line: str, python_include: str, numpy_include: str) -> str:
    """Return ``line`` with Python/numpy include dirs replaced, if it sets include dirs."""
    if _KEY not in line:
        return line
    line = _PYTHON_INCLUDE.sub(lambda _: python_include, line)
    return _NUMPY_INCLUDE.sub(lambda _: numpy_include, line)


def patch_exports(prefix: Path) -> list[Path]:
    """Rewrite the exported include dirs below ``prefix/share``; return the files that changed."""
    python_include, numpy_include = _include_dirs()
    changed = []
    for path in sorted((prefix / "share").glob("*/cmake/*.cmake")):
        text = path.read_text(encoding="utf-8")
        if _KEY not in text:
            continue
        lines = text.splitlines(keepends=True)
        new = "".join(_patch_line(line, python_include, numpy_include) for line in lines)
        if new != text:
            path.write_text(new, encoding="utf-8")
            changed.append(path)
    return changed


def main(argv: list[str]) -> int:
    """Patch the prefix given as the only argument."""
    if len(argv) != 1:
        sys.stderr.write("usage: patch_ros_cmake_exports.py PREFIX\n")
        return 2
    prefix = Path(argv[0]).resolve()
    if not (prefix / "share").is_dir():
        sys.stderr.write(f"{prefix}/share does not exist: is {prefix} a venv with the ROS wheels?\n")
        return 1
    changed = patch_exports(prefix)
    sys.stdout.write(f"patched {len(changed)} CMake export file(s) under {prefix}/share\n")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
