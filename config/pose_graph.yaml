# Parameters of the `pose_graph` node: one-to-one with PoseGraphConfig (loopgnn_ros/core/posegraph/config.py)
# and PoseGraphNodeConfig (loopgnn_ros/nodes/pose_graph_node.py). Use: pose_graph --ros-args --params-file THIS
pose_graph:
  ros__parameters:
    # --- graph (PoseGraphConfig)
    robust_kernel: huber               # loop factors: huber | cauchy | dcs | none
    robust_parameter: 1.345            # huber / cauchy k, dcs phi (whitened units)
    odometry_sigma_rot: 0.01           # between consecutive keyframes (rad)
    odometry_sigma_trans: 0.05         # between consecutive keyframes (m)
    use_keyframe_covariance: false     # noise from the keyframes' covariance increment when valid, else sigmas
    prior_sigma_rot: 0.0001            # prior on the first keyframe (rad)
    prior_sigma_trans: 0.0001          # prior on the first keyframe (m)
    loop_sigma_rot: 0.02               # loop closures (rad)
    loop_sigma_trans: 0.1              # metric loop closures (m)
    loop_sigma_direction: 0.05         # scale-free loop closures: translation direction (rad)
    outlier_guard: gnc                 # gnc | none
    gnc_inlier_probability: 0.99       # chi-square quantile of the inlier threshold
    relinearize_threshold: 0.01        # iSAM2
    relinearize_skip: 1                # iSAM2
    extra_isam2_updates: 2             # extra iSAM2 iterations after a loop changes the graph
    scale_from_triangulation: true     # metric scale for monocular loops from neighbouring loops + odometry
    triangulation_window: 3            # neighbouring loops: max keyframe id distance
    triangulation_min_angle_deg: 3.0   # minimum ray angle
    triangulation_max_residual_ratio: 0.2
    max_pending_loops: 256             # loops waiting for their keyframes
    body_t_camera:                     # T_body_camera, row-major 4x4 (default: optical frame looking forward)
      [0.0, 0.0, 1.0, 0.0,
       -1.0, 0.0, 0.0, 0.0,
       0.0, -1.0, 0.0, 0.0,
       0.0, 0.0, 0.0, 1.0]
    # --- node (PoseGraphNodeConfig)
    keyframes_topic: /detector/keyframes
    loop_closures_topic: /detector/loop_closures
    map_frame: map
    map_path: ""                       # SQLite file of the graph; empty = in memory
    trajectory_path: pose_graph_trajectory.tum   # written by ~/save_trajectory
    extrinsic_from_messages: true      # adopt LoopClosure.body_t_camera when it differs
    queue_depth: 1000
