# A verified visual loop closure between a query keyframe and an earlier (match) keyframe.
# The message alone carries what a pose graph needs for a factor between the two keyframe poses.

# header.stamp: time the closure was found (normally the query keyframe's stamp);
# header.frame_id: the odometry frame of the keyframe poses (same as Keyframe.header.frame_id).
std_msgs/Header header

# Keyframe ids (see Keyframe.id) of the new (query) keyframe and of the earlier (match) keyframe.
uint64 query_id
uint64 match_id

# Image stamps of the two keyframes: match them to odometry poses if the Keyframe messages were missed.
builtin_interfaces/Time query_stamp
builtin_interfaces/Time match_stamp

# T_query_match between the two CAMERA frames (optical: z forward, x right, y down):
# a point p_match in the match camera frame is p_query = T_query_match * p_match in the query camera.
# When metric_scale is false the translation is a unit direction only (monocular, scale unknown).
geometry_msgs/Pose relative_pose

# Camera extrinsic T_body_camera (camera pose in the body frame of Keyframe.pose), so that
# T_body_query_body_match = body_t_camera * relative_pose * body_t_camera^-1 (same camera for both).
geometry_msgs/Pose body_t_camera

# Frame id of the camera optical frame relative_pose is expressed in (e.g. "camera_optical"); may be empty.
string camera_frame_id

# True if the translation of relative_pose is metric (stereo, depth or odometry-baseline triangulation);
# false if it is only a direction: use a rotation + translation-direction (essential matrix) factor.
bool metric_scale

# Row-major 6x6 covariance of relative_pose over (x, y, z, rotation about x, y, z) in the query camera
# frame; all zeros means "unknown": the pose graph then uses its configured loop noise.
float64[36] covariance

# Detector confidence in [0, 1] (GNN edge score, or the VLAD similarity for the vlad baseline).
float32 score

# Fraction of mutual matches that are RANSAC inliers of the fundamental matrix, in [0, 1].
float32 inlier_ratio

# Number of RANSAC inliers the relative pose was estimated from.
uint32 inliers
