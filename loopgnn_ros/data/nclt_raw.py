"""Raw NCLT sessions as downloaded: Ladybug3 TIFFs, ground-truth and wheel-odometry CSVs, cam_params.

Layout of a session folder (the NCLT download unpacked into one root; the date is its only date or
``date=``)::

    images/<date>/lb3/Cam{0..5}/<utime>.tiff      1616 x 1232, the sensor mounted sideways
    ground_truth/groundtruth_<date>.csv            utime, x, y, z, roll, pitch, yaw (us, m, rad)
    sensor_data/<date>/odometry_mu_100hz.csv       wheel odometry, the same columns
    cam_params/ (or the root)                      K_cam<N>.csv, x_lb3_c<N>.csv, U2D_Cam<N>_1616X1232.txt

Each image is undistorted with the U2D map when there is one (a text file: a header naming the columns and
rows, then one ``row col v u`` line per undistorted pixel: sample the raw image at ``(u, v)``; the format of
NCLT's ``undistort.py``), then turned 90 degrees clockwise to stand upright (as nclt2ros and the LoopGNN
reference do), then prepared like a bag frame. NCLT poses are ``x_world_body`` in a north-east-down world
and a forward-right-down body, rotation ``Rz(yaw) Ry(pitch) Rx(roll)``; they are turned to
forward-left-up (``diag(1, -1, -1)`` on both sides), the body of nclt2ros' ``/odom``, so raw sessions,
nclt2ros bags and `loopgnn convert` bags share one extrinsic (``config/datasets/nclt.yaml``).

Intrinsics: ``K_cam<N>.csv`` (the undistorted, unturned image) turned with the image when present; camera 5
otherwise takes the dataset config's (the reference implementation's, already turned). Without a U2D map the
images stay distorted and the pinhole intrinsics are only approximate (a warning says so).
"""

from __future__ import annotations

import logging
import re
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import numpy.typing as npt
from scipy.spatial.transform import Rotation

from loopgnn_ros.core.image import prepare_image, prepared_intrinsics
from loopgnn_ros.core.keyframes import KeyframeSelector
from loopgnn_ros.core.types import CameraIntrinsics, Keyframe
from loopgnn_ros.data.datasets import DatasetConfig, load_dataset_config
from loopgnn_ros.data.folders import read_rgb
from loopgnn_ros.data.sequence import KeyframeRecord, KeyframeSequence

__all__ = [
    "DEFAULT_CAMERA",
    "DEFAULT_DATASET",
    "FLU_T_FRD",
    "TURNED_T_OPTICAL",
    "NcltError",
    "NcltFrame",
    "NcltSession",
    "UndistortMap",
    "is_nclt_session",
    "ned_to_flu",
    "read_pose_csv",
    "read_undistort_map",
    "session_dates",
    "ssc_to_matrix",
    "turn_clockwise",
    "turned_intrinsics",
]

_LOG = logging.getLogger(__name__)

DEFAULT_CAMERA = 5
DEFAULT_DATASET = "nclt"
#: NCLT's body -> Ladybug3 pose (x, y, z m; roll, pitch, yaw deg), as in NCLT's project_vel_to_cam.py
X_BODY_LB3 = (0.035, 0.002, -1.23, -179.93, -0.23, 0.50)
#: forward-left-up body from forward-right-down (and north-west-up world from north-east-down)
FLU_T_FRD = np.diag([1.0, -1.0, -1.0, 1.0])
#: the unturned camera's optical frame <- the upright image's: turning clockwise maps (x, y) to (-y, x)
TURNED_T_OPTICAL = np.array(
    [[0.0, 1.0, 0.0, 0.0], [-1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]]
)
_DATE = re.compile(r"\d{4}-\d{2}-\d{2}")


class NcltError(ValueError):
    """A folder is not a usable raw NCLT session (missing files, bad CSV rows, wrong sizes)."""


