# Parameters of the `detector` node (loopgnn_ros/nodes/detector_node.py), one-to-one with the fields of
# DetectorConfig (RetrievalConfig, VerificationConfig and SequenceGuideConfig nested as retrieval.*,
# verification.* and sequence.*) and DetectorNodeConfig (the node's topics, camera and paths).
# The values are the defaults; each comment is the field's description and its range or choices.
# Generated from the dataclasses by `python -m loopgnn_ros.nodes.param_files` (a test checks it).
# Use: detector --ros-args --params-file config/detector.yaml
detector:
  ros__parameters:
    # --- DetectorConfig (loopgnn_ros.core.detector_config)
    extractor: xfeat  # local feature extractor (xfeat | orb | sift | aliked | disk)
    extractor_backend: auto  # runtime of the XFeat network (auto: onnxruntime if its .onnx is there) (auto | torch | onnxruntime)
    max_keypoints: 2048  # keypoints per image [16, 16384]
    image_width: 512  # width images are resized to before extraction (px; 0 = from the aspect ratio) [0, 4096]
    image_height: 512  # height images are resized to before extraction (px; 0 = from the aspect ratio) [0, 4096]
    retrieval:
      retrieval_ratio: 0.01  # VLAD neighbourhood as a fraction of the map [0, 1]
      min_neighbours: 20  # neighbourhood floor (keyframes) [1, 10000]
      max_neighbours: 100  # neighbourhood cap (keyframes) [1, 10000]
      exclude_recent: 20  # keyframes just before the query that are never candidates [0, 1e+06]
      exclude_recent_s: 0.0  # seconds before the query whose keyframes are never candidates [0, 1e+09]
      search: sq8  # exact raw-VLAD search, or faiss in the PCA space (exact | flat | sq16 | sq8 | hnsw)
      rerank: 1000  # PCA shortlist re-ranked by the exact raw cosine (0 = rank by PCA cosine) [0, 100000]
      raw_dtype: float16  # precision of the raw VLAD rows in RAM with a PCA search (exact: float32) (float32 | float16)
      pca_dim: 128  # leading PCA directions a PCA search uses, at most the PCA's (0 = all) [0, 100000]
    verification:
      method: magsac  # robust estimator of the fundamental matrix (magsac | ransac)
      threshold_px: 3.0  # RANSAC inlier threshold (px) [0.1, 100]
      confidence: 0.999  # RANSAC confidence [0.5, 0.999999]
      max_iterations: 2000  # RANSAC iterations [10, 1e+06]
      min_matches: 16  # mutual matches needed to try a fundamental matrix [8, 100000]
      cosine_threshold: 0.82  # mutual-match cosine threshold (float descriptors) [-1, 1]
      ratio_threshold: 0.0  # Lowe ratio for euclidean descriptors (0 = off) [0, 1]
      hamming_threshold: 64  # largest Hamming distance of an ORB match [0, 256]
      min_inlier_ratio: 0.5  # inlier ratio a verified loop needs [0, 1]
      max_keypoints: 0  # highest-scoring keypoints per image that are matched (0 = all) [0, 1e+06]
      ratio_iterations: true  # cap RANSAC iterations at what a pair at min_inlier_ratio needs at the confidence
    scorer: loopgnn  # clique scorer (loopgnn | pair-netvlad | xfeat-ransac | vlad | calc | loopcnn)
    scorer_backend: auto  # runtime of the clique network (auto: onnxruntime if its .onnx is there) (auto | torch | onnxruntime)
    score_threshold: 0.9  # candidates scoring at least this are verified [0, inf)
    max_verifications: 10  # most candidates verified per keyframe, followed loops included (0 = no limit) [0, 10000]
    stop_after_accepted: 4  # stop verifying a keyframe's candidates once this many became loops (0 = verify all) [0, 10000]
    verified_score: fused  # how a verified candidate scores (inlier-ratio | clique | fused)
    gnn_weight: 0.1  # weight of the GNN score in the fused verified score [0, 1]
    min_verified_score: 0.88  # verified score a RANSAC-accepted candidate needs to become a loop closure [0, 2]
    score_quantile: 0.0  # also verify candidates in this best fraction of all scores seen so far (0 = off) [0, 0.5]
    accept_unverified: false  # report scores without verification (evaluation only)
    max_rotation_deg: 0.0  # reject loops whose estimated rotation exceeds this (deg; 0 = no limit) [0, 180]
    max_closures: 3  # accepted loops kept per keyframe, most inliers first (0 = all) [0, 10000]
    sequence:
      depth: 2  # loops accepted for the last this many keyframes guide verification (0 = off) [0, 100000]
      width: 2  # verify candidates within this many ids of a guiding loop's match, whatever their score [0, 100000]
      min_inlier_ratio: 0.85  # inlier ratio a loop needs to guide [0, 1]
      rank_width: 5  # rank an unverified candidate within this many ids of a match confirmed for the same keyframe just below it (0 = off) [0, 100000]
      rank_step: 0.05  # ... lower by this per id apart (the rank of an accepted pair is 1 + its score) [0, 1]
    verification_threads: 2  # threads verifying a keyframe's candidates (same result, less latency) [1, 64]
    vocabulary:
      adapt_after: 0  # refit the VLAD vocabulary on the map's own keyframes once it holds this many (0 = never) [0, inf)
      stride: 2  # every N-th keyframe's descriptors are clustered [1, 1000]
      max_descriptors: 200000  # descriptors clustered at most [1000, 1e+07]
      seed: 0  # seed of the descriptor sample and the k-means initialisation [0, inf)
      background: true  # refit on a thread of its own, answering from the old vocabulary until the switch
    # --- DetectorNodeConfig (loopgnn_ros.nodes.detector_config)
    image_topic: image  # image topic (raw: sensor_msgs/Image; compressed: <topic>/compressed)
    image_transport: raw  # image transport (raw | compressed)
    camera_info_topic: camera_info  # sensor_msgs/CameraInfo topic (used when fx is 0)
    odometry_topic: odometry  # nav_msgs/Odometry topic of the odometry front-end
    fx: 0.0  # focal length x at the raw image size (0 = from CameraInfo) [0, 1e+09]
    fy: 0.0  # focal length y at the raw image size (0 = from CameraInfo) [0, 1e+09]
    cx: 0.0  # principal point x at the raw image size [0, 1e+09]
    cy: 0.0  # principal point y at the raw image size [0, 1e+09]
    width: 0  # raw image width the intrinsics refer to (0 = from the image) [0, 100000]
    height: 0  # raw image height the intrinsics refer to (0 = from the image) [0, 100000]
    valid_rows: 0  # rows at and below this raw row are blanked, e.g. a hood (0 = none) [0, 100000]
    body_t_camera:
      x: 0.0  # camera position x in the body frame (m) [-1e+09, 1e+09]
      y: 0.0  # camera position y in the body frame (m) [-1e+09, 1e+09]
      z: 0.0  # camera position z in the body frame (m) [-1e+09, 1e+09]
      roll_deg: -90.0  # camera optical frame roll in the body frame (deg) [-360, 360]
      pitch_deg: 0.0  # camera optical frame pitch in the body frame (deg) [-360, 360]
      yaw_deg: -90.0  # camera optical frame yaw in the body frame (deg) [-360, 360]
    vocabulary_path: ''  # VLAD vocabulary .npz (empty = the shipped one of the extractor)
    weights_path: ''  # scorer checkpoint .pt (empty = the shipped one)
    keyframe_distance_m: 0.5  # odometry path length between keyframes (m) [0.001, 1e+09]
    pairing_tolerance_s: 0.05  # largest image/odometry stamp difference of a pair (s) [0, 10]
    pairing_queue_size: 100  # messages kept per stream while pairing [1, 100000]
    pairing_max_age_s: 1.0  # decide an image this much older than the newest stamp once its odometry was silent as long (s) [0, 60]
    queue_size: 8  # keyframes waiting for the detector; the oldest is dropped when full [1, 100000]
    pipeline: true  # extract keyframe k+1 on a second thread while keyframe k is scored and verified
    map_path: ''  # SQLite map file (empty = in memory); an existing map is reloaded
    map_min_free_mb: 100.0  # refuse to start when the map's file system has less free space than this (MB) [0, inf)
    map_max_keypoints: 16384  # a map entry claiming more keypoints is refused as corrupt before allocation [1, 1e+09]
    max_image_pixels: 50000000  # images claiming more pixels are skipped before decoding [1, 1e+12]
    feature_cache_size: 16  # keyframes whose local features stay in RAM (LRU) [0, 100000]
    map_descriptor_dtype: float32  # precision of float local descriptors in the map (float16 halves it, see README) (float32 | float16)
    session:
      max_speed_mps: 30.0  # odometry faster than this between two messages is a reset (m/s; 0 = never) [0, inf)
      max_turn_rate_dps: 720.0  # odometry turning faster than this is a reset (deg/s; 0 = never) [0, inf)
      min_interval_s: 0.05  # speeds are measured over at least this time (s), against stamp jitter [0, 60]
      covariance_drop: 1000.0  # position variance falling by this factor at once is a reset (0 = never) [0, inf)
    clock_jump_back_s: 1.0  # the node clock going back by more than this restarts pairing and the session (s) [1e-09, 1e+09]
    device: cpu  # torch device of the extractor and scorer (cpu, cuda, cuda:0)
    num_threads: 0  # torch and BLAS CPU threads (0 = library defaults) [0, 1024]
    extractor_threads: 2  # ONNX Runtime threads of XFeat's network (0 = num_threads); idle ones sleep, so a second one extracts on the core the scoring stage leaves free [0, 1024]
    diagnostics_period_s: 1.0  # period of /diagnostics (s) [0.05, 3600]
    markers_period_s: 1.0  # least time between two ~/loop_markers messages (s; 0: one per keyframe with closures); the marker holds every loop closure, so its size grows with the map [0, 3600]
