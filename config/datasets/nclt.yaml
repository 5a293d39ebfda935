# NCLT (Ladybug3 camera 5), in the three forms users have, all read with this one file (`--dataset nclt`,
# alias nclt-ros1), and the synthetic `nclt` preset, which writes the nclt2ros layout at half size:
#  - raw sessions as downloaded (images/<date>/lb3/Cam5/<utime>.tiff, ground_truth/, sensor_data/, cam_params/),
#    read directly by `loopgnn evaluate` / `loopgnn train` (loopgnn_ros/data/nclt_raw.py);
#  - ROS 1 bags of bierschi/nclt2ros (nclt2ros/converter/base_convert.py: topics and frame ids;
#    transformer/image_data.py: bgr8, cv2.rotate(..., 0) = 90 deg clockwise, header.frame_id "camera",
#    header.stamp left at zero: readers and `replay` take the bag time instead);
#  - ROS 2 (or ROS 1) bags written by `loopgnn convert nclt` (same topics; stamps set, undistorted when
#    cam_params holds the U2D map, optionally downscaled, plus a camera_info topic nclt2ros does not write).
name: nclt
bag_format: ros2                    # what the synthetic preset writes: the layout of `loopgnn convert nclt` bags
topics:
  image: /images/raw5               # sensor_msgs/Image bgr8, upright (portrait), frame "camera"
  camera_info: /images/raw5/camera_info   # only in `loopgnn convert` and synthetic bags; nclt2ros writes none
  odometry: /odom                   # nav_msgs/Odometry, wheel odometry (odometry_mu_100hz), odom_link -> base_link
  ground_truth: /ground_truth       # nav_msgs/Odometry, ground truth, frame ground_truth_link
image:
  width: 1232                       # 1616 x 1232 sensor turned 90 deg clockwise
  height: 1616
  encoding: bgr8
  valid_rows: 1616                  # no hood
frame_ids:                          # nclt2ros' (base_convert.py); the synthetic preset writes these too
  camera: camera
  odometry: odom_link
  ground_truth: ground_truth_link
  body: base_link
synthetic_scale: 0.5                # the synthetic preset renders 616 x 808 (1.49 MB a frame, not 5.97 MB)
intrinsics_source: config           # nclt2ros bags carry no camera_info: the nodes take these (config/nclt.yaml)
intrinsics:                         # undistorted, rotated camera 5 at 1232 x 1616: the LoopGNN reference
  fx: 399.433184                    # implementation's learning/config/config_nclt.yaml (data.nclt.intrinsics),
  fy: 399.433184                    # i.e. NCLT cam_params/K_cam5.csv turned with the image
  cx: 621.668624
  cy: 826.36195
body_t_camera:                      # optical frame of the upright image in base_link (x fwd, y left, z up, the
  translation: [0.0768, -0.0043, 1.2296]     # body of nclt2ros' /odom): NCLT x_body_lb3 (project_vel_to_cam.py)
  rotation_rpy_deg: [-90.314, 0.098, -90.749]  # . x_lb3_c5 (cam_params) . the 90 deg turn, see nclt_raw.py
prepare:
  width: 512
  height: 512
frame_rate_hz: 5.0                  # Ladybug3 rate in NCLT
keyframe_distance_m: 0.5
keyframe_poses: odometry            # as the node does; the released keyframes were spaced on 0.5 m of ground-truth
                                    # path (reference data/nclt/keyframe_saver.py): `ground_truth` reproduces that
pairing_tolerance_s: 0.1            # the reference's synchroniser slop
retrieval_ratio: 0.02
