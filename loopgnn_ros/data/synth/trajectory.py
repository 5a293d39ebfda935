"""Drivable networks and vehicle trajectories: figure-8 laps, reversed loops and a long route.

A *network* is the set of centrelines a vehicle may drive on (the world keeps its objects clear of it);
a *drive* is one dense polyline over the network (all laps, turnarounds included). Poses are sampled from
the drive at the camera rate with a varying speed, a lateral offset that changes from lap to lap (so
revisits are close but never identical), yaw wobble and the roll/pitch/heave of rough terrain.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.ndimage import gaussian_filter1d

__all__ = [
    "TRAJECTORIES",
    "DrivePlan",
    "MotionProfile",
    "plan_drive",
    "sample_poses",
    "smooth_noise",
]

F64 = npt.NDArray[np.float64]

TRAJECTORIES = ("figure8", "reverse_loop", "route")

_STEP = 0.1  # metres between dense drive samples


@dataclass(frozen=True)
class MotionProfile:
    """How a platform moves.

    Attributes:
        mean_speed: cruise speed in m/s.
        min_speed, max_speed: speed bounds in m/s.
        lateral_acc: maximum lateral acceleration in m/s^2 (slows down in curves).
        lap_length_m: length of one lap of a loop trajectory (the route grid scales with it).
        lateral_offset_m: amplitude of the lap-to-lap lateral offset from the centreline.
        yaw_wobble_deg: amplitude of heading wobble.
        roll_pitch_deg: amplitude of terrain roll and pitch.
        heave_m: amplitude of vertical bumps.
        turn_radius_m: radius of the turnaround before a reversed lap.
    """

    mean_speed: float = 4.0
    min_speed: float = 1.5
    max_speed: float = 6.0
    lateral_acc: float = 2.0
    lap_length_m: float = 160.0
    lateral_offset_m: float = 1.0
    yaw_wobble_deg: float = 2.0
    roll_pitch_deg: float = 2.5
    heave_m: float = 0.05
    turn_radius_m: float = 7.0


@dataclass(frozen=True)
class DrivePlan:
    """A network (list of ``[N x 2]`` centrelines) and the dense drive polyline ``[M x 2]`` over it."""

    network: tuple[F64, ...]
    drive: F64


def smooth_noise(rng: np.random.Generator, x: npt.ArrayLike, wavelength: float, terms: int = 5) -> F64:
    """Return a smooth, roughly unit-RMS random function of ``x`` (a sum of random sinusoids)."""
    xs = np.asarray(x, np.float64)
    lam = wavelength * rng.uniform(0.5, 1.8, terms)
    phase = rng.uniform(0, 2 * np.pi, terms)
    amp = rng.uniform(0.5, 1.0, terms)
    out = np.zeros_like(xs)
    for a, wl, ph in zip(amp, lam, phase, strict=True):
        out += a * np.sin(2 * np.pi * xs / wl + ph)
    return out / np.sqrt(0.5 * float(np.sum(amp**2)))


def _resample(poly: F64, step: float = _STEP, closed: bool = False) -> F64:
    pts = np.vstack([poly, poly[:1]]) if closed else poly
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    n = max(2, int(s[-1] / step) + 1)
    t = np.linspace(0.0, s[-1], n, endpoint=not closed)
    return np.stack([np.interp(t, s, pts[:, 0]), np.interp(t, s, pts[:, 1])], axis=1)


def _length(poly: F64) -> float:
    return float(np.linalg.norm(np.diff(poly, axis=0), axis=1).sum())


def _rotate(poly: F64, angle: float) -> F64:
    c, s = np.cos(angle), np.sin(angle)
    return poly @ np.array([[c, s], [-s, c]])


def _figure8(rng: np.random.Generator, lap: float) -> F64:
    th = np.linspace(0, 2 * np.pi, 4000, endpoint=False)
    x = np.sin(th) * (1 + 0.08 * np.sin(th + rng.uniform(0, 6.3)))
    y = np.sin(th) * np.cos(th) * rng.uniform(0.9, 1.2) + 0.04 * np.sin(3 * th + rng.uniform(0, 6.3))
    poly = _rotate(np.stack([x, y], axis=1), rng.uniform(0, 2 * np.pi))
    poly *= lap / _length(np.vstack([poly, poly[:1]]))
    start = int(rng.integers(0, len(poly)))
    return _resample(np.roll(poly, -start, axis=0), closed=True)


def _loop(rng: np.random.Generator, lap: float) -> F64:
    th = np.linspace(0, 2 * np.pi, 4000, endpoint=False)
    r = 1 + 0.16 * np.sin(2 * th + rng.uniform(0, 6.3)) + 0.08 * np.sin(3 * th + rng.uniform(0, 6.3))
    poly = np.stack([1.4 * r * np.cos(th), r * np.sin(th)], axis=1)
    poly = _rotate(poly, rng.uniform(0, 2 * np.pi))
    poly *= lap / _length(np.vstack([poly, poly[:1]]))
    return _resample(poly, closed=True)


def _heading(poly: F64) -> F64:
    d = np.gradient(poly, axis=0)
    return np.unwrap(np.arctan2(d[:, 1], d[:, 0]))


def _bulb(start: F64, heading: float, radius: float) -> F64:
    """Return a light-bulb turnaround (right 60, left 300, right 60 degrees) ending where it started."""
    pts = [np.asarray(start, np.float64)]
    h = heading
    p = pts[0].copy()
    for angle, sign in ((np.pi / 3, -1.0), (5 * np.pi / 3, 1.0), (np.pi / 3, -1.0)):
        n = max(2, int(angle * radius / _STEP))
        for _ in range(n):
            h += sign * angle / n
            p = p + _STEP * angle * radius / (n * _STEP) * np.array([np.cos(h), np.sin(h)])
            pts.append(p.copy())
    return np.asarray(pts)


def _lap_drive(rng: np.random.Generator, kind: str, profile: MotionProfile, min_length: float) -> DrivePlan:
    track = _figure8(rng, profile.lap_length_m) if kind == "figure8" else _loop(rng, profile.lap_length_m)
    if kind == "reverse_loop":
        curvature = np.abs(np.gradient(gaussian_filter1d(_heading(track), 20)))
        start = int(np.argmin(curvature))
        track = np.roll(track, -start, axis=0)
    heading = _heading(track)
    closed = np.vstack([track, track[:1]])
    fwd_bulb = _bulb(track[0], float(heading[0]), profile.turn_radius_m)
    rev_bulb = _bulb(track[0], float(heading[0]) + np.pi, profile.turn_radius_m)
    laps_per_direction = 1 if kind == "reverse_loop" else 2
    parts: list[F64] = []
    total, lap, forward = 0.0, 0, True
    while total < min_length:
        parts.append(closed if forward else closed[::-1])
        total += profile.lap_length_m
        lap += 1
        if lap % laps_per_direction == 0:
            parts.append(fwd_bulb if forward else rev_bulb)
            forward = not forward
    drive = _resample(np.vstack(parts))
    drive = np.stack([gaussian_filter1d(drive[:, i], 8, mode="nearest") for i in range(2)], axis=1)
    return DrivePlan(network=(closed, fwd_bulb, rev_bulb), drive=drive)


def _route_drive(rng: np.random.Generator, profile: MotionProfile, min_length: float) -> DrivePlan:
    nx, ny = 3, 3
    spacing = profile.lap_length_m / 5.0
    nodes = {
        (i, j): np.array([i * spacing, j * spacing]) + rng.uniform(-0.12, 0.12, 2) * spacing
        for i in range(nx)
        for j in range(ny)
    }
    edges: dict[tuple[tuple[int, int], tuple[int, int]], F64] = {}
    for (i, j), p in nodes.items():
        for q in ((i + 1, j), (i, j + 1)):
            if q in nodes:
                a, b = p, nodes[q]
                t = np.linspace(0, 1, 200)[:, None]
                normal = np.array([a[1] - b[1], b[0] - a[0]]) / np.linalg.norm(b - a)
                bend = rng.uniform(-0.08, 0.08) * spacing
                poly = a + t * (b - a) + (4 * t * (1 - t)) * bend * normal
                edges[((i, j), q)] = _resample(poly)
    rot = rng.uniform(0, 2 * np.pi)
    edges = {k: _rotate(v, rot) for k, v in edges.items()}
    walk = _grid_walk(set(nodes), np.random.default_rng(rng.integers(2**31)), min_length / spacing + 2)
    parts: list[F64] = []
    for n0, n1 in itertools.pairwise(walk):
        parts.append(edges[(n0, n1)] if (n0, n1) in edges else edges[(n1, n0)][::-1])
    drive = _resample(np.vstack(parts))
    drive = np.stack([gaussian_filter1d(drive[:, i], 30, mode="nearest") for i in range(2)], axis=1)
    return DrivePlan(network=tuple(edges.values()), drive=drive)


Node = tuple[int, int]


def _neighbours(nodes: set[Node], node: Node, prev: Node | None) -> list[Node]:
    cand = [(node[0] + 1, node[1]), (node[0] - 1, node[1]), (node[0], node[1] + 1), (node[0], node[1] - 1)]
    return [q for q in cand if q in nodes and q != prev]


def _path_home(nodes: set[Node], node: Node, prev: Node | None, home: Node, avoid: Node) -> list[Node]:
    """Return the shortest walk to ``home`` without U-turns, not arriving from ``avoid`` (breadth-first)."""
    start = (node, prev)
    parent: dict[tuple[Node, Node | None], tuple[Node, Node | None] | None] = {start: None}
    queue = [start]
    while queue:
        state = queue.pop(0)
        if state[0] == home and state != start and state[1] != avoid:
            path = []
            cur: tuple[Node, Node | None] | None = state
            while cur is not None:
                path.append(cur[0])
                cur = parent[cur]
            return path[::-1][1:]
        for q in _neighbours(nodes, state[0], state[1]):
            nxt = (q, state[0])
            if nxt not in parent:
                parent[nxt] = state
                queue.append(nxt)
    return []


def _grid_walk(nodes: set[Node], rng: np.random.Generator, n_edges: float) -> list[Node]:
    """Return a node walk with revisits in both directions.

    Explore (preferring edges visited least), come back to the start and repeat the first edges in the
    same direction, then go round to drive the first two edges the opposite way, then explore on.
    """
    visits: dict[frozenset[Node], int] = {}
    walk: list[Node] = [(0, 0)]

    def explore(steps: int) -> None:
        for _ in range(steps):
            prev = walk[-2] if len(walk) > 1 else None
            options = _neighbours(nodes, walk[-1], prev)
            counts = np.array([visits.get(frozenset((walk[-1], q)), 0) for q in options], np.float64)
            nxt = options[int(np.argmax(np.exp(-1.5 * counts) * rng.uniform(0.5, 1.0, len(options))))]
            visits[frozenset((walk[-1], nxt))] = visits.get(frozenset((walk[-1], nxt)), 0) + 1
            walk.append(nxt)

    def goto(target: Node, avoid: Node) -> bool:
        path = _path_home(nodes, walk[-1], walk[-2], target, avoid)
        walk.extend(path)
        return bool(path)

    explore(4)
    first = walk[:4]
    if goto(first[0], first[1]):
        walk.extend(first[1:])  # same direction: loops
        if goto(first[2], first[1]) or walk[-1] == first[2]:
            walk.extend([first[1], first[0]])  # opposite direction: not loops
    while len(walk) - 1 < n_edges:
        explore(4)
    return walk


def plan_drive(kind: str, rng: np.random.Generator, profile: MotionProfile, min_length: float) -> DrivePlan:
    """Build the network and a drive of at least ``min_length`` metres over it.

    The network only depends on ``rng`` and ``profile``, not on ``min_length``.

    Raises:
        ValueError: if ``kind`` is not one of :data:`TRAJECTORIES`.
    """
    if kind in ("figure8", "reverse_loop"):
        return _lap_drive(rng, kind, profile, min_length)
    if kind == "route":
        return _route_drive(rng, profile, min_length)
    raise ValueError(f"unknown trajectory {kind!r}: expected one of {TRAJECTORIES}")


def _rotations(yaw: F64, pitch: F64, roll: F64) -> F64:
    cy, sy, cp, sp, cr, sr = (
        np.cos(yaw),
        np.sin(yaw),
        np.cos(pitch),
        np.sin(pitch),
        np.cos(roll),
        np.sin(roll),
    )
    rot = np.empty((len(yaw), 3, 3))
    rot[:, 0, 0] = cy * cp
    rot[:, 0, 1] = cy * sp * sr - sy * cr
    rot[:, 0, 2] = cy * sp * cr + sy * sr
    rot[:, 1, 0] = sy * cp
    rot[:, 1, 1] = sy * sp * sr + cy * cr
    rot[:, 1, 2] = sy * sp * cr - cy * sr
    rot[:, 2, 0] = -sp
    rot[:, 2, 1] = cp * sr
    rot[:, 2, 2] = cp * cr
    return rot


def sample_poses(
    plan: DrivePlan, profile: MotionProfile, rng: np.random.Generator, n_frames: int, frame_rate_hz: float
) -> F64:
    """Return ``[n_frames x 4 x 4]`` ground-truth ``T_world_body`` poses along the drive.

    Raises:
        ValueError: if the drive is too short for ``n_frames`` frames.
    """
    xy = plan.drive
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])
    heading = _heading(xy)
    curvature = np.abs(np.gradient(gaussian_filter1d(heading, 15), s))
    speed = profile.mean_speed * (1.0 + 0.3 * smooth_noise(rng, s, 60.0))
    speed = np.minimum(speed, np.sqrt(profile.lateral_acc / (curvature + 1e-6)))
    speed = gaussian_filter1d(np.clip(speed, profile.min_speed, profile.max_speed), 50, mode="nearest")
    t = np.concatenate([[0.0], np.cumsum(np.diff(s) / (0.5 * (speed[1:] + speed[:-1])))])
    t_frames = np.arange(n_frames) / frame_rate_hz
    if t_frames[-1] > t[-1]:
        raise ValueError(f"drive of {s[-1]:.0f} m is too short for {n_frames} frames; plan a longer one")
    offset = profile.lateral_offset_m * smooth_noise(rng, s, 35.0)
    normal = np.stack([-np.sin(heading), np.cos(heading)], axis=1)
    path = xy + offset[:, None] * normal
    path_heading = _heading(path)
    s_f = np.interp(t_frames, t, s)
    x = np.interp(s_f, s, path[:, 0])
    y = np.interp(s_f, s, path[:, 1])
    yaw = np.interp(s_f, s, path_heading) + np.radians(profile.yaw_wobble_deg) * smooth_noise(rng, s_f, 9.0)
    rp = np.radians(profile.roll_pitch_deg)
    pitch = rp * (0.6 * smooth_noise(rng, s_f, 2.5) + 0.4 * smooth_noise(rng, s_f, 15.0))
    roll = rp * (0.6 * smooth_noise(rng, s_f, 3.0) + 0.4 * smooth_noise(rng, s_f, 12.0))
    z = profile.heave_m * smooth_noise(rng, s_f, 2.0)
    poses = np.tile(np.eye(4), (n_frames, 1, 1))
    poses[:, :3, :3] = _rotations(yaw, pitch, roll)
    poses[:, 0, 3], poses[:, 1, 3], poses[:, 2, 3] = x, y, z
    return poses
