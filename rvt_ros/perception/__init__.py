"""Perception: depth back-projection, multi-camera fusion, the workspace cube and the RVT renderer."""
from rvt_ros.perception.depth import depth_in_metres, depth_to_points

__all__ = ["depth_in_metres", "depth_to_points"]
