"""Perception: depth back-projection, multi-camera fusion, the workspace cube and the RVT renderer."""
from rvt_ros.perception.depth import depth_in_metres, depth_to_points
from rvt_ros.perception.fusion import FrameSetAssembler, fuse
from rvt_ros.perception.render import OrthoRenderer
from rvt_ros.perception.workspace import VIEWS, Workspace

__all__ = ["depth_in_metres", "depth_to_points", "FrameSetAssembler", "fuse", "OrthoRenderer", "VIEWS", "Workspace"]
