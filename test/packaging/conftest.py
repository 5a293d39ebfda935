"""The colcon workspace shared by the packaging tests (built once per session: it takes about a minute)."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from colcon_workspace import Workspace, build_workspace


@pytest.fixture(scope="session")
def colcon_ws(tmp_path_factory: pytest.TempPathFactory) -> Workspace:
    """Build both packages with colcon as the README says; return the workspace and its sourced env."""
    for tool in ("cmake", "c++"):
        assert shutil.which(tool), f"{tool} is missing: the colcon build of loopgnn_interfaces needs it"
    home: Path = tmp_path_factory.mktemp("colcon_home")
    return build_workspace(home)