def ssc_to_matrix(x: npt.ArrayLike, *, degrees: bool) -> npt.NDArray[np.float64]:
    """Return the 4x4 pose of NCLT's ``[x, y, z, roll, pitch, yaw]`` (``R = Rz Ry Rx``)."""
    v = np.asarray(x, dtype=np.float64).reshape(6)
    pose = np.eye(4)
    pose[:3, :3] = Rotation.from_euler("xyz", v[3:], degrees=degrees).as_matrix()
    pose[:3, 3] = v[:3]
    return pose


def ned_to_flu(pose: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """Return an NCLT pose (NED world, FRD body) with both frames turned to up-pointing z."""
    return np.asarray(FLU_T_FRD @ pose @ FLU_T_FRD, dtype=np.float64)


def read_pose_csv(path: Path) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.float64]]:
    """Read an NCLT pose CSV; return utimes (us) and the ``[N x 4 x 4]`` FLU poses, in time order.

    Rows with a non-finite value (the ground truth starts with some) are skipped.

    Raises:
        NcltError: if the file is missing, has fewer than 7 columns or no usable row.
    """
    if not Path(path).is_file():
        raise NcltError(f"{path} does not exist")
    try:
        table = np.loadtxt(path, delimiter=",", ndmin=2)
    except ValueError as exc:
        raise NcltError(f"{path}: not a CSV of utime,x,y,z,roll,pitch,yaw rows ({exc})") from exc
    if table.shape[1] < 7:
        raise NcltError(f"{path}: expected 7 columns utime,x,y,z,roll,pitch,yaw, got {table.shape[1]}")
    good = np.all(np.isfinite(table[:, :7]), axis=1)
    if not good.any():
        raise NcltError(f"{path}: no row with finite values")
    if not good.all():
        _LOG.info("%s: skipped %d rows with non-finite values", path, int((~good).sum()))
    table = table[good]
    table = table[np.argsort(table[:, 0], kind="stable")]
    poses = np.stack([ned_to_flu(ssc_to_matrix(row[1:7], degrees=False)) for row in table])
    return table[:, 0].astype(np.int64), poses


@dataclass(frozen=True)
class UndistortMap:
    """Where each undistorted pixel samples the raw image (``cv2.remap`` maps, ``rows x cols``)."""

    map_x: npt.NDArray[np.float32]
    map_y: npt.NDArray[np.float32]

    @property
    def size(self) -> tuple[int, int]:
        """Return ``(width, height)`` of the images the map is for."""
        return int(self.map_x.shape[1]), int(self.map_x.shape[0])

    def apply(self, image: npt.NDArray[np.uint8]) -> npt.NDArray[np.uint8]:
        """Return the undistorted image (raises NcltError if its size is not the map's)."""
        if (image.shape[1], image.shape[0]) != self.size:
            raise NcltError(
                f"undistortion map is for {self.size[0]}x{self.size[1]} images, got "
                f"{image.shape[1]}x{image.shape[0]}"
            )
        return np.asarray(cv2.remap(image, self.map_x, self.map_y, cv2.INTER_LINEAR), dtype=np.uint8)


def read_undistort_map(path: Path) -> UndistortMap:
    """Read an NCLT ``U2D_Cam<N>_<W>X<H>.txt`` map (format in the module docstring).

    Raises:
        NcltError: if the header has no size or a row is out of range.
    """
    with Path(path).open(encoding="utf-8") as stream:
        header = stream.readline()
        sizes = [int(n) for n in re.findall(r"\d+", header)]
        if len(sizes) < 2:
            raise NcltError(f"{path}: the first line must give the columns and rows, got {header.strip()!r}")
        cols, rows = sizes[0], sizes[1]
        table = np.loadtxt(stream, ndmin=2)
    if table.shape[1] != 4:
        raise NcltError(f"{path}: expected 'row col v u' lines, got {table.shape[1]} columns")
    r, c = table[:, 0].astype(np.int64), table[:, 1].astype(np.int64)
    if r.min() < 0 or c.min() < 0 or r.max() >= rows or c.max() >= cols:
        raise NcltError(f"{path}: a pixel lies outside the {cols}x{rows} image of the header")
    map_x = np.zeros((rows, cols), dtype=np.float32)
    map_y = np.zeros((rows, cols), dtype=np.float32)
    map_x[r, c] = table[:, 3]
    map_y[r, c] = table[:, 2]
    return UndistortMap(map_x, map_y)


