# NCLT-derived ROS 2 bags (Ladybug3 camera 5, half resolution). Shared by readers and the `nclt` preset.
name: nclt
bag_format: ros2
topics:
  image: /cam5                  # sensor_msgs/Image (or CompressedImage)
  camera_info: /cam5/camera_info
  odometry: /odom               # nav_msgs/Odometry, wheel/IMU odometry (drifts)
  ground_truth: /gt             # nav_msgs/Odometry, SLAM/RTK ground truth
image:
  width: 808
  height: 616
  encoding: rgb8
  valid_rows: 616               # no hood
intrinsics:
  fx: 409.0
  fy: 409.0
  cx: 404.0
  cy: 308.0
body_t_camera:
  translation: [0.0, 0.0, 1.2]
  rotation_rpy_deg: [-90.0, 0.0, -90.0]
prepare:
  width: 512
  height: 512
frame_rate_hz: 5.0
keyframe_distance_m: 0.5
pairing_tolerance_s: 0.1
retrieval_ratio: 0.02
