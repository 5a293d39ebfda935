"""Console set-up shared by the node scripts and the ``loopgnn`` command: logging, buffering, versions.

Output is line-buffered even through a pipe or into a file (``detector > log 2>&1`` shows each line as
it is written), log records of this package go out at INFO (DEBUG with ``verbose``) and third-party
libraries only from WARNING up (no "NumExpr defaulting to 2 threads").
"""

from __future__ import annotations

import logging
import os
import sys

__all__ = ["OWN_LOGGERS", "package_version", "setup_console"]

#: the loggers whose INFO records reach the console
OWN_LOGGERS = ("loopgnn_ros", "msg_adapters", "__main__")


def setup_console(verbose: bool = False, fmt: str = "%(levelname)s %(name)s: %(message)s") -> None:
    """Make stdout/stderr line-buffered; log this package at INFO (DEBUG if verbose), others at WARNING."""
    for stream in (sys.stdout, sys.stderr):
        reconfigure = getattr(stream, "reconfigure", None)
        if reconfigure is not None:
            reconfigure(line_buffering=True)
    os.environ.setdefault("RCUTILS_LOGGING_BUFFERED_STREAM", "1")  # rclpy's console: line-buffered
    root = logging.getLogger()
    if not root.handlers:  # a host (pytest, an embedding program) may have its own
        handler = logging.StreamHandler()
        handler.setFormatter(logging.Formatter(fmt))
        root.addHandler(handler)
    root.setLevel(logging.WARNING)
    for name in OWN_LOGGERS:
        logging.getLogger(name).setLevel(logging.DEBUG if verbose else logging.INFO)


def package_version() -> str:
    """Return the installed loopgnn_ros version (``package.xml``'s in a plain checkout)."""
    from importlib import metadata

    try:
        return metadata.version("loopgnn_ros")
    except metadata.PackageNotFoundError:
        import re
        from pathlib import Path

        xml = Path(__file__).resolve().parents[1] / "package.xml"
        found = (
            re.search(r"<version>([^<]+)</version>", xml.read_text(encoding="utf-8"))
            if xml.is_file()
            else None
        )
        return found.group(1) if found else "unknown"