def turn_clockwise(image: npt.NDArray[np.uint8]) -> npt.NDArray[np.uint8]:
    """Return the image turned 90 degrees clockwise (the Ladybug3 frames stand upright then)."""
    return np.ascontiguousarray(cv2.rotate(image, cv2.ROTATE_90_CLOCKWISE))


def turned_intrinsics(k: npt.ArrayLike, width: int, height: int) -> CameraIntrinsics:
    """Return the intrinsics of a ``width x height`` image's camera after turning it clockwise."""
    m = np.asarray(k, dtype=np.float64).reshape(3, 3)
    return CameraIntrinsics(m[1, 1], m[0, 0], height - 1.0 - m[1, 2], m[0, 2], height, width)


def session_dates(root: Path) -> list[str]:
    """Return the dates a session folder holds images of (``images/<date>/lb3``)."""
    images = Path(root) / "images"
    if not images.is_dir():
        return []
    return sorted(p.name for p in images.iterdir() if _DATE.fullmatch(p.name) and (p / "lb3").is_dir())


def is_nclt_session(path: Path) -> bool:
    """Return True if ``path`` is a raw NCLT session folder."""
    return Path(path).is_dir() and bool(session_dates(Path(path)))


@dataclass(frozen=True)
class NcltFrame:
    """One camera image of a session and the poses nearest to it (None beyond the pairing tolerance)."""

    stamp_ns: int
    path: Path
    odometry: npt.NDArray[np.float64] | None
    ground_truth: npt.NDArray[np.float64] | None


def _nearest(
    utimes: npt.NDArray[np.int64], poses: npt.NDArray[np.float64], at: int, tolerance_us: float
) -> npt.NDArray[np.float64] | None:
    i = int(np.searchsorted(utimes, at))
    best = [j for j in (i - 1, i) if 0 <= j < len(utimes)]
    if not best:
        return None
    j = min(best, key=lambda k: abs(int(utimes[k]) - at))
    return poses[j] if abs(int(utimes[j]) - at) <= tolerance_us else None


