"""The topic and service names of the node graph (docs/architecture.md, "Node graph"), written once.
Per-camera topics are camera_topic(name, kind)."""
from __future__ import annotations

CLOCK = "/clock"
JOINT_STATES = "/joint_states"
ARM_TRAJECTORY = "/panda_arm_controller/joint_trajectory"
HAND_TRAJECTORY = "/panda_hand_controller/joint_trajectory"
CAMERA_CAPTURE = "/cameras/capture"  # service: render one frame set now
CAMERA_STATUS = "/cameras/status"  # each frame set's wait, rendering and publication
# the simulator
EPISODE = "/sim/episode"
OBJECT_POSES = "/sim/object_poses"
OBJECT_JOINTS = "/sim/object_joints"
CONTROLLER_EVENTS = "/sim/controller_events"
SIM_RESET = "/sim/reset"  # service
# perception
POINTS = "/rvt/points"
VIRTUAL_VIEWS = "/rvt/virtual_views"
VIRTUAL_VIEWS_CONFIG = "/rvt/virtual_views/config"
VIRTUAL_VIEWS_RGB = "/rvt/virtual_views/rgb"
FUSION_STATUS = "/fusion/status"
# the policy
COMMAND = "/rvt/command"
ACTION = "/rvt/action"
POLICY_STATUS = "/rvt/status"
TARGET_POSE = "/rvt/target_pose"
HEATMAPS = "/rvt/heatmaps"
POLICY_STOP = "/rvt/stop"  # service
# the executor
EXECUTOR_STATUS = "/executor/status"
PLANNED_PATH = "/executor/planned_path"
EXECUTOR_STOP = "/executor/stop"  # service
# the recorder
RECORDER_STATUS = "/recorder/status"
# every node
DIAGNOSTICS = "/diagnostics"

CAMERA_KINDS = ("color", "depth", "camera_info", "pose")
_CAMERA_SUFFIX = {"color": "color/image_raw", "depth": "depth/image_raw"}


def camera_topic(name: str, kind: str) -> str:
    """kind color | depth | camera_info | pose -> /cameras/<name>/color/image_raw, .../depth/image_raw,
    .../camera_info, .../pose."""
    if kind not in CAMERA_KINDS:
        raise ValueError(f"camera topic kind {kind!r} is not one of {CAMERA_KINDS}")
    return f"/cameras/{name}/{_CAMERA_SUFFIX.get(kind, kind)}"


def parse_camera_topic(topic: str) -> tuple[str, str] | None:
    """The inverse of camera_topic: '/cameras/front/depth/image_raw' -> ('front', 'depth'); None for
    any other topic."""
    parts = topic.split("/")
    if len(parts) < 4 or parts[0] or parts[1] != "cameras":
        return None
    rest = "/".join(parts[3:])
    kind = next((k for k in CAMERA_KINDS if _CAMERA_SUFFIX.get(k, k) == rest), None)
    return (parts[2], kind) if kind else None


def cameras_in(names) -> list[str]:
    """The sorted camera names that have a depth image topic among `names` (a bag's topics)."""
    return sorted({p[0] for p in map(parse_camera_topic, names) if p and p[1] == "depth"})
