"""camera_node: simulated RGB-D cameras rendered in a mirror of the sim (rvt_ros.sim.mirror.Mirror).

It rebuilds the scene from /sim/episode, pairs /joint_states, /sim/object_poses and
/sim/object_joints by their (identical) stamp into one snapshot, and renders the newest complete
snapshot at rate_hz (on the node's clock: sim time under use_sim_time). Every image of a frame set
carries the snapshot's stamp. /cameras/capture (std_srvs/Trigger) answers at once and renders a
frame set of the first snapshot from after the request (or, when none comes within CAPTURE_WAIT_S,
of the newest one); `message` is the sim time it asked from (seconds, as text).

Per camera the four topics of rvt_ros.ros.nodes.camera_topics, and after each frame set
/cameras/status (its wait for a state after the request, rendering and publication, wall ms).

Parameters: cameras (list of names, or "a,b" text; default all of front, left_shoulder,
right_shoulder, wrist), width and height (int, 128), rate_hz (float, 5; 0 = only on capture),
robot_visual ("simple" | "full", simple: see rvt_ros.sim.panda.ROBOT_VISUALS), render_processes
(int, 1: how many processes render a frame set's cameras at once, rvt_ros.sim.mirror), use_sim_time.
"""
from __future__ import annotations

import time

from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from std_msgs.msg import String
from std_srvs.srv import Trigger

from rvt_ros.core import topics
from rvt_ros.ros.common import parse_json_msg, run
from rvt_ros.ros.diagnostics import OK, WARN, Diagnostics, Health, Rate
from rvt_ros.ros.nodes.camera_topics import CameraPublishers, declare_cameras
from rvt_ros.ros.nodes.sim_state import SimStateListener
from rvt_ros.ros.qos import LATCHED
from rvt_ros.sim.mirror import Mirror
from rvt_ros.sim.panda import ROBOT_VISUALS
from rvt_ros.sim.state import SceneState

#: Longest wait (wall s) of a capture request for a sim state from after the request.
CAPTURE_WAIT_S = 0.1

