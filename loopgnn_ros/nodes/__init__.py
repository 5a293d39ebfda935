"""nodes package of loopgnn_ros."""
