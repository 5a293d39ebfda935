"""Tiny fabricated inputs in the layouts real TD2 and NCLT users have (README "Datasets" lists the sources).

* `write_nclt_session`: a raw NCLT session (Ladybug3 TIFFs stored sideways, ground-truth and odometry CSVs,
  cam_params with K, x_lb3_c5 and a U2D map);
* `write_nclt2ros_bag`: a ROS 1 bag as bierschi/nclt2ros writes it (zero image header stamps included);
* `write_td2_bag`: a ROS 1 bag with the TD2 topics the td2 config reads;
* `write_released_nclt_keyframes`: a keyframe folder as the LoopGNN release has them.

The drive is two laps of a circle; each frame shows the part of one fixed random texture its heading faces,
so a revisit looks like the first visit.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import numpy.typing as npt

from loopgnn_ros.data.nclt_raw import X_BODY_LB3, ned_to_flu, ssc_to_matrix

DATE = "2012-01-22"
#: unturned Ladybug3-style frame size of the fabricated sessions (the real one is 1616 x 1232)
RAW_W, RAW_H = 64, 48
T0_US = 1_326_000_000_000_000
PERIOD_US = 200_000  # 5 Hz
RADIUS_M = 3.0
LAPS = 2.0
FRAMES_PER_LAP = 30
#: NCLT's x_lb3_c5 (cam_params/x_lb3_c5.csv): x, y, z (m), roll, pitch, yaw (deg)
X_LB3_C5 = (0.041862, -0.001905, -0.000212, 160.868615, 89.9114152, 160.619894)
#: K of the fabricated (unturned, undistorted) camera
K_RAW = np.array([[20.0, 0.0, 32.0], [0.0, 20.0, 24.0], [0.0, 0.0, 1.0]])

#: the documented layout of nclt2ros ROS 1 bags (nclt2ros/converter/base_convert.py, transformer/*.py)
NCLT2ROS_TOPICS = {
    "/images/raw5": "sensor_msgs/msg/Image",
    "/odom": "nav_msgs/msg/Odometry",
    "/ground_truth": "nav_msgs/msg/Odometry",
    "/tf": "tf2_msgs/msg/TFMessage",
    "/tf_static": "tf2_msgs/msg/TFMessage",
}
#: the documented layout of a TD2 bag as config/datasets/td2.yaml reads it
TD2_TOPICS = {
    "/multisense/left/image_rect_color": "sensor_msgs/msg/Image",
    "/multisense/left/camera_info": "sensor_msgs/msg/CameraInfo",
    "/odometry/filtered_odom": "nav_msgs/msg/Odometry",
    "/gps_odom": "nav_msgs/msg/Odometry",
}
TD2_CAMERA_FRAME = "multisense/left_camera_optical_frame"


@dataclass(frozen=True)
class Drive:
    """The fabricated drive: per-frame utimes and NED ``x, y, z, roll, pitch, yaw`` rows."""

    utimes: npt.NDArray[np.int64]
    gt: npt.NDArray[np.float64]
    odom: npt.NDArray[np.float64]


def drive(frames: int = int(LAPS * FRAMES_PER_LAP), rows_per_frame: int = 4) -> Drive:
    """Return pose rows every ``1/rows_per_frame`` frame of two laps (odometry drifts 3 % in scale)."""
    n = frames * rows_per_frame
    utimes = T0_US + np.arange(n, dtype=np.int64) * (PERIOD_US // rows_per_frame)
    angle = 2 * np.pi * np.arange(n) / (FRAMES_PER_LAP * rows_per_frame)
    gt = np.zeros((n, 6))
    gt[:, 0], gt[:, 1] = RADIUS_M * np.cos(angle), RADIUS_M * np.sin(angle)
    gt[:, 5] = np.arctan2(np.sin(angle + np.pi / 2), np.cos(angle + np.pi / 2))
    odom = gt.copy()
    odom[:, :2] *= 1.03
    return Drive(utimes, gt, odom)


def texture(seed: int = 5) -> npt.NDArray[np.uint8]:
    """Return a corner-rich RGB strip whose columns stand for headings."""
    rng = np.random.default_rng(seed)
    strip = cv2.resize(
        (rng.random((12, 120, 3)) * 255).astype(np.uint8),
        (RAW_H * 10, RAW_W),
        interpolation=cv2.INTER_NEAREST,
    )
    return np.asarray(strip, dtype=np.uint8)


def upright_view(frame: int) -> npt.NDArray[np.uint8]:
    """Return the upright (portrait, ``RAW_W`` high) RGB view of a frame."""
    strip = texture()
    start = (frame % FRAMES_PER_LAP) * (strip.shape[1] // FRAMES_PER_LAP)
    cols = (np.arange(RAW_H) + start) % strip.shape[1]
    return np.ascontiguousarray(strip[:, cols])


def sideways(upright: npt.NDArray[np.uint8]) -> npt.NDArray[np.uint8]:
    """Return the frame as the Ladybug3 stores it (turned back 90 degrees counter-clockwise)."""
    return np.ascontiguousarray(cv2.rotate(upright, cv2.ROTATE_90_COUNTERCLOCKWISE))


def flip_map_lines(width: int, height: int) -> list[str]:
    """Return a U2D map that mirrors the image left-right (a known answer for undistortion)."""
    lines = [f"NUM_COLS {width}, NUM_ROWS {height}"]
    lines += [f"{r} {c} {float(r)} {float(width - 1 - c)}" for r in range(height) for c in range(width)]
    return lines


def write_nclt_session(
    root: Path,
    *,
    frames: int = int(LAPS * FRAMES_PER_LAP),
    dates: tuple[str, ...] = (DATE,),
    cam_params: bool = True,
) -> Drive:
    """Write a raw NCLT session (every date the same drive); return the drive."""
    from loopgnn_ros.data.folders import write_rgb

    d = drive(frames)
    for date in dates:
        cam = root / "images" / date / "lb3" / "Cam5"
        cam.mkdir(parents=True)
        for i in range(frames):
            write_rgb(cam / f"{int(d.utimes[4 * i])}.tiff", sideways(upright_view(i))[:, ::-1])
        (root / "ground_truth").mkdir(exist_ok=True)
        rows = [f"{u},{','.join(f'{v:.9f}' for v in p)}" for u, p in zip(d.utimes, d.gt, strict=True)]
        (root / "ground_truth" / f"groundtruth_{date}.csv").write_text(
            f"{int(d.utimes[0]) - 10},nan,nan,nan,nan,nan,nan\n" + "\n".join(rows) + "\n"
        )
        sensor = root / "sensor_data" / date
        sensor.mkdir(parents=True)
        rows = [f"{u},{','.join(f'{v:.9f}' for v in p)}" for u, p in zip(d.utimes, d.odom, strict=True)]
        (sensor / "odometry_mu_100hz.csv").write_text("\n".join(rows) + "\n")
    if cam_params:
        params = root / "cam_params"
        params.mkdir()
        np.savetxt(params / "K_cam5.csv", K_RAW, delimiter=",")
        np.savetxt(params / "x_lb3_c5.csv", np.asarray([X_LB3_C5]), delimiter=",")
        (params / f"U2D_Cam5_{RAW_W}X{RAW_H}.txt").write_text("\n".join(flip_map_lines(RAW_W, RAW_H)) + "\n")
    return d


def flu_pose(row: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """Return an NCLT NED row as the FLU 4x4 pose the readers produce."""
    return ned_to_flu(ssc_to_matrix(row, degrees=False))


def _quat_xyzw(roll: float, pitch: float, yaw: float) -> npt.NDArray[np.float64]:
    from scipy.spatial.transform import Rotation

    return np.asarray(Rotation.from_euler("xyz", [roll, pitch, yaw]).as_quat(), dtype=np.float64)


def _odometry(
    factory: object, stamp_ns: int, frames: tuple[str, str], xyz: npt.ArrayLike, q: npt.ArrayLike
) -> object:
    import msg_adapters as ma
    from loopgnn_ros.core.geometry import make_pose
    from loopgnn_ros.core.types import StampedPose

    return ma.stamped_pose_to_odometry(
        StampedPose(stamp_ns, make_pose(np.asarray(xyz), np.asarray(q))),
        frame_id=frames[0],
        child_frame_id=frames[1],
        factory=factory,  # type: ignore[arg-type]
    )


def write_nclt2ros_bag(path: Path, *, frames: int = int(LAPS * FRAMES_PER_LAP)) -> Drive:
    """Write a ROS 1 bag the way nclt2ros does (conventions of its sensor_data.py and image_data.py)."""
    import msg_adapters as ma
    from loopgnn_ros.data.writer import BagWriter

    d = drive(frames)
    with BagWriter(path, "ros1") as writer:
        factory = ma.TypestoreFactory(writer.typestore)
        for topic, msgtype in NCLT2ROS_TOPICS.items():
            writer.add_topic(topic, msgtype)
        lb3 = ma.matrix_to_transform_stamped(
            ssc_to_matrix([0.035, -0.002, 1.23, 0, 0, 0], degrees=True), 0, "base_link", "camera", factory
        )
        for k, utime in enumerate(d.utimes):
            stamp = int(utime) * 1000
            x, y, z, r, p, h = d.odom[k]
            odom = _odometry(factory, stamp, ("odom_link", "base_link"), [x, -y, -z], _quat_xyzw(r, -p, -h))
            writer.write("/odom", stamp, odom)
            x, y, z, r, p, h = d.gt[k]
            gt = _odometry(
                factory,
                stamp,
                ("ground_truth_link", ""),
                [y - 107.724666286, x - 75.8293395278, -z],
                _quat_xyzw(r, p, h),
            )
            writer.write("/ground_truth", stamp, gt)
            tf = ma.matrix_to_transform_stamped(flu_pose(d.odom[k]), stamp, "odom_link", "base_link", factory)
            writer.write("/tf", stamp, ma.tf_message([tf], factory))
            if k % 4 == 0:
                lb3.header.stamp = ma.ns_to_stamp(stamp, factory)
                writer.write("/tf_static", stamp, ma.tf_message([lb3], factory))
                image = ma.array_to_image_msg(
                    upright_view(k // 4), stamp_ns=0, frame_id="camera", encoding="bgr8", factory=factory
                )
                writer.write("/images/raw5", stamp, image)  # header stamp left at zero, as nclt2ros does
    return d


def write_td2_bag(path: Path, *, frames: int = int(LAPS * FRAMES_PER_LAP)) -> Drive:
    """Write a ROS 1 bag with TD2's topics (bgr8 1024 x 544 as 64 x 34, camera_info, two odometries)."""
    import msg_adapters as ma
    from loopgnn_ros.core.types import CameraIntrinsics
    from loopgnn_ros.data.writer import BagWriter

    d = drive(frames)
    intr = CameraIntrinsics(477.6, 477.6, 512.0, 272.0, 1024, 544).scaled(64, 34)
    with BagWriter(path, "ros1") as writer:
        factory = ma.TypestoreFactory(writer.typestore)
        for topic, msgtype in TD2_TOPICS.items():
            writer.add_topic(topic, msgtype)
        for k, utime in enumerate(d.utimes):
            stamp = int(utime) * 1000
            for topic, rows, frame in (
                ("/odometry/filtered_odom", d.odom, "odom"),
                ("/gps_odom", d.gt, "world"),
            ):
                x, y, z, r, p, h = rows[k]
                writer.write(
                    topic,
                    stamp,
                    _odometry(factory, stamp, (frame, "base_link"), [x, y, z], _quat_xyzw(r, p, h)),
                )
            if k % 4 == 0:
                view = cv2.resize(upright_view(k // 4), (64, 34))
                image = ma.array_to_image_msg(
                    view, stamp_ns=stamp, frame_id=TD2_CAMERA_FRAME, encoding="bgr8", factory=factory
                )
                writer.write("/multisense/left/image_rect_color", stamp, image)
                info = ma.intrinsics_to_camera_info(intr, stamp, TD2_CAMERA_FRAME, factory)
                writer.write("/multisense/left/camera_info", stamp, info)
    return d


def write_released_nclt_keyframes(
    folder: Path, *, keyframes: int = int(LAPS * FRAMES_PER_LAP)
) -> npt.NDArray[np.float64]:
    """Write a released-style NCLT keyframe folder (6-digit index, upright _cam5.png, NED poses)."""
    from loopgnn_ros.data.folders import write_rgb

    d = drive(keyframes)
    folder.mkdir(parents=True)
    poses = np.stack([ssc_to_matrix(d.gt[4 * i], degrees=False) for i in range(keyframes)])
    for i in range(keyframes):
        write_rgb(folder / f"{i:06d}_cam5.png", upright_view(i))
        np.save(folder / f"{i:06d}_gt_abs_pose.npy", poses[i])
        np.save(folder / f"{i:06d}_gt_pose.npy", np.linalg.inv(poses[0]) @ poses[i])
    return poses


__all__ = [
    "DATE",
    "NCLT2ROS_TOPICS",
    "TD2_TOPICS",
    "X_BODY_LB3",
    "drive",
    "flu_pose",
    "upright_view",
    "write_nclt2ros_bag",
    "write_nclt_session",
    "write_released_nclt_keyframes",
    "write_td2_bag",
]
