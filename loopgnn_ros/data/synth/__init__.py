"""synth package of loopgnn_ros."""
