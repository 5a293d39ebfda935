"""loopgnn_ros: visual loop closure detection through deep graph consensus, for ROS 2."""

__all__ = ["__version__"]

__version__ = "0.1.0"
