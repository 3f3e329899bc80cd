"""rvt_ros: RVT, the Robotic View Transformer, as a ROS 2 Jazzy manipulation stack."""
__version__ = "0.1.0"
