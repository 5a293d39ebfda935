"""Synthetic TD2/NCLT-style sequences: world, trajectory, drifting odometry and rendered frames.

``make_sequence("td2", seed=0, n_frames=1000)`` gives a :class:`SynthSequence` whose :meth:`frames`
renders lazily at the dataset's raw resolution with its intrinsics and ``body_t_camera``. Everything is
deterministic in ``(dataset, seed, split, n_frames, trajectory)``; the world layout only depends on
``(dataset, split, seed, trajectory)``.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Iterator
from dataclasses import dataclass, field, replace
from functools import cached_property

import cv2
import numpy as np
import numpy.typing as npt

from loopgnn_ros.core.types import CameraIntrinsics
from loopgnn_ros.data.datasets import DatasetConfig, load_dataset_config
from loopgnn_ros.data.synth.odometry import DriftModel, body_twists, simulate_odometry
from loopgnn_ros.data.synth.render import RenderConfig, Renderer
from loopgnn_ros.data.synth.replicas import ALIASING_LEVELS, Replica, add_replicas
from loopgnn_ros.data.synth.trajectory import (
    TRAJECTORIES,
    DrivePlan,
    MotionProfile,
    plan_drive,
    sample_poses,
    smooth_noise,
)
from loopgnn_ros.data.synth.world import World, build_world

__all__ = [
    "DEFAULT_ALIASING",
    "PRESETS",
    "SPLITS",
    "SynthFrame",
    "SynthPreset",
    "SynthSequence",
    "benchmark_render",
    "default_aliasing",
    "make_sequence",
]

LOG = logging.getLogger(__name__)

F64 = npt.NDArray[np.float64]
U8 = npt.NDArray[np.uint8]

SPLITS = ("train", "val", "test")
_START_NS = 1_700_000_000 * 10**9


@dataclass(frozen=True)
class SynthPreset:
    """Per-dataset generator settings.

    Attributes:
        trajectory: default trajectory (one of ``figure8``, ``reverse_loop``, ``route``).
        motion: platform motion.
        drift: odometry error model.
        exposure: amplitude of the log gain/gamma change over time.
        colour_cast: amplitude of the per-channel log gain change.
        exposure_period_s: time scale of illumination changes (about a lap).
        noise_sigma: image noise standard deviation (grey levels).
        n_occluders: dynamic occluders in the world.
        density: object density factor.
        hood: draw a vehicle hood in rows ``>= valid_rows``.
    """

    trajectory: str
    motion: MotionProfile
    drift: DriftModel = field(default_factory=DriftModel)
    exposure: float = 0.25
    colour_cast: float = 0.06
    exposure_period_s: float = 40.0
    noise_sigma: float = 2.5
    n_occluders: int = 6
    density: float = 1.0
    hood: bool = True


PRESETS: dict[str, SynthPreset] = {
    "td2": SynthPreset(
        trajectory="figure8",
        motion=MotionProfile(
            mean_speed=4.0,
            min_speed=1.5,
            max_speed=6.0,
            lap_length_m=160.0,
            lateral_offset_m=1.0,
            yaw_wobble_deg=2.0,
            roll_pitch_deg=2.5,
            heave_m=0.05,
        ),
    ),
    "nclt": SynthPreset(
        trajectory="route",
        motion=MotionProfile(
            mean_speed=2.3,
            min_speed=0.8,
            max_speed=3.0,
            lateral_acc=1.0,
            lap_length_m=150.0,
            lateral_offset_m=0.6,
            yaw_wobble_deg=1.0,
            roll_pitch_deg=0.6,
            heave_m=0.01,
            turn_radius_m=4.0,
        ),
        drift=DriftModel(yaw_bias_deg_s=(0.05, 0.12)),
        exposure=0.3,
        exposure_period_s=60.0,
        noise_sigma=2.0,
        n_occluders=8,
        hood=False,
    ),
}


@dataclass(frozen=True)
class SynthFrame:
    """One rendered frame with its exact and drifting poses."""

    stamp_ns: int
    image: U8  # raw size of the dataset config, uint8 RGB (td2: hood drawn in rows >= valid_rows)
    gt_pose: F64  # 4x4 T_world_body (exact)
    odom_pose: F64  # 4x4 T_odom_body (drifting like VIO)
    odom_twist: F64  # [6] body-frame linear + angular velocity


@dataclass(frozen=True)
class _Motion:
    stamps_ns: npt.NDArray[np.int64]
    gt_poses: F64
    odom_poses: F64
    odom_twists: F64


def _seed_sequence(
    dataset: str, split: str, seed: int, trajectory: str, *extra: int
) -> np.random.SeedSequence:
    key = [sum((i + 1) * ord(c) for i, c in enumerate(s)) for s in (dataset, split, trajectory)]
    return np.random.SeedSequence([int(seed) & 0xFFFFFFFF, *key, *extra])


@dataclass(frozen=True)
class SynthSequence:
    """A lazily rendered synthetic sequence.

    Attributes:
        name: ``synth_<dataset>_<split>_<seed>``.
        dataset: the dataset config (raw size, intrinsics, extrinsics, frame rate).
        seed: generator seed.
        split: ``train``, ``val`` or ``test`` (different layouts).
        n_frames: number of frames.
        trajectory: ``figure8``, ``reverse_loop`` or ``route``.
        preset: generator settings.
        aliasing: replica aliasing level (``none``, ``moderate``, ``heavy``; see
            :mod:`loopgnn_ros.data.synth.replicas`).
    """

    name: str
    dataset: DatasetConfig
    seed: int
    split: str
    n_frames: int
    trajectory: str = "figure8"
    preset: SynthPreset = field(default_factory=lambda: PRESETS["td2"], repr=False)
    aliasing: str = "none"

    # ------------------------------------------------------------ world and motion
    @cached_property
    def _plan(self) -> DrivePlan:
        """Return the drive plan (network and route) alone: the motion needs no world."""
        ss = _seed_sequence(self.dataset.name, self.split, self.seed, self.trajectory, 1)
        rng = np.random.default_rng(ss)
        dt = 1.0 / self.dataset.frame_rate_hz
        min_length = self.n_frames * dt * self.preset.motion.max_speed * 1.05 + 20.0
        return plan_drive(self.trajectory, rng, self.preset.motion, min_length)

    @cached_property
    def _plan_and_world(self) -> tuple[tuple[F64, ...], F64, World, list[Replica]]:
        plan = self._plan
        world_rng = np.random.default_rng(
            _seed_sequence(self.dataset.name, self.split, self.seed, self.trajectory, 2)
        )
        world = build_world(
            plan.network, world_rng, density=self.preset.density, n_occluders=self.preset.n_occluders
        )
        replica_seed = _seed_sequence(self.dataset.name, self.split, self.seed, self.trajectory, 5)
        world, replicas = add_replicas(world, plan.network, self.aliasing, replica_seed)
        return plan.network, plan.drive, world, replicas

    @property
    def world(self) -> World:
        """Return the world (objects, faces, ground, occluders)."""
        return self._plan_and_world[2]

    @property
    def replicas(self) -> list[Replica]:
        """Return the copies that aliasing added to the world (empty at level ``none``)."""
        return self._plan_and_world[3]

    @property
    def network(self) -> tuple[F64, ...]:
        """Return the drivable centrelines (``[N x 2]`` each)."""
        return self._plan_and_world[0]

    @cached_property
    def _motion(self) -> _Motion:
        network, drive = self._plan.network, self._plan.drive
        rng = np.random.default_rng(
            _seed_sequence(self.dataset.name, self.split, self.seed, self.trajectory, 3)
        )
        rate = self.dataset.frame_rate_hz
        gt = sample_poses(DrivePlan(network, drive), self.preset.motion, rng, self.n_frames, rate)
        odom = simulate_odometry(gt, rate, rng, self.preset.drift)
        stamps = _START_NS + np.round(np.arange(self.n_frames) * 1e9 / rate).astype(np.int64)
        return _Motion(stamps, gt, odom, body_twists(odom, rate))

    @property
    def stamps_ns(self) -> npt.NDArray[np.int64]:
        """Return the ``[N]`` frame stamps in nanoseconds."""
        return self._motion.stamps_ns

    @property
    def gt_poses(self) -> F64:
        """Return the ``[N x 4 x 4]`` exact ``T_world_body`` poses."""
        return self._motion.gt_poses

    @property
    def odom_poses(self) -> F64:
        """Return the ``[N x 4 x 4]`` drifting ``T_odom_body`` poses."""
        return self._motion.odom_poses

    @property
    def odom_twists(self) -> F64:
        """Return the ``[N x 6]`` body-frame twists of the odometry."""
        return self._motion.odom_twists

    def camera_pose(self, index: int) -> F64:
        """Return ``T_world_camera`` of frame ``index``."""
        return np.asarray(self.gt_poses[index] @ self.dataset.body_t_camera, np.float64)

    # ------------------------------------------------------------ rendering
    @cached_property
    def _camera(self) -> _Camera:
        return _Camera(
            self.world,
            self.dataset.intrinsics,
            self.preset,
            valid_rows=self.dataset.valid_rows,
            rng=np.random.default_rng(
                _seed_sequence(self.dataset.name, self.split, self.seed, self.trajectory, 4)
            ),
        )

    def render(self, index: int) -> U8:
        """Return the raw image of frame ``index``."""
        if not 0 <= index < self.n_frames:
            raise IndexError(f"frame {index} out of range 0..{self.n_frames - 1}")
        return self.render_pose(self.camera_pose(index), index)

    def render_pose(self, T_world_camera: npt.ArrayLike, index: int = 0) -> U8:
        """Return the raw image a camera at ``T_world_camera`` takes at frame ``index``'s time and noise."""
        time_s = index / self.dataset.frame_rate_hz
        return self._camera.capture(np.asarray(T_world_camera, np.float64), time_s, index)

    def frame(self, index: int) -> SynthFrame:
        """Return frame ``index`` (rendered now)."""
        m = self._motion
        return SynthFrame(
            int(m.stamps_ns[index]),
            self.render(index),
            m.gt_poses[index].copy(),
            m.odom_poses[index].copy(),
            m.odom_twists[index].copy(),
        )

    def frames(self) -> Iterator[SynthFrame]:
        """Yield every frame in time order, rendering each when it is requested."""
        for i in range(self.n_frames):
            yield self.frame(i)

    def __len__(self) -> int:
        return self.n_frames


