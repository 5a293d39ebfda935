"""features package of loopgnn_ros."""