class CameraNode(Node):
    def __init__(self):
        super().__init__("camera_node")
        self.specs = declare_cameras(self)
        self.declare_parameter("rate_hz", 5.0)
        # The Panda's looks in the mirror (rvt_ros.sim.panda.ROBOT_VISUALS); in-process tools use the same default.
        self.declare_parameter("robot_visual", "simple")
        self.declare_parameter("render_processes", 1)

        visual = str(self.get_parameter("robot_visual").value)
        if visual not in ROBOT_VISUALS:
            self.get_logger().error(f"robot_visual {visual!r} not in {ROBOT_VISUALS}; using 'simple'")
            visual = "simple"
        processes = int(self.get_parameter("render_processes").value)
        if processes < 1:
            self.get_logger().error(f"render_processes {processes} is below 1; using 1")
            processes = 1
        self.mirror = Mirror(robot_visual=visual, processes=processes)
        self.last_rendered_ns: int | None = None
        self.episode: dict | None = None

        # asked for a frame set of a state from at least this sim time (s), until this monotonic deadline
        self.capture_after: float | None = None
        self.capture_deadline = 0.0
        self.capture_asked_wall = 0.0  # perf_counter of the request being answered
        self.create_subscription(String, topics.EPISODE, self.on_episode, LATCHED)
        self.sim_state = SimStateListener(self, on_state=self.on_state)
        self.frame_rate = Rate()
        self.rate_hz = float(self.get_parameter("rate_hz").value)
        self.diagnostics = Diagnostics(self, self.diagnose, "simulated RGB-D cameras")
        self.cameras = CameraPublishers(self, self.specs)
        self.create_service(Trigger, topics.CAMERA_CAPTURE, self.on_capture)
        # a capture that no new state answers (a paused sim) renders the newest state at its deadline
        self.create_timer(CAPTURE_WAIT_S / 2, self.on_capture_deadline, clock=Clock(clock_type=ClockType.STEADY_TIME))
        rate = float(self.get_parameter("rate_hz").value)
        if rate > 0:
            self.create_timer(1.0 / rate, self.on_timer)
        self.get_logger().info(
            f"cameras {[s.name for s in self.specs]} at {self.specs[0].width}x{self.specs[0].height}, {rate} Hz"
        )

    # --- inputs -------------------------------------------------------------------------------
    def on_episode(self, msg: String) -> None:
        ep = parse_json_msg(self.get_logger(), "sim_episode", msg, topics.EPISODE)
        if ep is None:
            return
        try:
            rebuilt = self.mirror.ensure(ep["task"], ep["variation"], ep["seed"], ep.get("start_stamp", 0.0))
        except ValueError as e:
            self.get_logger().error(f"cannot mirror /sim/episode: {e}")
            return
        self.episode = ep
        if rebuilt:
            self.sim_state.forget_before(self.mirror.start_s)
            self.get_logger().info(f"mirroring {ep['task']} variation {ep['variation']} seed {ep['seed']}")

    # --- rendering ----------------------------------------------------------------------------
    def capture(self, force: bool, asked_wall: float | None = None) -> SceneState | None:
        """Render and publish a frame set from the newest complete snapshot; returns it, or None.
        asked_wall: the perf_counter of the capture request it answers (None: the rate's frame set)."""
        state = self.sim_state.latest
        if state is None:
            return None
        key = int(round(state.time_s * 1e9))
        if not force and key == self.last_rendered_ns:
            return state  # nothing new since the last frame set (sim paused)
        if self.mirror.scene is None or state.time_s < self.mirror.start_s - 1e-9:
            return None
        start = time.perf_counter()
        try:
            frames = self.mirror.render(state, self.specs)
        except ValueError as e:  # the state does not fit the mirrored scene (mid-reset)
            self.get_logger().warning(f"skipping a frame set: {e}")
            return None
        self.cameras.publish(frames, state.time_s, render_ms=1e3 * (time.perf_counter() - start),
                             state_wait_ms=None if asked_wall is None else 1e3 * (start - asked_wall))
        self.last_rendered_ns = key
        self.frame_rate.tick()
        return state

    def diagnose(self) -> Health:
        """WARN while no scene is mirrored, or, streaming, when the newest frame set is older than
        twice the period (rendering falls behind)."""
        hz, age = self.frame_rate.rate_hz(), self.frame_rate.age_s()
        values = {"cameras": ",".join(s.name for s in self.specs), "size_px": f"{self.specs[0].width}x{self.specs[0].height}",
                  "rate_hz": self.rate_hz, "frame_sets_hz": hz, "frame_set_age_s": age}
        if self.mirror.scene is None:
            return Health(WARN, f"no scene mirrored yet (waiting for {topics.EPISODE})", values)
        if self.rate_hz > 0 and (age is None or age > 2.0 / self.rate_hz):
            return Health(WARN, "no frame set yet" if age is None else f"newest frame set {age:.2f} s old at {self.rate_hz:g} Hz", values)
        return Health(OK, f"{len(self.specs)} camera(s), {hz:.1f} frame sets/s", values)

    def on_timer(self) -> None:
        self.capture(force=False)

    def on_capture(self, request, response):
        # The asker wants a frame set from after its request (a settled arm, a new command): the
        # first state at least that new (they come at 120 Hz) is rendered by on_state.
        asked = self.get_clock().now().nanoseconds * 1e-9
        if self.mirror.scene is None or self.sim_state.latest is None:
            response.success, response.message = False, "no sim state or episode received yet"
            return response
        if self.capture_after is None:
            self.capture_after, self.capture_deadline = asked, time.monotonic() + CAPTURE_WAIT_S
            self.capture_asked_wall = time.perf_counter()
        response.success, response.message = True, f"{asked:.9f}"
        return response

    def on_state(self, time_s: float) -> None:
        if self.capture_after is not None and time_s >= self.capture_after:
            self.fulfil_capture()

    def on_capture_deadline(self) -> None:
        if self.capture_after is not None and time.monotonic() >= self.capture_deadline:
            self.fulfil_capture(last_try=True)

    def fulfil_capture(self, last_try: bool = False) -> None:
        """Render the asked-for frame set; a render that fails (mid-reset) is tried again with the
        next state until the deadline's last try."""
        if self.capture(force=True, asked_wall=self.capture_asked_wall) is not None or last_try:
            self.capture_after = None

    def close(self) -> None:
        self.mirror.close()


def main(args=None):
    run(CameraNode, args)


if __name__ == "__main__":
    main()
