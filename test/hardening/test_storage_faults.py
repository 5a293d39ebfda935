"""Storage faults: a map on a read-only or full file system, a disk filling up mid-run, two users of one map.

A full disk is made two ways: a small tmpfs mounted for the test where the machine allows it (root with
CAP_SYS_ADMIN), and everywhere SQLite's own ``max_page_count``, which fails writes with the very SQLITE_FULL
("database or disk is full") that ENOSPC turns into. A read-only file system is a tmpfs remounted read-only
where mounting works, and an injected ``OSError(EROFS)`` otherwise.
"""

from __future__ import annotations

import errno
import hashlib
import logging
import sqlite3
import subprocess
from collections.abc import Iterator
from contextlib import closing
from pathlib import Path

import numpy as np
import pytest

from loopgnn_ros.core.posegraph import PoseGraph, PoseGraphStoreError
from loopgnn_ros.core.store import MapMetadata, MapStore, MapStoreError
from loopgnn_ros.core.types import Features, Keyframe, LoopClosure

META = MapMetadata("xfeat", "sha", 64)


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _features(rng: np.random.Generator, n: int = 200) -> Features:
    return Features(
        rng.random((n, 2), dtype=np.float32) * 60,
        rng.standard_normal((n, 64)).astype(np.float32),
        np.ones(n, np.float32),
        (64, 64),
    )


def _add(store: MapStore, kid: int, rng: np.random.Generator) -> None:
    store.add(
        Keyframe(kid, 1000 + kid), _features(rng), rng.random(512, dtype=np.float32), np.ones(8, np.float32)
    )


def _mount(path: Path, options: str) -> bool:
    path.mkdir(parents=True, exist_ok=True)
    result = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(path)], capture_output=True, check=False
    )
    return result.returncode == 0


@pytest.fixture
def small_fs(tmp_path: Path) -> Iterator[Path]:
    """Yield a 1 MB tmpfs mounted for the test (skip where the machine does not allow mounting)."""
    where = tmp_path / "small"
    if not _mount(where, "size=1m"):
        pytest.skip("cannot mount a tmpfs here (needs root with CAP_SYS_ADMIN)")
    try:
        yield where
    finally:
        subprocess.run(["umount", "-l", str(where)], check=False)


# ----------------------------------------------------------------------------- start-up
def test_a_second_user_of_a_map_file_is_refused_until_the_first_closes(tmp_path: Path) -> None:
    path = tmp_path / "map.db"
    first = MapStore(path, META)
    _add(first, 0, np.random.default_rng(0))
    first.flush()
    before = _sha(path)
    with pytest.raises(MapStoreError, match=r"map\.db is in use by another process \(pid \d+ holds"):
        MapStore(path, META)
    assert _sha(path) == before  # refused before anything touched the file
    first.close()
    with MapStore(path, META) as again:  # the lock went with the first store
        assert len(again) == 1

    graph_path = tmp_path / "graph.db"
    with PoseGraph.open(graph_path) as graph:
        graph.add_keyframe(Keyframe(0, 0))
        with pytest.raises(PoseGraphStoreError, match="in use by another process"):
            PoseGraph.open(graph_path)
    with PoseGraph.open(graph_path) as graph:
        assert len(graph) == 1


def test_too_little_free_space_is_refused_at_start_up(tmp_path: Path) -> None:
    huge = 10**18  # more than any disk holds: the real free space of tmp_path is too little
    with pytest.raises(MapStoreError, match=r"MB free on the file system of .*map\.db"):
        MapStore(tmp_path / "map.db", META, min_free_bytes=huge)
    with pytest.raises(PoseGraphStoreError, match="MB free"):
        PoseGraph.open(tmp_path / "graph.db", min_free_bytes=huge)
    assert not (tmp_path / "map.db").exists() and not (tmp_path / "graph.db").exists()


def test_a_read_only_file_system_is_a_clear_start_up_error(tmp_path: Path) -> None:
    where = tmp_path / "ro"
    if not _mount(where, "size=1m"):
        pytest.skip("cannot mount a tmpfs here (needs root with CAP_SYS_ADMIN)")
    try:
        existing = where / "old.db"
        with MapStore(existing, META) as store:
            _add(store, 0, np.random.default_rng(1))
        (where / "old.db.lock").unlink()
        subprocess.run(["mount", "-o", "remount,ro", str(where)], check=True)
        for path in (where / "new.db", where / "sub" / "new.db", existing):
            with pytest.raises(MapStoreError, match=r"[Rr]ead-only file system"):
                MapStore(path, META)
        with pytest.raises(PoseGraphStoreError, match=r"[Rr]ead-only file system"):
            PoseGraph.open(where / "graph.db")
    finally:
        subprocess.run(["umount", "-l", str(where)], check=False)


