# All loop closures found for one query keyframe (possibly empty), published once per keyframe.

# header.stamp: the query keyframe's stamp; header.frame_id: the odometry frame.
std_msgs/Header header

# The verified closures, best score first.
LoopClosure[] closures
