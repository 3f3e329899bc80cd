"""expert_node: scripted demonstrations through ROS, with the policy's loop and observation rule.

On a /rvt/command with a task on /sim/episode: wait for a camera frame set stamped after the
executor's settled_stamp (the stamp of /cameras/<camera>/depth/image_raw, asking /cameras/capture
for one), rebuild the true state at exactly that stamp (/joint_states + /sim/object_poses +
/sim/object_joints share it: rvt_ros.ros.nodes.sim_state pairs them) in a render-free mirror of the scene
(rvt_ros.sim.mirror.Mirror: the scene is a pure function of the episode's task, variation, seed),
and publish the expert's next keyframe on /rvt/action (schema keyframe_action, source "expert",
observation_stamp = the frame set's stamp). One keyframe per executor success; the plan is made
from the first observation's true state (rvt_ros.episode.deciders.ExpertDecider). Ends on success
(/sim/episode), max_steps, /rvt/stop, an executor failure, or when the plan is exhausted.
/rvt/status (latched, schema policy_status) at each transition.

So demonstrations recorded through ROS look exactly like policy runs.

Parameters: camera ("front": whose frame stamps mark frame sets), max_steps (25), plus
rvt_ros.ros.nodes.episode's views_timeout_s, executor_timeout_s, capture_service.
"""
from __future__ import annotations

import numpy as np
from sensor_msgs.msg import Image

from rvt_ros.core import franka, topics
from rvt_ros.core.limits import MAX_STEPS
from rvt_ros.episode.deciders import ExpertDecider
from rvt_ros.episode.loop import Observation
from rvt_ros.ros.common import run, stamp_ns
from rvt_ros.ros.nodes.episode import EpisodeNode, ObservationRejected
from rvt_ros.ros.nodes.sim_state import SimStateListener
from rvt_ros.ros.qos import RELIABLE_SHALLOW
from rvt_ros.sim import tasks
from rvt_ros.sim.mirror import Mirror

_KEEP_STATES = 1024  # complete snapshots by stamp: ~8 s at sim_node's 120 Hz


class ExpertNode(EpisodeNode):
    source = "expert"

    def __init__(self):
        super().__init__("expert_node")
        self.declare_parameter("camera", "front")
        self.declare_parameter("max_steps", MAX_STEPS)
        p = lambda k: self.get_parameter(k).value  # noqa: E731
        self._max_steps = max(1, int(p("max_steps")))
        self.mirror = Mirror()
        self.sim_state = SimStateListener(self, keep=_KEEP_STATES)
        camera = str(p("camera"))
        self.create_subscription(Image, topics.camera_topic(camera, "depth"), self.on_frame, RELIABLE_SHALLOW,
                                 callback_group=self.obs_group)
        self.get_logger().info(f"expert ready: frame sets from camera {camera!r}, max_steps {self._max_steps}")
        self.publish_status()
        self.autostart()

    @property
    def max_steps(self) -> int:
        return self._max_steps

    def make_decider(self):
        ep = self.episode
        if ep is None:
            raise ValueError("no /sim/episode received yet: the expert needs a simulated task")
        tasks.get_task(ep["task"])  # raises ValueError for a task this code does not know
        return ExpertDecider()

    def on_frame(self, msg: Image) -> None:
        stamp = stamp_ns(msg.header.stamp)
        self.observation(stamp * 1e-9, lambda: self._build(stamp))

    def _build(self, key: int) -> Observation:
        state = self.sim_state.at(key)
        if state is None:
            raise ObservationRejected(f"no complete sim state stamped {key * 1e-9:.4f} (is sim_node publishing?)")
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
