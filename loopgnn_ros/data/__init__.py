"""data package of loopgnn_ros."""
