"""Entry point placeholder: replaced when its issue lands."""

import sys


def main() -> None:
    """Exit with a clear message: this executable is not built yet."""
    sys.stderr.write("loopgnn_ros: 'replay_node' is not built yet\n")
    sys.exit(3)
