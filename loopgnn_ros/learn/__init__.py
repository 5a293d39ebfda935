"""learn package of loopgnn_ros."""
