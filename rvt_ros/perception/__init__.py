"""Perception: depth back-projection, multi-camera fusion, the workspace cube and the RVT renderer."""
from rvt_ros.core.workspace import VIEWS, Workspace
from rvt_ros.perception.depth import depth_in_metres, depth_to_points
from rvt_ros.perception.fusion import FrameSetAssembler, fuse

__all__ = ["depth_in_metres", "depth_to_points", "FrameSetAssembler", "fuse", "OrthoRenderer", "VIEWS", "Workspace"]


def __getattr__(name):
    # The renderer needs torch (seconds to import); the sim, executor and generator never render.
    if name == "OrthoRenderer":
        from rvt_ros.perception.render import OrthoRenderer  # lazy: torch only for the renderer; nodes use perception without it

        return OrthoRenderer
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
