# loopgnn_ros beside VINS-Fusion (the ROS 2 port zinuok/VINS-Fusion-ROS2): its topics and frames.
# vins_node publishes nav_msgs/Odometry on /odometry (relative names, no namespace; the ROS 1 original
# used /vins_estimator/odometry): the pose of the IMU body in its `world` frame (header.frame_id world; the
# port sets child_frame_id world as well, which the detector ignores). So the odometry body is the IMU and
# body_t_camera is VINS' body_T_cam0: the values below are EuRoC's (config/euroc/euroc_stereo_imu_config.yaml);
# put your rig's calibration there. The camera topic is VINS' image0_topic (/cam0/image_raw).
# Intrinsics come from sensor_msgs/CameraInfo on camera_info_topic (fx: 0). EuRoC bags carry none: set fx,
# fy, cx, cy, width, height there instead (EuRoC cam0: 458.654, 457.296, 367.215, 248.375, 752 x 480).
# Turn VINS' own loop fusion (loop_fusion node) off: the pose graph here takes that role and publishes
# map -> world on /tf.
# Use: ros2 launch loopgnn_ros loopgnn.launch.py dataset:=none frontend:=vins_fusion
# Tested: test/packaging/test_frontends.py replays a bag with these topics and frames through the launch
# file's wiring.
detector:
  ros__parameters:
    image_topic: /cam0/image_raw
    image_transport: raw
    camera_info_topic: /cam0/camera_info
    odometry_topic: /odometry
    body_t_camera:
      x: -0.0216401454975
      y: -0.064676986768
      z: 0.00981073058949
      roll_deg: 0.21528577
      pitch_deg: 1.47693
      yaw_deg: 89.14795267
pose_graph:
  ros__parameters:
    odom_frame: world
    body_t_camera:  # the same extrinsic, row-major 4x4
      [0.01486554297, -0.999880929698, 0.004140296833, -0.021640145497,
       0.999557249008, 0.014967213314, 0.025715529966, -0.064676986768,
       -0.025774436716, 0.003756188397, 0.999660727177, 0.009810730589,
       0.0, 0.0, 0.0, 1.0]
