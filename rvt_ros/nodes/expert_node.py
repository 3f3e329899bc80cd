"""expert_node: scripted demonstrations through ROS, with the policy's loop and observation rule.

On a /rvt/command with a task on /sim/episode: wait for a camera frame set stamped after the
executor's settled_stamp (the stamp of /cameras/<camera>/depth/image_raw, asking /cameras/capture
for one), rebuild the true state at exactly that stamp (/joint_states + /sim/object_poses +
/sim/object_joints share it, as camera_node pairs them) in a render-free mirror of the scene
(rvt_ros.sim.mirror.Mirror: the scene is a pure function of the episode's task, variation, seed),
and publish the expert's next keyframe on /rvt/action (schema keyframe_action, source "expert",
observation_stamp = the frame set's stamp). One keyframe per executor success; the plan is made
from the first observation's true state (rvt_ros.learning.episode.ExpertDecider). Ends on success
(/sim/episode), max_steps, /rvt/stop, an executor failure, or when the plan is exhausted.
/rvt/status (latched, schema policy_status) at each transition.

So demonstrations recorded through ROS look exactly like policy runs.

Parameters: camera ("front": whose frame stamps mark frame sets), max_steps (25), plus
rvt_ros.nodes.episode's views_timeout_s, executor_timeout_s, capture_service.
"""
from __future__ import annotations

import threading
from collections import OrderedDict

import numpy as np
from geometry_msgs.msg import PoseArray
from sensor_msgs.msg import Image, JointState

from rvt_ros.control import franka
from rvt_ros.learning.episode import ExpertDecider, Observation
from rvt_ros.nodes.camera_node import snapshot_from_msgs, stamp_ns
from rvt_ros.nodes.common import RELIABLE, RELIABLE_SHALLOW, run
from rvt_ros.nodes.episode import EpisodeNode, ObservationRejected
from rvt_ros.sim import tasks
from rvt_ros.sim.mirror import Mirror

_KEEP_STATES = 1024  # complete snapshots by stamp: ~8 s at sim_node's 120 Hz


class ExpertNode(EpisodeNode):
    source = "expert"

    def __init__(self):
        super().__init__("expert_node")
        self.declare_parameter("camera", "front")
        self.declare_parameter("max_steps", 25)
        p = lambda k: self.get_parameter(k).value  # noqa: E731
        self._max_steps = max(1, int(p("max_steps")))
        self.mirror = Mirror()
        self.state_lock = threading.Lock()
        self.partial: OrderedDict[int, dict] = OrderedDict()
        self.states: OrderedDict[int, object] = OrderedDict()
        for topic, kind, typ in (
            ("/joint_states", "joints", JointState),
            ("/sim/object_poses", "poses", PoseArray),
            ("/sim/object_joints", "objects", JointState),
        ):
            self.create_subscription(typ, topic, lambda m, k=kind: self.on_state(k, m), RELIABLE)
        camera = str(p("camera"))
        self.create_subscription(Image, f"/cameras/{camera}/depth/image_raw", self.on_frame, RELIABLE_SHALLOW,
                                 callback_group=self.obs_group)
        self.get_logger().info(f"expert ready: frame sets from camera {camera!r}, max_steps {self._max_steps}")
        self.publish_status()

    @property
    def max_steps(self) -> int:
        return self._max_steps

    def make_decider(self):
        ep = self.episode
        if ep is None:
            raise ValueError("no /sim/episode received yet: the expert needs a simulated task")
        tasks.get_task(ep["task"])  # raises ValueError for a task this code does not know
        return ExpertDecider()

    # ---- state by stamp --------------------------------------------------------------------------
    def on_state(self, kind: str, msg) -> None:
        key = stamp_ns(msg.header.stamp)
        with self.state_lock:
            entry = self.partial.setdefault(key, {})
            entry[kind] = msg
            if len(entry) == 3:
                del self.partial[key]
                self.states[key] = entry
                while len(self.states) > _KEEP_STATES:
                    self.states.popitem(last=False)
            while len(self.partial) > 64:
                self.partial.popitem(last=False)

    def on_frame(self, msg: Image) -> None:
        stamp = stamp_ns(msg.header.stamp)
        self.observation(stamp * 1e-9, lambda: self._build(stamp))

    def _build(self, key: int) -> Observation:
        with self.state_lock:
            entry = self.states.get(key)
            if entry is None:  # stamps survive a float round trip only to within a nanosecond or so
                near = [k for k in reversed(self.states) if abs(k - key) <= 1000]
                entry = self.states[near[0]] if near else None
        if entry is None:
            raise ObservationRejected(f"no complete sim state stamped {key * 1e-9:.4f} (is sim_node publishing?)")
        state = snapshot_from_msgs(entry["joints"], entry["poses"], entry["objects"])
        ep = self.episode
        try:
            self.mirror.ensure(ep["task"], ep["variation"], ep["seed"], ep.get("start_stamp", 0.0))
            self.mirror.scene.apply(state)
        except (ValueError, TypeError) as e:
            raise ObservationRejected(f"the state does not fit the episode's scene: {e}") from None
        scene = self.mirror.scene
        joints = state.joint_dict()
        fingers = np.array([joints.get(j, franka.FINGER_MAX_M) for j in franka.FINGER_JOINTS])
        return Observation(stamp=state.time_s, fingers_m=fingers, task_scene=scene.task,
                           object_state=scene.object_state())

    def close(self) -> None:
        self.mirror.close()


def main(args=None):
    run(ExpertNode, args)


if __name__ == "__main__":
    main()