class _Camera:
    """Renderer plus the camera's look: exposure and colour cast over time, noise and the hood."""

    def __init__(
        self,
        world: World,
        intrinsics: CameraIntrinsics,
        preset: SynthPreset,
        *,
        valid_rows: int,
        rng: np.random.Generator,
        render_config: RenderConfig | None = None,
    ) -> None:
        self.renderer = Renderer(world, intrinsics, render_config)
        self.preset = preset
        h, w = intrinsics.height, intrinsics.width
        self._curves = [int(v) for v in rng.integers(2**31, size=5)]
        self._noise_rng = np.random.default_rng(rng.integers(2**31))
        self._noise: list[tuple[U8, U8]] | None = None
        self._shape = (h, w)
        self._hood = _hood(w, h, valid_rows) if preset.hood and valid_rows < h else None

    def _noise_banks(self) -> list[tuple[U8, U8]]:
        if self._noise is None:
            h, w = self._shape
            banks = []
            for _ in range(2):
                n = (
                    self._noise_rng.standard_normal((h + 32, w + 32, 3), dtype=np.float32)
                    * self.preset.noise_sigma
                )
                banks.append((np.clip(n, 0, 255).astype(np.uint8), np.clip(-n, 0, 255).astype(np.uint8)))
            self._noise = banks
        return self._noise

    def look(self, time_s: float) -> tuple[float, float, F64]:
        """Return ``(gain, gamma, per-channel cast)`` at ``time_s``."""
        p = self.preset
        period = p.exposure_period_s
        gain = float(np.exp(p.exposure * _curve(self._curves[0], time_s, period)))
        gamma = float(np.exp(0.6 * p.exposure * _curve(self._curves[1], time_s, period)))
        cast = np.exp(p.colour_cast * np.array([_curve(self._curves[i], time_s, period) for i in (2, 3, 4)]))
        return gain, gamma, cast

    def capture(self, T_world_camera: F64, time_s: float, index: int) -> U8:
        image = self.renderer.render(T_world_camera, time_s)
        if self._hood is not None:
            row0, rgb, mask = self._hood
            np.copyto(image[row0:], rgb, where=mask[..., None])
        gain, gamma, cast = self.look(time_s)
        x = np.arange(256, dtype=np.float64) / 255.0
        lut = np.clip(255.0 * gain * cast[None, :] * (x[:, None] ** gamma), 0, 255).astype(np.uint8)
        image = np.asarray(cv2.LUT(image, lut.reshape(256, 1, 3)), np.uint8)
        if self.preset.noise_sigma > 0:
            banks = self._noise_banks()
            pos, neg = banks[index % len(banks)]
            h, w = self._shape
            dy, dx = (index * 7) % 32, (index * 13) % 32
            noisy = cv2.subtract(cv2.add(image, pos[dy : dy + h, dx : dx + w]), neg[dy : dy + h, dx : dx + w])
            image = np.asarray(noisy, np.uint8)
        return image


