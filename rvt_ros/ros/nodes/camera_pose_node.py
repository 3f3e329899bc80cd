"""camera_pose_node: /cameras/<name>/pose for real cameras, from a calibration.

Fixed cameras (parent panda_link0): the static extrinsic, published once, latched.
Wrist cameras (parent panda_hand): for every image of the camera (its header stamp, from
`stamp_topic`), the arm's joints at that stamp (interpolated in /joint_states), FK of panda_hand
(Pinocchio, rvt_ros.control.ik.PandaIK) times the hand-eye transform, published with the image's
stamp, so fusion pairs the image with the pose of the moment it was taken. An image newer than the
newest joint state waits for the next joint state (20 images at most); one the history cannot
cover (older than history_s, or in a gap) gets no pose and a warning.

Publishes PoseStamped panda_link0 <- <name>_optical_frame on `pose_topic` (LATCHED, as camera_node).
The maths is in rvt_ros.perception.calibration (no ROS).

Parameters:
- calibration_file: a calibration YAML (format: rvt_ros.perception.calibration); or, for one
  camera without a file: camera (name), parent ("panda_link0" | "panda_hand"), translation [x, y, z]
  (m), rotation_xyzw [x, y, z, w];
- cameras: the names to serve (default: all in the file);
- pose_topic ("/cameras/{name}/pose"), stamp_topic ("/cameras/{name}/depth/image_raw": fusion
  pairs poses with the depth image's stamp; subscribed best effort, so any driver QoS matches);
- joint_states_topic ("/joint_states"), joint_names (panda_joint1..7; set for prefixed drivers);
- max_gap_s (0.1: joint samples further apart are not interpolated), history_s (2.0: joint states kept),
  use_sim_time.
"""
from __future__ import annotations

import threading

import numpy as np
from geometry_msgs.msg import PoseStamped
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Image, JointState

from rvt_ros.core import franka, topics
from rvt_ros.core.transforms import pose_matrix
from rvt_ros.perception.calibration import CameraExtrinsic, JointHistory, load_calibration, wrist_camera_pose
from rvt_ros.ros.common import pose_stamped, run, stamp_to_sec
from rvt_ros.ros.diagnostics import ERROR, OK, WARN, Diagnostics, Health, Rate
from rvt_ros.ros.qos import LATCHED, reliable

_BEST_EFFORT = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5, reliability=ReliabilityPolicy.BEST_EFFORT)
#: /joint_states: every sample is interpolated between, so a busy node must queue rather than drop
#: them (200 = 1.7 s at 120 Hz).
_JOINTS = reliable(200)