class NcltSession:
    """One raw NCLT session: its camera frames, poses, calibration and keyframes.

    Args:
        path: the session folder (module docstring).
        camera: Ladybug3 camera 0-5 (default 5).
        date: which date of the folder (default: its only one).
        dataset: dataset config (topics for `loopgnn convert`, spacing, intrinsics, extrinsic of camera 5).
        keyframe_distance_m: keyframe spacing (default: the dataset's).
        undistort: undistort with the U2D map when the folder has one.

    Raises:
        NcltError: if files are missing.
    """

    def __init__(
        self,
        path: Path,
        *,
        camera: int | None = None,
        date: str | None = None,
        dataset: str | None = None,
        keyframe_distance_m: float | None = None,
        undistort: bool = True,
    ) -> None:
        self.root = Path(path)
        self.camera = DEFAULT_CAMERA if camera is None else int(camera)
        if not 0 <= self.camera <= 5:
            raise NcltError(f"camera must be 0-5 (Ladybug3), got {self.camera}")
        self.date = self._date(date)
        self.config: DatasetConfig = load_dataset_config(dataset or DEFAULT_DATASET)
        self.keyframe_distance_m = (
            self.config.keyframe_distance_m if keyframe_distance_m is None else float(keyframe_distance_m)
        )
        self.image_dir = self.root / "images" / self.date / "lb3" / f"Cam{self.camera}"
        self.image_paths = sorted(self.image_dir.glob("*.tiff"), key=lambda p: int(p.stem))
        if not self.image_paths:
            raise NcltError(f"{self.image_dir}: no <utime>.tiff images of camera {self.camera}")
        self.odometry = self._poses(self.root / "sensor_data" / self.date / "odometry_mu_100hz.csv")
        self.ground_truth = self._poses(self.root / "ground_truth" / f"groundtruth_{self.date}.csv")
        if self.odometry is None and self.ground_truth is None:
            raise NcltError(
                f"{self.root}: neither sensor_data/{self.date}/odometry_mu_100hz.csv nor "
                f"ground_truth/groundtruth_{self.date}.csv"
            )
        self.undistort_map = self._undistort_map() if undistort else None
        self.full_width, self.full_height = self._raw_size()
        self.raw_intrinsics = self._intrinsics()
        self.body_t_camera = self._extrinsic()

    @property
    def name(self) -> str:
        """Return the sequence name: the date."""
        return self.date

    def _date(self, date: str | None) -> str:
        dates = session_dates(self.root)
        if date is not None:
            if date not in dates:
                raise NcltError(f"{self.root}: no images/{date}/lb3 (dates: {', '.join(dates) or 'none'})")
            return date
        if len(dates) != 1:
            raise NcltError(
                f"{self.root} holds images of {len(dates)} dates ({', '.join(dates) or 'none'}): "
                "pick one with --date"
            )
        return dates[0]

    @staticmethod
    def _poses(path: Path) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.float64]] | None:
        return read_pose_csv(path) if path.is_file() else None

    def _params_file(self, name: str) -> Path | None:
        for folder in (self.root / "cam_params", self.root):
            found = sorted(folder.glob(name))
            if found:
                return found[0]
        return None

    def _undistort_map(self) -> UndistortMap | None:
        path = self._params_file(f"U2D_Cam{self.camera}_*.txt")
        if path is None:
            _LOG.warning(
                "%s: no cam_params/U2D_Cam%d_*.txt: images stay distorted, the intrinsics are approximate",
                self.root,
                self.camera,
            )
            return None
        _LOG.info("undistorting camera %d with %s", self.camera, path)
        return read_undistort_map(path)

    def _raw_size(self) -> tuple[int, int]:
        """Return the unturned image size (width, height) of this session's files."""
        image = read_rgb(self.image_paths[0])
        return int(image.shape[1]), int(image.shape[0])

    def _intrinsics(self) -> CameraIntrinsics:
        """Return the turned full-size image's intrinsics (K_cam<N>.csv, else the config's for cam 5)."""
        k_path = self._params_file(f"K_cam{self.camera}.csv")
        if k_path is not None:
            return turned_intrinsics(np.loadtxt(k_path, delimiter=","), self.full_width, self.full_height)
        if self.camera != DEFAULT_CAMERA:
            raise NcltError(f"{self.root}: camera {self.camera} needs cam_params/K_cam{self.camera}.csv")
        return self.config.intrinsics.scaled(self.full_height, self.full_width)

    def _extrinsic(self) -> npt.NDArray[np.float64]:
        """Return the upright image's optical frame in the FLU body (x_lb3_c<N>.csv, else the config's)."""
        x_path = self._params_file(f"x_lb3_c{self.camera}.csv")
        if x_path is None:
            if self.camera != DEFAULT_CAMERA:
                raise NcltError(
                    f"{self.root}: camera {self.camera} needs cam_params/x_lb3_c{self.camera}.csv"
                )
            return self.config.body_t_camera.copy()
        lb3_t_camera = ssc_to_matrix(np.loadtxt(x_path, delimiter=","), degrees=True)
        pose = FLU_T_FRD @ ssc_to_matrix(X_BODY_LB3, degrees=True) @ lb3_t_camera @ TURNED_T_OPTICAL
        return np.asarray(pose, dtype=np.float64)

    def upright(self, path: Path) -> npt.NDArray[np.uint8]:
        """Return one frame as RGB: undistorted (with a map), turned upright, at full size."""
        image = read_rgb(path)
        if self.undistort_map is not None:
            image = self.undistort_map.apply(image)
        return turn_clockwise(image)

    def frames(self) -> Iterator[NcltFrame]:
        """Yield every camera frame with its nearest odometry and ground truth, in time order."""
        tolerance_us = self.config.pairing_tolerance_ns / 1000.0
        for path in self.image_paths:
            utime = int(path.stem)
            odom = None if self.odometry is None else _nearest(*self.odometry, utime, tolerance_us)
            gt = None if self.ground_truth is None else _nearest(*self.ground_truth, utime, tolerance_us)
            yield NcltFrame(utime * 1000, path, odom, gt)

    def _spacing_pose(self, frame: NcltFrame) -> npt.NDArray[np.float64] | None:
        if self.config.keyframe_poses == "ground_truth" and self.ground_truth is not None:
            return frame.ground_truth
        return frame.odometry if self.odometry is not None else frame.ground_truth

    def _complete(self, frame: NcltFrame) -> bool:
        """Return True if the frame has a pose of every stream the session has (as bag pairing demands)."""
        return (self.odometry is None or frame.odometry is not None) and (
            self.ground_truth is None or frame.ground_truth is not None
        )

    def keyframe_frames(self) -> list[NcltFrame]:
        """Return the frames chosen as keyframes (every ``keyframe_distance_m`` of the configured path).

        A frame without a pose of each stream within the pairing tolerance (e.g. before the ground truth
        starts) is skipped and counted.
        """
        selector = KeyframeSelector(self.keyframe_distance_m)
        chosen: list[NcltFrame] = []
        unpaired = 0
        for frame in self.frames():
            pose = self._spacing_pose(frame)
            if pose is None or not self._complete(frame):
                unpaired += 1
                continue
            if selector.offer(frame.stamp_ns, pose):
                chosen.append(frame)
        _LOG.info(
            "NCLT %s camera %d: %d images, %d keyframes every %.2f m of %s, %d skipped without a pose",
            self.date,
            self.camera,
            len(self.image_paths),
            len(chosen),
            self.keyframe_distance_m,
            self.config.keyframe_poses,
            unpaired,
        )
        return chosen

    def _prepare(self, path: Path) -> npt.NDArray[np.uint8]:
        return prepare_image(self.upright(path), self.config.prepare_width, self.config.prepare_height)

    def records(self) -> Iterator[KeyframeRecord]:
        """Yield the keyframes with their prepared images."""
        for i, frame in enumerate(self.keyframe_frames()):
            yield KeyframeRecord(self._keyframe(i, frame), self._prepare(frame.path), frame.ground_truth)

    def _keyframe(self, i: int, frame: NcltFrame) -> Keyframe:
        pose = frame.odometry if frame.odometry is not None else frame.ground_truth
        assert pose is not None
        return Keyframe(id=i, stamp_ns=frame.stamp_ns, pose=pose)

    def template(self) -> KeyframeSequence:
        """Return an empty sequence carrying the session's name, camera and dataset."""
        return self._sequence([], None, None)

    def sequence(self) -> KeyframeSequence:
        """Return the keyframe sequence; images are read and prepared when asked for."""
        frames = self.keyframe_frames()
        has_gt = bool(frames) and all(f.ground_truth is not None for f in frames)
        return self._sequence(
            [self._keyframe(i, f) for i, f in enumerate(frames)],
            np.stack([np.asarray(f.ground_truth) for f in frames]) if has_gt else None,
            _SessionImages(self, tuple(f.path for f in frames)),
        )

    def _sequence(
        self, keyframes: list[Keyframe], gt: npt.NDArray[np.float64] | None, images: _SessionImages | None
    ) -> KeyframeSequence:
        return KeyframeSequence(
            name=self.name,
            intrinsics=prepared_intrinsics(
                self.raw_intrinsics, self.config.prepare_width, self.config.prepare_height
            ),
            body_t_camera=self.body_t_camera.copy(),
            keyframes=keyframes,
            gt_poses=gt,
            loop_gt=None,
            image_source=images,
            dataset=self.config.name,
            source=str(self.root),
        )


@dataclass(frozen=True)
class _SessionImages:
    """Lazy image source of a session's keyframes."""

    session: NcltSession
    paths: tuple[Path, ...]

    def __call__(self, index: int) -> npt.NDArray[np.uint8]:
        return self.session._prepare(self.paths[index])