def _curve(seed: int, time_s: float, period: float) -> float:
    """Evaluate the fixed smooth random curve of ``seed`` at ``time_s``."""
    return float(smooth_noise(np.random.default_rng(seed), [time_s], period)[0])


def _hood(width: int, height: int, valid_rows: int) -> tuple[int, U8, npt.NDArray[np.bool_]]:
    """Return a static dark vehicle hood ``(first row, RGB, mask)`` confined to rows ``>= valid_rows``."""
    ys, xs = np.mgrid[0:height, 0:width].astype(np.float32)
    u = (xs - width / 2) / (width / 2)
    edge = valid_rows + 0.35 * (height - valid_rows) * u**2
    mask = (ys >= edge) & (ys >= valid_rows)
    shade = 35 + 25 * np.exp(-(((ys - edge - 12) / 8) ** 2)) + 8 * (1 - np.abs(u))
    rgb = np.stack([shade * 0.9, shade, shade * 0.95], axis=-1).clip(0, 255).astype(np.uint8)
    return valid_rows, rgb[valid_rows:], mask[valid_rows:]


def make_sequence(
    dataset: str | DatasetConfig,
    *,
    seed: int,
    n_frames: int,
    split: str = "test",
    trajectory: str | None = None,
    aliasing: str = "none",
) -> SynthSequence:
    """Return a synthetic sequence of ``n_frames`` frames for ``dataset`` (``td2``, ``nclt`` or a config).

    Args:
        dataset: dataset name or config (raw size, intrinsics, ``body_t_camera``, frame rate).
        seed: generator seed; ``(split, seed)`` selects the world layout.
        n_frames: number of frames (> 0).
        split: ``train``, ``val`` or ``test``.
        trajectory: ``figure8``, ``reverse_loop`` or ``route``; default from the preset (td2: figure8,
            nclt: route).
        aliasing: replica aliasing level (``none``, ``moderate``, ``heavy``); levels other than ``none``
            add the level to the name. ``loopgnn synth`` and ``loopgnn train`` default to
            :func:`default_aliasing` of the dataset and split.

    Raises:
        ValueError: on an unknown split, trajectory or aliasing level or a non-positive frame count.
    """
    config = (load_dataset_config(dataset) if isinstance(dataset, str) else dataset).synthetic()
    if split not in SPLITS:
        raise ValueError(f"split must be one of {SPLITS}, not {split!r}")
    if n_frames <= 0:
        raise ValueError(f"n_frames must be positive, got {n_frames}")
    preset = PRESETS.get(config.name, PRESETS["td2"])
    if config.name not in PRESETS or config.valid_rows >= config.height:
        preset = replace(preset, hood=config.valid_rows < config.height)
    traj = trajectory or preset.trajectory
    if traj not in TRAJECTORIES:
        raise ValueError(f"trajectory must be one of {TRAJECTORIES}, not {traj!r}")
    level = aliasing
    if level not in ALIASING_LEVELS:
        raise ValueError(f"aliasing must be one of {tuple(ALIASING_LEVELS)}, not {level!r}")
    name = f"synth_{config.name}_{split}_{seed:04d}" + ("" if level == "none" else f"_{level}")
    return SynthSequence(
        name=name,
        dataset=config,
        seed=int(seed),
        split=split,
        n_frames=int(n_frames),
        trajectory=traj,
        preset=preset,
        aliasing=level,
    )


