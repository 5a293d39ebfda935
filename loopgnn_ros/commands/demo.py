"""``loopgnn demo``: run ``detector`` and ``pose_graph`` on a synthetic TD2 bag over DDS and score them.

Generates (or reuses) a synthetic td2 bag with a few laps, its camera at TD2's rate (10 Hz), starts both
nodes as separate processes in an isolated random ROS domain, replays the bag into them with ``replay``,
collects keyframes, loop closures, diagnostics and the optimised path (a detector that falls behind drops
the oldest queued keyframes, and the summary counts them), and writes ``demo_output/``: ``summary.json``,
the ground-truth, odometry and optimised trajectories as TUM files, ``loop_closures.csv`` and a plot.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from loopgnn_ros.demo.evaluation import Evaluation, ate_m, evaluate_run, ground_truth_poses, nearest_poses
from loopgnn_ros.demo.inputs import (
    camera_rate_hz,
    default_cache,
    demo_sequence,
    params_file,
    pose_graph_available,
    synth_bag,
)
from loopgnn_ros.demo.outputs import plot_run, write_outputs, write_tum
from loopgnn_ros.demo.processes import NodeProcess, console_script, random_domain_id, ros_args
from loopgnn_ros.demo.session import LiveRun, LiveSession

__all__ = [
    "DEMO_LAPS",
    "DEMO_PARAMS_FILES",
    "DEMO_SEED",
    "Evaluation",
    "LiveRun",
    "LiveSession",
    "NodeProcess",
    "add_arguments",
    "ate_m",
    "camera_rate_hz",
    "console_script",
    "default_cache",
    "demo_sequence",
    "evaluate_run",
    "ground_truth_poses",
    "nearest_poses",
    "node_arguments",
    "params_file",
    "plot_run",
    "pose_graph_available",
    "random_domain_id",
    "ros_args",
    "run",
    "synth_bag",
    "write_outputs",
    "write_tum",
]

DEMO_SEED = 7
#: the forward laps: the td2 drive runs the figure-8 twice, then turns round and runs it the other way
#: (100-180 degrees off every earlier view, so by the ground truth's 30 degree rule no loop exists there)
DEMO_LAPS = 2
#: the shipped parameter files (``config/<name>.yaml``) each demo node starts with; later files win
DEMO_PARAMS_FILES = {"detector": ("td2", "demo"), "pose_graph": ("td2",)}


def node_arguments(node: str, params: dict[str, bool | int | float | str] | None = None) -> list[str]:
    """Return the ``--ros-args`` a demo node starts with: its shipped parameter files, then ``params``."""
    files = [params_file(name) for name in DEMO_PARAMS_FILES[node]]
    return ros_args(params or {}, {"__node": node}, files)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the demo's options."""
    parser.add_argument("--output", type=Path, default=Path("demo_output"), help="output folder")
    parser.add_argument("--cache", type=Path, default=None, help="bag cache (default ~/.cache/loopgnn_ros)")
    parser.add_argument(
        "--laps",
        type=float,
        default=DEMO_LAPS,
        help="laps of the synthetic course (from the third on, reversed)",
    )
    parser.add_argument("--lap-length", type=float, default=None, help="lap length in m (default: td2's)")
    parser.add_argument(
        "--frame-rate",
        type=float,
        default=None,
        help="camera rate of the synthetic bag (Hz; default td2's, 10 Hz)",
    )
    parser.add_argument("--seed", type=int, default=DEMO_SEED, help="seed of the synthetic world")
    parser.add_argument("--rate", type=float, default=1.0, help="replay speed factor")
    parser.add_argument(
        "--keyframe-distance",
        type=float,
        default=None,
        help="the detector's keyframe_distance_m (default: the parameter files', td2 0.5 m)",
    )
    parser.add_argument(
        "--scorer",
        default=None,
        help="loopgnn | pair-netvlad | xfeat-ransac | vlad (default: the parameter files')",
    )
    parser.add_argument(
        "--timeout",
        type=float,
        default=280.0,
        help="give up after this many seconds of the live run (the bag is written before, once)",
    )
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bars")


def run(args: argparse.Namespace) -> int:
    """Run the demo and print its summary."""
    started = time.monotonic()
    out: Path = args.output
    out.mkdir(parents=True, exist_ok=True)
    cache = args.cache or default_cache()
    if args.no_progress:
        from loopgnn_ros.commands.sources import disable_progress_bars

        disable_progress_bars()
    frame_rate = args.frame_rate or camera_rate_hz()
    bag = synth_bag(
        cache, seed=args.seed, laps=args.laps, frame_rate_hz=frame_rate, lap_length_m=args.lap_length
    )
    started = time.monotonic()  # the timeout counts the live run, not the bag written once into the cache
    with_graph = pose_graph_available()
    if not with_graph:
        print("pose_graph is not built yet: the demo runs the detector alone (optimised = odometry)")
    workdir = out / "logs"
    with LiveSession(workdir) as session:
        print(f"ROS_DOMAIN_ID={session.domain_id}; logs in {workdir}")
        session.start_collector()
        params: dict[str, bool | int | float | str] = {} if args.scorer is None else {"scorer": args.scorer}
        if args.keyframe_distance is not None:
            params["keyframe_distance_m"] = args.keyframe_distance
        detector_args = node_arguments("detector", params)
        print("detector " + " ".join(detector_args))
        watch = [session.start_node("detector", "detector", detector_args)]
        if with_graph:
            watch.append(session.start_node("pose_graph", "pose_graph", node_arguments("pose_graph")))
        session.wait_for_nodes(with_graph, watch)
        remaining = args.timeout - (time.monotonic() - started)
        session.replay(bag, rate=args.rate, timeout=max(remaining, 10.0), progress=not args.no_progress)
        try:
            session.wait_idle(timeout=max(args.timeout - (time.monotonic() - started), 10.0))
        except TimeoutError as exc:
            print(f"warning: {exc}; scoring what arrived so far (the machine is too slow for --rate)")
        if with_graph:
            session.wait_for_path()
        live = session.snapshot()
    evaluation = evaluate_run(live, bag)
    summary = write_outputs(out, live, evaluation, frame_rate_hz=frame_rate)
    print(
        f"demo: {summary['keyframes']} keyframes, {summary['loop_closures']} loop closures "
        f"({summary['true_positives']} true, {summary['false_positives']} false); ATE odometry "
        f"{summary['ate_odometry_m']:.3f} m -> optimised {summary['ate_optimized_m']:.3f} m; latency p50 "
        f"{summary['latency_ms_p50']:.0f} ms, p95 {summary['latency_ms_p95']:.0f} ms; "
        f"camera {frame_rate:g} Hz, "
        f"{summary['dropped_keyframes']} of {summary['offered_keyframes']} keyframes dropped (queue full), "
        f"{summary['unpaired_frames']} frames unpaired; "
        f"{time.monotonic() - started:.0f} s. Output in {out}/"
    )
    return 0
