"""commands package of loopgnn_ros."""