def test_an_injected_read_only_error_is_a_clear_start_up_error(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import loopgnn_ros.core.sqlite as sqlite_layer

    def refuse(path: Path) -> None:
        raise OSError(errno.EROFS, "Read-only file system", str(path))

    monkeypatch.setattr(sqlite_layer, "_open_lock", refuse)
    with pytest.raises(
        MapStoreError, match=r"Read-only file system\): the file system of .*map\.db is read-only"
    ):
        MapStore(tmp_path / "map.db", META)


# ----------------------------------------------------------------------------- during a run
def _fill_until_full(store: MapStore, rng: np.random.Generator, limit: int = 400) -> int:
    """Add keyframes until one lands in memory; return how many reached the file."""
    for kid in range(limit):
        _add(store, kid, rng)
        if store.in_memory_keyframes:
            return kid
    raise AssertionError("the disk never filled up")


def _check_full_disk_run(store: MapStore, path: Path, caplog: pytest.LogCaptureFixture) -> None:
    rng = np.random.default_rng(3)
    with caplog.at_level(logging.ERROR, logger="loopgnn_ros.core.store"):
        on_disk = _fill_until_full(store, rng)
        for kid in range(on_disk + 1, on_disk + 6):  # detection goes on: later keyframes stay in memory
            _add(store, kid, rng)
        closure = LoopClosure(on_disk + 5, 0, 1000 + on_disk + 5, 1000, metric_scale=True, inliers=50)
        store.add_closure(closure)
    assert on_disk >= 1
    assert [r.levelname for r in caplog.records].count("ERROR") == 1  # logged once
    assert "full" in caplog.records[0].getMessage()
    assert store.write_failures == 1 and store.in_memory_keyframes == 6
    # the map answers for every keyframe, the ones held in memory included
    total = on_disk + 6
    assert len(store) == total and store.next_id() == total
    assert [kf.id for kf in store.keyframes()] == list(range(total))
    assert [v[0] for v in store.vlad_descriptors()] == list(range(total))
    assert [e[0] for e in store.embeddings()] == list(range(total))
    assert store.features(total - 1).keypoints.shape == (200, 2)
    assert [(c.query_id, c.match_id) for c in store.closures()] == [(total - 1, 0)]
    store.close()
    with closing(sqlite3.connect(path)) as conn:
        assert conn.execute("PRAGMA quick_check").fetchone()[0] == "ok"
    with MapStore(path, META) as again:  # what was acknowledged on disk is intact; the rest was in RAM
        assert [kf.id for kf in again.keyframes()] == list(range(on_disk))


def test_a_disk_filling_up_mid_run_keeps_the_map_in_memory(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    path = tmp_path / "map.db"
    store = MapStore(path, META)
    pages = store._conn.execute("PRAGMA page_count").fetchone()[0]
    store._conn.execute(f"PRAGMA max_page_count = {int(pages) + 60}")  # SQLite's own SQLITE_FULL
    _check_full_disk_run(store, path, caplog)


def test_a_real_full_file_system_mid_run(small_fs: Path, caplog: pytest.LogCaptureFixture) -> None:
    _check_full_disk_run(MapStore(small_fs / "map.db", META), small_fs / "map.db", caplog)


def test_the_pose_graph_keeps_going_when_its_disk_fills_up(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    path = tmp_path / "graph.db"
    graph = PoseGraph.open(path)
    for kid in range(3):
        graph.add_keyframe(Keyframe(kid, kid, np.eye(4)))
    store = graph._store
    assert store is not None
    pages = store._conn.execute("PRAGMA page_count").fetchone()[0]
    store._conn.execute(f"PRAGMA max_page_count = {int(pages)}")
    pose = np.eye(4)
    with caplog.at_level(logging.ERROR, logger="loopgnn_ros.core.posegraph.store"):
        for kid in range(3, 40):
            pose[0, 3] = 0.5 * kid
            graph.add_keyframe(Keyframe(kid, kid, pose.copy()))
    assert len(graph) == 40 and graph.store_write_failures > 0
    assert sum(r.levelname == "ERROR" for r in caplog.records) == 1
    written = 40 - graph.store_write_failures
    graph.close()
    with PoseGraph.open(path) as again:  # a consistent prefix: the keyframes before the fault
        assert again.keyframe_ids == list(range(written))


# ----------------------------------------------------------------------------- the nodes
@pytest.mark.ros
def test_nodes_refuse_a_map_in_use_and_a_full_file_system_at_start_up(
    ros_context: object, tmp_path: Path
) -> None:
    from hardening_io import detector_params, fit_vocabulary, panorama
    from rclpy.parameter import Parameter

    from loopgnn_ros.nodes.detector_node import create_node
    from loopgnn_ros.nodes.pose_graph_node import PoseGraphNode

    vocabulary = fit_vocabulary(tmp_path / "vlad_xfeat.npz", panorama(seed=5))
    map_path = tmp_path / "map.db"
    first = create_node(context=ros_context, parameter_overrides=detector_params(vocabulary, map_path))
    try:
        with pytest.raises(MapStoreError, match=r"map\.db is in use by another process"):
            create_node(context=ros_context, parameter_overrides=detector_params(vocabulary, map_path))
        assert first.diagnostics_values()["map_write_failures"] == "0"
    finally:
        first.shutdown()
        first.destroy_node()
    params = detector_params(vocabulary, tmp_path / "other.db", map_min_free_mb=1e12)
    with pytest.raises(MapStoreError, match="MB free on the file system"):
        create_node(context=ros_context, parameter_overrides=params)
    graph = [
        Parameter("map_path", value=str(tmp_path / "graph.db")),
        Parameter("map_min_free_mb", value=1e12),
    ]
    with pytest.raises(PoseGraphStoreError, match="MB free on the file system"):
        PoseGraphNode(context=ros_context, parameter_overrides=graph)
