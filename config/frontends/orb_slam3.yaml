# loopgnn_ros beside an ORB-SLAM3 ROS 2 wrapper that publishes odometry (Robo-Dude/ROS2_ORBSLAM3_Odometry,
# Jazzy): its nodes publish nav_msgs/Odometry on /odom (header.frame_id odom, child_frame_id base_link) and
# TF odom -> base_link, where base_link is the camera turned to REP-103 axes (x forward, y left, z up). So
# the camera optical frame sits at the body origin, turned by roll -90, yaw -90 (the node defaults).
# The images here come compressed (sensor_msgs/CompressedImage on <image_topic>/compressed, as
# image_transport republishes them) with sensor_msgs/CameraInfo on its own topic.
# That wrapper stamps its odometry with the time it finished tracking, not the image's: pairing_tolerance_s
# is widened to cover the tracking time; run ORB-SLAM3 with its own loop closing off (the pose graph here
# publishes map -> odom on /tf). Wrappers that publish only geometry_msgs/PoseStamped (e.g. the
# suchetanrs/ORB-SLAM3-ROS2-Docker robot_pose_slam) are not supported: the detector reads nav_msgs/Odometry.
# Use: ros2 launch loopgnn_ros loopgnn.launch.py dataset:=none frontend:=orb_slam3
# Tested: test/packaging/test_frontends.py replays a bag with these topics and frames through the launch
# file's wiring.
detector:
  ros__parameters:
    image_topic: /camera/image_raw
    image_transport: compressed
    camera_info_topic: /camera/camera_info
    odometry_topic: /odom
    pairing_tolerance_s: 0.2
    body_t_camera:
      x: 0.0
      y: 0.0
      z: 0.0
      roll_deg: -90.0
      pitch_deg: 0.0
      yaw_deg: -90.0
pose_graph:
  ros__parameters:
    odom_frame: odom
    body_t_camera:  # the same extrinsic, row-major 4x4
      [0.0, 0.0, 1.0, 0.0,
       -1.0, 0.0, 0.0, 0.0,
       0.0, -1.0, 0.0, 0.0,
       0.0, 0.0, 0.0, 1.0]
