"""model package of loopgnn_ros."""
