"""baselines package of loopgnn_ros."""
