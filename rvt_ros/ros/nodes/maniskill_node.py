"""maniskill_node: a ManiSkill3 task (rvt_ros.sim.maniskill.ManiSkillWorld) behind the topics of the
pybullet world: sim_node's and camera_node's in one node, so fusion, policy, executor and recorder
run unchanged.

Control steps at CONTROL_HZ (100 Hz of sim time), no faster than real time (times
real_time_factor <= 1); each publishes /clock, /joint_states and /sim/object_poses (the task's props,
in /sim/episode's bodies order); /sim/object_joints stays empty (no prop has joints). It emulates the
joint_trajectory_controller topics like sim_node (rvt_ros.ros.nodes.world_topics). Cameras render
in the physics thread between two steps, so a frame set shows exactly the state of its stamp and
sim time waits while they render (about 40 ms a camera): at rate_hz of sim time, or on
/cameras/capture (std_srvs/Trigger, answered at once, `message` the sim time asked from; the
frame set follows at the next step), each frame set followed by /cameras/status. /sim/episode (latched) carries the task's command and
ManiSkill's verdict (`success`, from info["success"], checked every step). /sim/reset rebuilds the
scene from the task and seed parameters.

Parameters: task (str, pick_cube: a key of rvt_ros.sim.maniskill.TASKS), variation (int, 0: the
only one), seed (int, 0) - read again by /sim/reset; cameras, width, height
(rvt_ros.ros.nodes.camera_topics); rate_hz (float, 0: only on capture); real_time_factor (float
in (0, 1], 1.0).

Runs in the ManiSkill environment (`make install-maniskill`; a profile names it with
`environment: maniskill`).
"""
from __future__ import annotations

import threading
import time

import rclpy
from rclpy.node import Node
from std_srvs.srv import Trigger

from rvt_ros.core import topics
from rvt_ros.ros.common import run
from rvt_ros.ros.diagnostics import OK, WARN, Counter, Diagnostics, Health, Rate
from rvt_ros.ros.nodes.camera_topics import CameraPublishers, declare_cameras
from rvt_ros.ros.nodes.world_topics import ControllerTopics, Pacer, StateTopics
from rvt_ros.sim.maniskill import CONTROL_HZ, TASKS, ManiSkillWorld


class ManiSkillNode(Node):
    def __init__(self):
        super().__init__("maniskill_node")
        self.declare_parameter("task", "pick_cube")
        self.declare_parameter("variation", 0)  # sim_node's parameter: ManiSkill's tasks have one, 0
        self.declare_parameter("seed", 0)
        self.specs = declare_cameras(self)
        self.declare_parameter("rate_hz", 0.0)
        self.declare_parameter("real_time_factor", 1.0)
        p = self.get_parameter
        self.rtf = float(p("real_time_factor").value)
        if not 0 < self.rtf <= 1.0:
            self.get_logger().error(f"real_time_factor {self.rtf} not in (0, 1]; using 1.0")
            self.rtf = 1.0
        self.rate_hz = max(0.0, float(p("rate_hz").value))
        task, seed = str(p("task").value), int(p("seed").value)
        if task not in TASKS:
            self.get_logger().error(f"unknown task {task!r} (known: {list(TASKS)}); building pick_cube instead")
            task = "pick_cube"
        self.lock = threading.Lock()
        self.world = ManiSkillWorld(task, seed, [s.name for s in self.specs], self.specs[0].width, self.specs[0].height)
        self.success = self.world.success()

        self.topics = StateTopics(self)
        self.cameras = CameraPublishers(self, self.specs)
        self.counts = Counter()
        self.controllers = ControllerTopics(self, self.world, self.lock, self.counts)
        self.create_service(Trigger, topics.SIM_RESET, self.on_reset)
        self.create_service(Trigger, topics.CAMERA_CAPTURE, self.on_capture)
        self.capture_asked: float | None = None  # perf_counter of a capture request not yet rendered
        self.next_frame_s = 0.0
        self.frame_rate = Rate()
        self.diagnostics = Diagnostics(self, self.diagnose, "ManiSkill3 physics and cameras")
        self.publish_episode()

        self.running = True
        self.thread = threading.Thread(target=self.loop, name="physics", daemon=True)
        self.thread.start()
        self.get_logger().info(f"ManiSkill ready: {task} ({self.world.task.env_id}) seed {seed}: '{self.world.task.description}'")

    # --- physics loop -------------------------------------------------------------------------
    def loop(self) -> None:
        pacer = Pacer(1.0 / CONTROL_HZ / self.rtf)
        while self.running:
            with self.lock:
                self.world.step()
                snap = self.world.snapshot()
                success = self.world.success()
                frames = None
                due = self.rate_hz > 0 and snap.time_s >= self.next_frame_s
                if self.capture_asked is not None or due:
                    start = time.perf_counter()
                    frames = self.world.frames()
                    render_ms = 1e3 * (time.perf_counter() - start)
                    state_wait_ms = None if self.capture_asked is None else 1e3 * (start - self.capture_asked)
                    self.capture_asked = None
                    if due:
                        self.next_frame_s = snap.time_s + 1.0 / self.rate_hz
            try:
                self.topics.state(snap)
                if frames is not None:
                    self.cameras.publish(frames, snap.time_s, render_ms, state_wait_ms)
                    self.frame_rate.tick()
                if success != self.success:
                    self.success = success
                    self.publish_episode()
            except Exception:  # the context is going down (SIGINT): stop quietly
                if not rclpy.ok():
                    break
                raise
            pacer.wait()

    def publish_episode(self) -> None:
        with self.lock:
            msg = self.world.episode(self.success)
        self.topics.episode(msg)

    def diagnose(self) -> Health:
        """WARN when the state topics come at under 80 % of their rate (physics or rendering slower than asked)."""
        expected = CONTROL_HZ * self.rtf
        rate = self.topics.rate.rate_hz()
        values = {"task": self.world.task_name, "env_id": self.world.task.env_id, "seed": self.world.seed,
                  "success": self.success, "state_hz": rate, "state_hz_expected": expected,
                  "frame_sets_hz": self.frame_rate.rate_hz(), **self.counts.snapshot()}
        message = f"{self.world.task_name} seed {self.world.seed}" + (", succeeded" if self.success else "")
        if rate < 0.8 * expected:
            return Health(WARN, f"state at {rate:.0f} Hz of {expected:.0f}; {message}", values)
        return Health(OK, message, values)

    # --- services -----------------------------------------------------------------------------
    def on_capture(self, request, response):
        with self.lock:
            if self.capture_asked is None:
                self.capture_asked = time.perf_counter()
            asked = self.world.time_s
        response.success, response.message = True, f"{asked:.9f}"
        return response

    def on_reset(self, request, response):
        task, seed = str(self.get_parameter("task").value), int(self.get_parameter("seed").value)
        variation = int(self.get_parameter("variation").value)
        if task not in TASKS or variation != 0:
            response.success, response.message = False, f"no scene {task!r} variation {variation}: the tasks are {list(TASKS)}, variation 0"
            self.get_logger().error(f"reset refused: {response.message}")
            return response
        with self.lock:
            self.world.reset(task, seed)
            self.success = self.world.success()
            self.topics.episode(self.world.episode(self.success))
        d = self.world.task.description
        self.get_logger().info(f"reset: {task} seed {seed}: '{d}'")
        response.success, response.message = True, f"{task} 0 {seed}: {d}"
        return response

    def close(self) -> None:
        self.running = False
        if self.thread.is_alive():
            self.thread.join(timeout=5)
        self.world.close()


def main(args=None):
    run(ManiSkillNode, args)


if __name__ == "__main__":
    main()
