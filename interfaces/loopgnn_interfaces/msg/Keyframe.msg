# A keyframe selected by the loop-closure detector (one every ~0.5 m of travelled path).

# header.stamp: time of the keyframe image; header.frame_id: the odometry frame `pose` is expressed in.
std_msgs/Header header

# Keyframe identity: strictly increasing within one detector run; LoopClosure.query_id/match_id refer to it.
uint64 id

# Body frame the pose refers to (the odometry child frame, e.g. "base_link"); empty if unknown.
string child_frame_id

# Odometry pose of the body at header.stamp, T_odom_body (body expressed in header.frame_id).
geometry_msgs/Pose pose

# Row-major 6x6 covariance of `pose` over (x, y, z, rotation about x, y, z) as in nav_msgs/Odometry;
# all zeros when the odometry gave none.
float64[36] covariance

# Odometry session: 0 at the start, +1 at every odometry reset the detector noticed (a jump faster than its
# session.* parameters allow, a covariance reset, new frame ids, the clock jumping back). Poses of different
# sessions are in unrelated odometry frames: the pose graph puts no odometry factor between them.
uint32 session
