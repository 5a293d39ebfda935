"""End to end over DDS: replay a synthetic bag into `detector` and `pose_graph` (separate processes).

Asserts the issue's "done when": loop closures received with correct ids and none false, optimised ATE
below odometry ATE; and that a detector restarted on the same map finds loops to keyframes of its
earlier run.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from loopgnn_ros.commands.demo import LiveSession, evaluate_run, node_arguments, synth_bag

pytestmark = [pytest.mark.ros, pytest.mark.slow]

LAPS = 2.2
LAP_M = 60.0  # a short figure-8 (the demo drives td2's 160 m one)


@pytest.fixture(scope="module")
def bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return synth_bag(
        tmp_path_factory.mktemp("bags"), seed=7, laps=LAPS, frame_rate_hz=2.0, lap_length_m=LAP_M
    )


def _detector(session: LiveSession, name: str, map_path: Path | None = None) -> None:
    params: dict[str, bool | int | float | str] = {"scorer": "xfeat-ransac"}  # the demo's files, plus:
    if map_path is not None:
        params["map_path"] = str(map_path)
    session.start_node(name, "detector", node_arguments("detector", params))


def test_replay_into_detector_and_pose_graph(ros_domain: int, tmp_path: Path, bag: Path) -> None:
    with LiveSession(tmp_path / "logs", domain_id=ros_domain) as session:
        session.start_collector()
        _detector(session, "detector")
        session.start_node("pose_graph", "pose_graph", node_arguments("pose_graph"))
        session.wait_for_nodes(True, session.processes)
        session.replay(bag, rate=1.0, progress=False)
        session.wait_idle(timeout=300.0)
        assert session.wait_for_path(60.0), "the optimised path does not cover every keyframe"
        live = session.snapshot()
        logs = "\n".join(p.tail(20) for p in session.processes)

    ids = sorted(live.keyframes)
    assert ids == list(range(len(ids))) and len(ids) >= 30, logs
    assert live.closures, f"no loop closure received\n{logs}"
    for c in live.closures:
        assert c.match_id < c.query_id, c
        assert live.keyframes[c.query_id][0] == c.query_stamp_ns
        assert live.keyframes[c.match_id][0] == c.match_stamp_ns
    ev = evaluate_run(live, bag)
    false = [(c.query_id, c.match_id) for c, ok in zip(live.closures, ev.true_closure, strict=True) if not ok]
    assert not false, f"false loop closures {false}"
    assert ev.ate_optimized_m < ev.ate_odometry_m, (ev.ate_optimized_m, ev.ate_odometry_m)
    assert int(live.diagnostics["dropped_keyframes"]) == 0


def test_detector_restart_continues_the_map(ros_domain: int, tmp_path: Path, bag: Path) -> None:
    map_path = tmp_path / "map.db"
    split_s = 1.0 * LAP_M / 4.0  # about one lap at the td2 preset's 4 m/s
    with LiveSession(tmp_path / "logs", domain_id=ros_domain) as session:
        session.start_collector()
        _detector(session, "detector_1", map_path)
        session.wait_for_nodes(False, session.processes)
        session.replay(bag, rate=1.0, duration=split_s, progress=False)
        session.wait_idle(timeout=300.0)
        first = session.snapshot()
        assert session.processes[0].stop() == 0, session.processes[0].tail()
        _detector(session, "detector_2", map_path)
        session.wait_for(
            lambda: session.processes[1].running() and session.publisher_count("/detector/keyframes") >= 1,
            60.0,
            "the restarted detector",
            session.processes[1:],
        )
        session.replay(bag, rate=1.0, start=split_s, progress=False)
        session.wait_idle(expected_min=len(first.keyframes) + 5, timeout=300.0)
        live = session.snapshot()
        logs = session.processes[1].tail(30)

    n_first = len(first.keyframes)
    assert n_first >= 10
    later = sorted(i for i in live.keyframes if i >= n_first)
    assert later and later[0] == n_first, "ids after the restart must continue after the map's last id"
    old = [c for c in live.closures if c.query_id >= n_first and c.match_id < n_first]
    assert old, f"no loop to a keyframe of the first run\n{logs}"
    ev = evaluate_run(live, bag)
    assert all(ev.true_closure), "a false loop closure after the restart"
