"""The README's colcon block builds both packages; the install space is what ``ros2 run`` needs."""

from __future__ import annotations

import os
import subprocess

import pytest
from colcon_workspace import Workspace

pytestmark = pytest.mark.slow

EXECUTABLES = ("detector", "pose_graph", "replay")


def _python(ws: Workspace, code: str) -> str:
    """Run ``python -c code`` in the workspace's sourced environment; return its stdout."""
    result = subprocess.run(
        ["python", "-c", code],
        env=ws.env,
        cwd=ws.root,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert result.returncode == 0, result.stderr
    return result.stdout


def test_both_packages_are_built_into_the_install_space(colcon_ws: Workspace) -> None:
    for package in ("loopgnn_interfaces", "loopgnn_ros"):
        marker = colcon_ws.install / package / "share/ament_index/resource_index/packages" / package
        assert marker.is_file(), f"{package} has no ament index marker in the install space"
        assert (colcon_ws.install / package / "share" / package / "package.xml").is_file()


def test_the_ament_index_lists_both_packages_at_their_install_prefix(colcon_ws: Workspace) -> None:
    out = _python(
        colcon_ws,
        "from ament_index_python import get_package_prefix as p\n"
        "print(p('loopgnn_ros')); print(p('loopgnn_interfaces'))",
    )
    expected = [str(colcon_ws.install / "loopgnn_ros"), str(colcon_ws.install / "loopgnn_interfaces")]
    assert out.split() == expected


def test_messages_and_code_import_from_the_install_space(colcon_ws: Workspace) -> None:
    out = _python(
        colcon_ws,
        "from rclpy.type_support import check_for_type_support\n"
        "import loopgnn_ros, msg_adapters\n"
        "from loopgnn_interfaces.msg import Keyframe, LoopClosure, LoopClosureArray\n"
        "import loopgnn_interfaces\n"
        "for cls in (Keyframe, LoopClosure, LoopClosureArray): check_for_type_support(cls)\n"
        "print(loopgnn_interfaces.__file__); print(loopgnn_ros.__file__); print(msg_adapters.__file__)",
    )
    interfaces, code, adapters = out.split()
    assert interfaces.startswith(str(colcon_ws.install / "loopgnn_interfaces" / "lib")), interfaces
    assert code.startswith(str(colcon_ws.install / "loopgnn_ros" / "lib")), code
    assert adapters.startswith(str(colcon_ws.install / "loopgnn_ros" / "lib")), adapters


@pytest.mark.parametrize("name", EXECUTABLES)
def test_executables_are_where_ros2_run_looks(colcon_ws: Workspace, name: str) -> None:
    path = colcon_ws.install / "loopgnn_ros" / "lib" / "loopgnn_ros" / name
    assert path.is_file(), f"{path} missing"
    assert os.access(path, os.X_OK), f"{path} is not executable"
    assert path.read_text().startswith("#!"), f"{path} has no interpreter line"


def test_parameter_files_and_shipped_weights_are_installed(colcon_ws: Workspace) -> None:
    share = colcon_ws.install / "loopgnn_ros" / "share" / "loopgnn_ros"
    for name in ("detector.yaml", "pose_graph.yaml", "datasets/td2.yaml", "datasets/nclt.yaml"):
        assert (share / "config" / name).is_file(), name
    out = _python(
        colcon_ws,
        "from loopgnn_ros.core.model.scorer import shipped_checkpoint_path as c\n"
        "from loopgnn_ros.core.vlad import shipped_vocabulary_path as v\n"
        "from loopgnn_ros.data.datasets import config_dir\n"
        "for p in (c('loopgnn'), v('xfeat'), config_dir()): print(p, p.exists())",
    )
    for line in out.splitlines():
        path, exists = line.split()
        assert path.startswith(str(colcon_ws.install)) and exists == "True", line


def test_the_system_ros_block_builds_with_the_tested_colcon_line() -> None:
    from colcon_workspace import readme_block

    def colcon_lines(block: str) -> list[str]:
        return [line.split("#")[0].strip() for line in block.splitlines() if "colcon build" in line]

    tested = colcon_lines(readme_block("colcon build"))
    assert tested == ["colcon build --base-paths src src/loopgnn_ros/interfaces"]
    system = readme_block("colcon build on a system ROS")
    assert [line.removeprefix("cd ~/ws && ") for line in colcon_lines(system)] == tested
    assert "source install/setup.bash" in system
