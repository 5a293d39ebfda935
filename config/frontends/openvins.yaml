# loopgnn_ros beside OpenVINS (ov_msckf, ROS 2): its topics and frames, layered on the node defaults.
# OpenVINS publishes nav_msgs/Odometry on /ov_msckf/odomimu (node namespace ov_msckf): the IMU pose in its
# `global` frame (header.frame_id global, child_frame_id imu), and TF global -> imu. So the odometry body is
# the IMU, and body_t_camera is the IMU -> camera extrinsic of your rig: the values below are EuRoC's cam0
# (T_BS of cam0/sensor.yaml, OpenVINS' kalibr_imucam_chain T_imu_cam0); put your calibration there.
# The camera topic is the one OpenVINS' estimator_config.yaml reads (topic_camera0: /cam0/image_raw).
# Intrinsics come from sensor_msgs/CameraInfo on camera_info_topic (fx: 0). EuRoC bags carry none: set fx,
# fy, cx, cy, width, height there instead (EuRoC cam0: 458.654, 457.296, 367.215, 248.375, 752 x 480).
# The pose graph publishes map -> global on /tf: RViz then shows OpenVINS' imu frame corrected.
# Use: ros2 launch loopgnn_ros loopgnn.launch.py dataset:=none frontend:=openvins
# Tested: test/packaging/test_frontends.py replays a bag with these topics and frames through the launch
# file's wiring.
detector:
  ros__parameters:
    image_topic: /cam0/image_raw
    image_transport: raw
    camera_info_topic: /cam0/camera_info
    odometry_topic: /ov_msckf/odomimu
    body_t_camera:
      x: -0.0216401454975
      y: -0.064676986768
      z: 0.00981073058949
      roll_deg: 0.21528577
      pitch_deg: 1.47693
      yaw_deg: 89.14795267
pose_graph:
  ros__parameters:
    odom_frame: global
    body_t_camera:  # the same extrinsic, row-major 4x4
      [0.01486554297, -0.999880929698, 0.004140296833, -0.021640145497,
       0.999557249008, 0.014967213314, 0.025715529966, -0.064676986768,
       -0.025774436716, 0.003756188397, 0.999660727177, 0.009810730589,
       0.0, 0.0, 0.0, 1.0]
