# TartanDrive 2.0 (ROS 1 bags). Shared by the bag readers and the synthetic `td2` preset.
name: td2
bag_format: ros1
topics:
  image: /multisense/left/image_rect_color     # sensor_msgs/Image, rectified colour
  camera_info: /multisense/left/camera_info    # sensor_msgs/CameraInfo
  odometry: /odometry/filtered_odom            # nav_msgs/Odometry, the drifting VIO/EKF estimate
  ground_truth: /gps_odom                      # nav_msgs/Odometry, ground truth (INS/GPS)
image:
  width: 1024
  height: 544
  encoding: bgr8
  valid_rows: 464          # rows >= 464 show the vehicle hood: blanked before extraction
intrinsics:                # pinhole of the rectified left camera, at width x height
  fx: 477.6
  fy: 477.6
  cx: 512.0
  cy: 272.0
body_t_camera:             # camera optical frame in the vehicle body frame (x fwd, y left, z up)
  translation: [0.3, 0.1, 1.6]
  rotation_rpy_deg: [-90.0, 0.0, -90.0]
prepare:                   # images are resized to this before feature extraction (paper: 512x512)
  width: 512
  height: 512
frame_rate_hz: 10.0
keyframe_distance_m: 0.5
pairing_tolerance_s: 0.05
retrieval_ratio: 0.01
