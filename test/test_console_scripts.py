"""The console scripts as a user meets them: --help, --version, one-line errors, unknown parameters, pipes."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SCRIPTS = {
    "detector": "from loopgnn_ros.nodes.detector_node import main; main()",
    "pose_graph": "from loopgnn_ros.nodes.pose_graph_node import main; main()",
    "replay": "from loopgnn_ros.nodes.replay_node import main; main()",
    "loopgnn": "import sys; from loopgnn_ros.cli import main; sys.exit(main())",
}


def _env(tmp_path: Path) -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(REPO), env.get("PYTHONPATH")]))
    env["ROS_LOG_DIR"] = str(tmp_path / "ros_log")  # rclpy writes here once it starts
    env.pop("PYTHONUNBUFFERED", None)
    return env


def _run(
    script: str, args: list[str], tmp_path: Path, timeout: float = 120.0
) -> subprocess.CompletedProcess[str]:
    code = f"import sys; sys.argv[0] = {script!r}; {SCRIPTS[script]}"
    return subprocess.run(
        [sys.executable, "-c", code, *args],
        env=_env(tmp_path),
        cwd=str(tmp_path),
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
    )


def _lines(result: subprocess.CompletedProcess[str]) -> list[str]:
    return [line for line in (result.stdout + result.stderr).splitlines() if line.strip()]


@pytest.mark.parametrize(
    ("script", "expected"),
    [
        (
            "detector",
            ["max_keypoints = 2048  [16, 16384]", "max_closures = 3", "image_topic = image", "~/save_map"],
        ),
        (
            "pose_graph",
            ["robust_kernel = huber  huber | cauchy | dcs | none", "max_queued_loops", "~/save_trajectory"],
        ),
        ("replay", ["--rate", "--wait-subscribers", "--no-progress"]),
        ("loopgnn", ["synth", "evaluate", "call"]),
    ],
)
def test_help_lists_parameters_and_starts_no_node(script: str, expected: list[str], tmp_path: Path) -> None:
    result = _run(script, ["--help"], tmp_path)
    assert result.returncode == 0, result.stderr
    for text in expected:
        assert text in result.stdout, text
    assert not (tmp_path / "ros_log").exists()  # rclpy never started
    version = _run(script, ["--version"], tmp_path)
    assert version.returncode == 0 and "(loopgnn_ros) 0." in version.stdout, version.stdout + version.stderr


@pytest.mark.ros
@pytest.mark.parametrize(
    ("script", "args", "error"),
    [
        (
            "pose_graph",
            ["--ros-args", "-p", "no_such:=3"],
            "[ERROR] pose_graph: cannot start the pose graph: unknown parameter no_such of node pose_graph "
            "(see `pose_graph --help` for the parameters)",
        ),
        (
            "detector",
            ["--ros-args", "-p", "max_keypoint:=512", "-p", "typo.x:=1"],
            "[ERROR] detector: cannot start the detector: unknown parameters max_keypoint, typo.x of node "
            "detector (see `detector --help` for the parameters)",
        ),
        (
            "detector",
            ["--ros-args", "-p", "max_keypoints:=abc"],
            "parameter max_keypoints must be an integer",
        ),
        ("detector", ["--bogus"], "detector: unknown argument --bogus"),
    ],
)
def test_unknown_and_bad_parameters_are_one_line_errors(
    ros_domain: int, script: str, args: list[str], error: str, tmp_path: Path
) -> None:
    result = _run(script, args, tmp_path)
    assert result.returncode == 2
    lines = _lines(result)
    assert len(lines) == 1 and error in lines[0], lines


@pytest.mark.ros
def test_unknown_parameter_in_a_params_file_is_rejected(ros_domain: int, tmp_path: Path) -> None:
    params = tmp_path / "mine.yaml"
    params.write_text(
        "pose_graph:\n  ros__parameters:\n    loop_sigma_rott: 0.1\ndetector:\n  ros__parameters:\n    x: 1\n"
    )
    result = _run("pose_graph", ["--ros-args", "--params-file", str(params)], tmp_path)
    assert result.returncode == 2
    assert _lines(result) == [
        "[ERROR] pose_graph: cannot start the pose graph: unknown parameter loop_sigma_rott of node "
        "pose_graph (see `pose_graph --help` for the parameters)"
    ]
    debug = _run("pose_graph", ["--debug", "--ros-args", "--params-file", str(params)], tmp_path)
    assert debug.returncode == 2 and "Traceback" in debug.stderr


@pytest.mark.ros
def test_cli_errors_are_one_line_naming_the_file(ros_domain: int, tmp_path: Path) -> None:
    truncated = tmp_path / "truncated.bag"
    truncated.write_bytes(b"#ROSBAG V2.0\n" + bytes(4096))
    images = tmp_path / "images"
    images.mkdir()
    import cv2
    import numpy as np

    for i in range(3):
        cv2.imwrite(str(images / f"{i:04d}.png"), np.zeros((32, 32, 3), np.uint8))
    for script, args, needle in [
        ("replay", [str(truncated), "--no-progress", "--wait-subscribers", "0"], str(truncated)),
        ("loopgnn", ["evaluate", str(truncated), "--methods", "vlad"], str(truncated)),
        ("loopgnn", ["evaluate", str(images), "--methods", "vlad"], "--loop-gt"),
    ]:
        result = _run(script, args, tmp_path)
        assert result.returncode == 2, (script, args, result.stderr)
        errors = [line for line in _lines(result) if line.startswith(("ERROR", "loopgnn evaluate:"))]
        assert len(errors) == 1 and needle in errors[0], _lines(result)
        assert "Traceback" not in result.stderr


@pytest.mark.ros
def test_node_logs_come_through_a_pipe_line_by_line(ros_domain: int, tmp_path: Path) -> None:
    code = f"import sys; sys.argv[0] = 'pose_graph'; {SCRIPTS['pose_graph']}"
    process = subprocess.Popen(
        [sys.executable, "-c", code],
        env=_env(tmp_path),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        started = time.monotonic()
        assert process.stdout is not None
        line = process.stdout.readline()  # arrives while the node runs, not when it exits
        assert "pose graph ready" in line or "rebuilt" in line, line
        assert process.poll() is None and time.monotonic() - started < 60
    finally:
        process.send_signal(2)
        process.communicate(timeout=30)
    assert process.returncode == 0


def test_no_third_party_info_on_the_console(tmp_path: Path) -> None:
    result = _run("loopgnn", ["call", "--help"], tmp_path)
    code = "import logging, numexpr; from loopgnn_ros.console import setup_console"
    noisy = subprocess.run(
        [
            sys.executable,
            "-c",
            f"{code}; setup_console(); logging.getLogger('numexpr.utils').info('NumExpr noise')",
        ],
        env=_env(tmp_path),
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert result.returncode == 0 and noisy.returncode == 0, noisy.stderr
    assert "NumExpr" not in noisy.stdout + noisy.stderr