#: replica aliasing of each dataset's worlds when the command line asks for none: td2 validation and test
#: worlds are heavy, where XFeat + RANSAC fails as on real data (chosen on the val world, seed 0: its MR
#: falls from 13.56 % at ``none`` to 5.01 %; README, "Replica aliasing")
DEFAULT_ALIASING: dict[tuple[str, str], str] = {("td2", "val"): "heavy", ("td2", "test"): "heavy"}


def default_aliasing(dataset: str, split: str) -> str:
    """Return the aliasing level a ``dataset`` / ``split`` world gets by default (``none`` unless listed)."""
    return DEFAULT_ALIASING.get((dataset, split), "none")


def benchmark_render(
    width: int = 512, height: int = 512, *, dataset: str = "td2", n_frames: int = 40, seed: int = 0
) -> dict[str, float]:
    """Measure rendering speed on a test sequence at ``width x height`` (textures warmed up first).

    Frames per second are given per wall-clock second and per CPU second of this process (the latter is
    what an unloaded machine would give when the process has the cores to itself).

    Returns:
        ``fps_render`` / ``fps_render_cpu`` (scene only), ``fps_frame`` / ``fps_frame_cpu`` (with hood,
        exposure and noise) and ``cold_s`` (first pass: texture and ground generation).
    """
    seq = make_sequence(dataset, seed=seed, n_frames=n_frames)
    config = seq.dataset
    intr = config.intrinsics.scaled(width, height)
    rows = round(config.valid_rows * height / config.height)
    camera = _Camera(seq.world, intr, seq.preset, valid_rows=rows, rng=np.random.default_rng(seed))
    poses = [seq.camera_pose(i) for i in range(n_frames)]
    times = [i / config.frame_rate_hz for i in range(n_frames)]
    t0 = time.perf_counter()
    for pose, t in zip(poses, times, strict=True):
        camera.renderer.render(pose, t)
    out = {"cold_s": time.perf_counter() - t0}
    for name, fn in (
        ("render", lambda i: camera.renderer.render(poses[i], times[i])),
        ("frame", lambda i: camera.capture(poses[i], times[i], i)),
    ):
        wall, cpu = time.perf_counter(), time.process_time()
        for i in range(n_frames):
            fn(i)
        out[f"fps_{name}"] = n_frames / (time.perf_counter() - wall)
        out[f"fps_{name}_cpu"] = n_frames / max(time.process_time() - cpu, 1e-9)
    return out