class CameraPoseNode(Node):
    def __init__(self):
        super().__init__("camera_pose_node")
        for name, default in (
            ("calibration_file", ""), ("cameras", [""]), ("camera", ""), ("parent", franka.BASE_FRAME),
            ("translation", [0.0, 0.0, 0.0]), ("rotation_xyzw", [0.0, 0.0, 0.0, 1.0]),
            ("pose_topic", topics.camera_topic("{name}", "pose")), ("stamp_topic", topics.camera_topic("{name}", "depth")),
            ("joint_states_topic", topics.JOINT_STATES), ("joint_names", list(franka.ARM_JOINTS)),
            ("max_gap_s", 0.1), ("history_s", 2.0),
        ):
            self.declare_parameter(name, default)
        p = lambda k: self.get_parameter(k).value  # noqa: E731
        self.lock = threading.Lock()
        self.cams: dict[str, CameraExtrinsic] = {}
        self.error: str | None = None
        self.pose_rates: dict[str, Rate] = {}
        self.joints_rate = Rate()
        self.diagnostics = Diagnostics(self, self.diagnose, "camera poses")
        try:
            self.cams = self._calibration(p)
        except ValueError as e:
            self.error = f"no camera poses: {e}"
            self.get_logger().error(self.error)
            return
        self.joint_names = [str(j) for j in p("joint_names")]
        self.history = JointHistory(keep_s=float(p("history_s")), max_gap_s=float(p("max_gap_s")))
        self.pending: dict[str, list[float]] = {}
        self.pubs = {n: self.create_publisher(PoseStamped, str(p("pose_topic")).format(name=n), LATCHED) for n in self.cams}
        self.ik = None
        now = self.get_clock().now().nanoseconds * 1e-9
        for name, cam in self.cams.items():
            if cam.fixed:
                self.pubs[name].publish(pose_stamped(cam.matrix, now))
            else:
                if self.ik is None:
                    from rvt_ros.control.ik import PandaIK  # lazy: pinocchio only for a wrist camera

                    self.ik = PandaIK()
                self.pending[name] = []
                topic = str(p("stamp_topic")).format(name=name)
                self.create_subscription(Image, topic, lambda m, n=name: self.on_image(n, m), _BEST_EFFORT)
        if self.pending:
            self.create_subscription(JointState, str(p("joint_states_topic")), self.on_joints, _JOINTS)
        fixed = [n for n, c in self.cams.items() if c.fixed]
        self.get_logger().info(f"fixed cameras {fixed} (latched); wrist cameras {list(self.pending)} (FK at each image stamp)")

    def diagnose(self) -> Health:
        """ERROR without a calibration; WARN while a wrist camera waits for joint states or poses."""
        values = {"fixed": ",".join(n for n, c in self.cams.items() if c.fixed),
                  "wrist": ",".join(n for n, c in self.cams.items() if not c.fixed)}
        if self.error is not None:
            return Health(ERROR, self.error, values)
        waiting = []
        for name, cam in self.cams.items():
            if not cam.fixed:
                rate = self.pose_rates.get(name)
                values[f"{name}_poses_hz"] = rate.rate_hz() if rate is not None else 0.0
                if rate is None:
                    waiting.append(f"{name}: no pose yet")
        if any(not c.fixed for c in self.cams.values()):
            values["joint_states_age_s"] = self.joints_rate.age_s()
            if self.joints_rate.age_s() is None:
                waiting.insert(0, "no joint states yet")
        return Health(WARN, "; ".join(waiting), values) if waiting else Health(OK, f"{len(self.cams)} camera pose(s)", values)

    def _calibration(self, p) -> dict[str, CameraExtrinsic]:
        if p("calibration_file"):
            cams = load_calibration(p("calibration_file"))
        elif p("camera"):
            t, q = list(p("translation")), list(p("rotation_xyzw"))
            if len(t) != 3 or len(q) != 4 or not np.isclose(np.linalg.norm(q), 1.0, atol=1e-3):
                raise ValueError(f"translation {t} needs 3 numbers and rotation_xyzw {q} a unit quaternion")
            cams = {p("camera"): CameraExtrinsic(p("camera"), p("parent"), pose_matrix(t, q))}
        else:
            raise ValueError("set calibration_file:=PATH, or camera:=NAME with parent, translation, rotation_xyzw")
        wanted = [str(n) for n in p("cameras") if str(n)]
        missing = [n for n in wanted if n not in cams]
        if missing:
            raise ValueError(f"cameras {missing} are not in the calibration (it has {sorted(cams)})")
        return {n: cams[n] for n in (wanted or cams)}

    def on_joints(self, msg: JointState) -> None:
        names = list(msg.name)
        try:
            q = np.array([msg.position[names.index(j)] for j in self.joint_names], dtype=float)
        except (ValueError, IndexError):
            return  # a partial message (e.g. the gripper's) without the arm joints
        stamp = stamp_to_sec(msg.header.stamp)
        self.joints_rate.tick()
        with self.lock:
            self.history.add(stamp, q)
            for name in self.pending:
                self._resolve(name)

    def on_image(self, name: str, msg: Image) -> None:
        with self.lock:
            self.pending[name].append(stamp_to_sec(msg.header.stamp))
            self._resolve(name)

    def _resolve(self, name: str) -> None:
        """Publish the pose of every pending image whose stamp the joint history covers."""
        keep = []
        newest = self.history.newest_s
        for stamp in self.pending[name]:
            q = self.history.at(stamp)
            if q is not None:
                base_T_hand = self.ik.link_poses(q)[franka.HAND_FRAME]
                self.pubs[name].publish(pose_stamped(wrist_camera_pose(base_T_hand, self.cams[name].matrix), stamp))
                self.pose_rates.setdefault(name, Rate()).tick()
            elif newest is None or stamp > newest:
                keep.append(stamp)  # the arm's state at that moment has not arrived yet
            else:
                self.get_logger().warning(
                    f"{name}: no joint states around the image at {stamp:.3f} (history {self.history.stamps[0]:.3f}.."
                    f"{newest:.3f}, gaps over {self.history.max_gap_s} s are not interpolated); no pose for it",
                    throttle_duration_sec=5.0)
        self.pending[name] = keep[-20:]


def main(args=None):
    run(CameraPoseNode, args)


if __name__ == "__main__":
    main()
