# Parameters of the `pose_graph` node (loopgnn_ros/nodes/pose_graph_node.py), one-to-one with the fields of
# PoseGraphConfig (the graph) and PoseGraphNodeConfig (the node's topics, frame and files).
# The values are the defaults; each comment is the field's description and its range or choices.
# Generated from the dataclasses by `python -m loopgnn_ros.nodes.param_files` (a test checks it).
# Use: pose_graph --ros-args --params-file config/pose_graph.yaml
pose_graph:
  ros__parameters:
    # --- PoseGraphConfig (loopgnn_ros.core.posegraph.config)
    robust_kernel: huber  # robust kernel of loop factors (huber | cauchy | dcs | none)
    robust_parameter: 1.345  # kernel parameter in whitened units (huber/cauchy k, dcs phi) (0, inf)
    odometry_sigma_rot: 0.01  # odometry noise between consecutive keyframes, rotation (rad) (0, inf)
    odometry_sigma_trans: 0.05  # odometry noise between consecutive keyframes, translation (m) (0, inf)
    use_keyframe_covariance: false  # odometry noise from the keyframes' covariance increment when valid
    prior_sigma_rot: 0.0001  # prior on the first keyframe, rotation (rad) (0, inf)
    prior_sigma_trans: 0.0001  # prior on the first keyframe, translation (m) (0, inf)
    loop_sigma_rot: 0.02  # loop closure noise, rotation (rad) (0, inf)
    loop_sigma_trans: 0.1  # metric loop closure noise, translation (m) (0, inf)
    loop_sigma_direction: 0.05  # scale-free loop closure noise, translation direction (rad) (0, inf)
    outlier_guard: gnc  # outlier guard on loop closures (gnc | none)
    gnc_inlier_probability: 0.99  # chi-square quantile of the per-loop inlier threshold (0, 1)
    guard_window: 30  # outlier guard: keyframes either side of a new loop's ends it checks and judges (0: all) [0, inf)
    loop_redundancy_hops: 0  # a loop whose keyframes odometry and accepted loops already join within this many factors is kept in the file but not inserted (0: insert every loop) [0, 16]
    reduce_graph: false  # reduced pose graph: a keyframe a metric loop localises in a mapped place hangs from the variables already there instead of adding one, so the graph grows with the places, not with the time
    relinearize_threshold: 0.01  # iSAM2 relinearisation threshold [0, inf)
    relinearize_skip: 1  # iSAM2: relinearise every this many updates [1, inf)
    extra_isam2_updates: 2  # extra iSAM2 iterations after a loop changes the graph [0, inf)
    scale_from_triangulation: true  # give scale-free loops metric scale by triangulating against odometry
    triangulation_window: 3  # neighbouring loops used for triangulation: max keyframe id distance [1, inf)
    triangulation_min_angle_deg: 3.0  # minimum angle between the triangulated rays (deg) [0, 180]
    triangulation_max_residual_ratio: 0.2  # max triangulation residual relative to the baseline [0, inf)
    session_prior_sigma_rot: 1.0  # loose prior anchoring a new odometry session until a loop joins it, rotation (rad) (0, inf)
    session_prior_sigma_trans: 100.0  # loose prior anchoring a new odometry session until a loop joins it, translation (m) (0, inf)
    max_pending_loops: 256  # loop closures kept while waiting for their keyframes [0, inf)
    body_t_camera:  # camera extrinsic T_body_camera, rigid, row-major 4x4 (default: optical frame forward)
      [0.0, 0.0, 1.0, 0.0,
       -1.0, 0.0, 0.0, 0.0,
       0.0, -1.0, 0.0, 0.0,
       0.0, 0.0, 0.0, 1.0]
    # --- PoseGraphNodeConfig (loopgnn_ros.nodes.pose_graph_config)
    keyframes_topic: /detector/keyframes  # loopgnn_interfaces/Keyframe input topic
    loop_closures_topic: /detector/loop_closures  # loopgnn_interfaces/LoopClosure input topic
    map_frame: map  # frame id of the published path and markers, parent of map -> odom
    odom_frame: odom  # odometry frame of the keyframe poses, child of the map -> odom transform
    publish_tf: true  # publish the map -> odom correction on /tf (tf2_msgs/TFMessage)
    tf_period_s: 0.05  # period of the map -> odom broadcast, stamped with the node clock (0 = on graph updates only) [0, 10]
    map_path: ''  # SQLite file of the graph (restart rebuilds it); empty = in memory
    map_min_free_mb: 10.0  # refuse to start when the graph file's file system has less free space than this (MB) [0, inf)
    session:
      max_speed_mps: 30.0  # odometry faster than this between two messages is a reset (m/s; 0 = never) [0, inf)
      max_turn_rate_dps: 720.0  # odometry turning faster than this is a reset (deg/s; 0 = never) [0, inf)
      min_interval_s: 0.05  # speeds are measured over at least this time (s), against stamp jitter [0, 60]
      covariance_drop: 1000.0  # position variance falling by this factor at once is a reset (0 = never) [0, inf)
    trajectory_path: pose_graph_trajectory.tum  # TUM file written by the ~/save_trajectory service
    extrinsic_from_messages: true  # adopt the extrinsic carried by LoopClosure messages when it differs from body_t_camera
    queue_depth: 1000  # history depth of the RELIABLE input subscriptions [1, 100000]
    transient_local_inputs: true  # TRANSIENT_LOCAL input subscriptions: a graph that starts after the detector still receives the detector's last 1000 keyframes and closures; false to listen to VOLATILE publishers
    max_queued_loops: 1000  # loop closures waiting for the graph; the oldest is dropped when full (see /diagnostics) [1, 1e+06]
    diagnostics_period_s: 1.0  # period of /diagnostics (s) [0.05, 3600]
    path_period_s: 1.0  # least time between two publications of ~/path and ~/graph_markers (s; 0: after every update); a path holds every keyframe, so its cost grows with the map [0, 3600]
