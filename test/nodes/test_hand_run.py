"""The README's hand-run recipe, command for command, on a generated td2 bag.

``detector`` and ``pose_graph`` start with the dataset parameter file only (``config/td2.yaml``), ``replay``
plays the bag, ``loopgnn call save_trajectory`` writes the corrected trajectory and ``loopgnn ate`` scores it.
The test runs in a folder whose ``config`` is the repository's, so the README's relative paths hold.
"""

from __future__ import annotations

import shlex
import subprocess
from pathlib import Path

import numpy as np
import pytest

from loopgnn_ros.commands.demo import LiveSession, evaluate_run, synth_bag
from loopgnn_ros.demo.processes import console_script

pytestmark = [pytest.mark.ros, pytest.mark.slow]

REPO = Path(__file__).resolve().parents[2]
#: the README's hand-run commands (section "Running the nodes by hand"), in order; BAG is the bag
DETECTOR = "detector --ros-args --params-file config/td2.yaml"
POSE_GRAPH = "pose_graph --ros-args --params-file config/td2.yaml"
REPLAY = "replay BAG"
SAVE = "loopgnn call save_trajectory"
ATE = "loopgnn ate pose_graph_trajectory.tum --ground-truth BAG --plot ate.png"


def test_readme_shows_the_commands_this_test_runs() -> None:
    readme = (REPO / "README.md").read_text(encoding="utf-8")
    for command in (DETECTOR, POSE_GRAPH, SAVE):
        assert command in readme, command
    for command in (REPLAY, ATE):
        assert command.replace("BAG", "td2_test.bag") in readme, command


def _run(command: str, bag: Path, env: dict[str, str], timeout: float) -> subprocess.CompletedProcess[str]:
    name, *args = shlex.split(command.replace("BAG", str(bag)))
    return subprocess.run(
        [*console_script(name), *args], env=env, capture_output=True, text=True, timeout=timeout, check=False
    )


def test_hand_run_recipe_gives_closures_and_a_corrected_trajectory(
    ros_domain: int, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    bag = synth_bag(tmp_path / "bags", seed=7, laps=2.2, frame_rate_hz=2.0, lap_length_m=60.0)
    (tmp_path / "config").symlink_to(REPO / "config")
    monkeypatch.chdir(tmp_path)
    with LiveSession(tmp_path / "logs", domain_id=ros_domain) as session:
        session.start_collector()
        for command in (DETECTOR, POSE_GRAPH):
            name, *args = shlex.split(command)
            session.start_node(name, name, args)
        session.wait_for_nodes(True, session.processes)
        replay = _run(REPLAY, bag, session.env, timeout=300.0)
        assert replay.returncode == 0, replay.stderr
        assert "WARNING" not in replay.stderr, replay.stderr  # every topic the detector needs has its reader
        session.wait_idle(timeout=300.0)
        assert session.wait_for_path(60.0)
        saved = _run(SAVE, bag, session.env, timeout=60.0)
        scored = _run(ATE, bag, session.env, timeout=120.0)
        live = session.snapshot()
        logs = "\n".join(p.tail(20) for p in session.processes)

    assert live.closures, f"no loop closure\n{logs}"
    ev = evaluate_run(live, bag)
    assert ev.ate_optimized_m < ev.ate_odometry_m, (ev.ate_optimized_m, ev.ate_odometry_m)
    assert saved.returncode == 0, saved.stdout + saved.stderr
    assert "wrote" in saved.stdout and "0 loop closures queued" in saved.stdout, saved.stdout
    trajectory = np.loadtxt(tmp_path / "pose_graph_trajectory.tum", ndmin=2)
    assert len(trajectory) == len(live.keyframes) >= 30
    assert scored.returncode == 0, scored.stdout + scored.stderr
    ate_m = float(scored.stdout.split("ATE ")[1].split(" m")[0])
    assert ate_m < ev.ate_odometry_m, (ate_m, ev.ate_odometry_m)
    assert (tmp_path / "ate.png").is_file()
