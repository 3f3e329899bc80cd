"""sim_node: the pybullet world (rvt_ros.sim.world.World) on ROS.

Physics runs in its own thread at 240 Hz, no faster than real time (times real_time_factor <= 1).
Every `steps_per_publish` steps it publishes /clock, /joint_states, /sim/object_poses and
/sim/object_joints with one identical stamp. It emulates the joint_trajectory_controller topics of
panda_arm_controller and panda_hand_controller; /sim/reset rebuilds the scene from the task,
variation and seed parameters; /sim/episode (latched JSON) says what is built.
Rejected trajectories are logged and reported on /sim/controller_events (std_msgs/String).

Parameters: task (str, stack_blocks), variation (int, 0), seed (int, 0) - read again by
/sim/reset; gui (bool, false); steps_per_publish (int, 2: state at 120 Hz of sim time);
real_time_factor (float in (0, 1], 1.0); success_check_hz (float, 10); grip_force_n (float,
70 = franka.GRIP_FORCE_N, the hand controller's force limit per finger).
"""
from __future__ import annotations

import threading

import rclpy
from rclpy.node import Node
from std_srvs.srv import Trigger

from rvt_ros.core import topics
from rvt_ros.core.franka import GRIP_FORCE_N
from rvt_ros.ros.common import run
from rvt_ros.ros.diagnostics import OK, WARN, Counter, Diagnostics, Health
from rvt_ros.ros.nodes.world_topics import ControllerTopics, Pacer, StateTopics
from rvt_ros.sim.world import PHYSICS_HZ, World


class SimNode(Node):
    def __init__(self):
        super().__init__("sim_node")
        self.declare_parameter("task", "stack_blocks")
        self.declare_parameter("variation", 0)
        self.declare_parameter("seed", 0)
        self.declare_parameter("gui", False)
        # 240 Hz physics / 2 = state topics and /clock at 120 Hz.
        self.declare_parameter("steps_per_publish", 2)
        # <= 1: the sim never runs faster than real time; < 1 runs it slower on a loaded machine.
        self.declare_parameter("real_time_factor", 1.0)
        self.declare_parameter("success_check_hz", 10.0)
        # The hand controller's grip force limit per finger, N (at most the Franka Hand's 70 N).
        self.declare_parameter("grip_force_n", float(GRIP_FORCE_N))

        p = self.get_parameter
        self.steps_per_publish = max(1, int(p("steps_per_publish").value))
        self.rtf = float(p("real_time_factor").value)
        if not 0 < self.rtf <= 1.0:
            self.get_logger().warning(f"real_time_factor {self.rtf} not in (0, 1]; using 1.0")
            self.rtf = 1.0
        self.success_every = max(1, round(PHYSICS_HZ / self.steps_per_publish / float(p("success_check_hz").value)))

        self.lock = threading.Lock()
        scene_args = (p("task").value, int(p("variation").value), int(p("seed").value))
        gui, grip = bool(p("gui").value), float(p("grip_force_n").value)
        if not 0 < grip <= GRIP_FORCE_N:
            self.get_logger().error(f"grip_force_n {grip} N not in (0, {GRIP_FORCE_N}]; using {GRIP_FORCE_N}")
            grip = GRIP_FORCE_N
        try:
            # The GUI shows the detailed meshes; headless, nothing renders here, so load the light ones.
            self.world = World(*scene_args, gui=gui, grip_force_n=grip, robot_visual="full" if gui else "simple")
        except RuntimeError as e:  # no display for gui:=true: run headless rather than not at all
            self.get_logger().error(f"{e}; running without the GUI")
            gui = False
            self.world = World(*scene_args, gui=False, grip_force_n=grip)
        except ValueError as e:  # unknown task/variation: stay up with the default scene
            self.get_logger().error(f"cannot build {scene_args}: {e}; building stack_blocks 0 0 instead")
            self.world = World("stack_blocks", 0, 0, gui=gui, grip_force_n=grip)
        self.success = self.world.scene.success()

        self.topics = StateTopics(self)
        self.counts = Counter()
        self.controllers = ControllerTopics(self, self.world, self.lock, self.counts)
        self.create_service(Trigger, topics.SIM_RESET, self.on_reset)
        self.diagnostics = Diagnostics(self, self.diagnose, "physics")
        self.publish_episode()

        self.running = True
        self.thread = threading.Thread(target=self.loop, name="physics", daemon=True)
        self.thread.start()
        s = self.world.scene.task
        self.get_logger().info(f"sim ready: {s.task} variation {s.variation} seed {s.seed}: '{s.description}'")

    # --- physics loop -------------------------------------------------------------------------
    def loop(self) -> None:
        pacer = Pacer(self.steps_per_publish / PHYSICS_HZ / self.rtf)
        k = 0
        while self.running:
            with self.lock:
                self.world.step(self.steps_per_publish)
                snap = self.world.snapshot()
                check = k % self.success_every == 0
                success = self.world.scene.success() if check else self.success
            try:
                self.topics.state(snap)
                if success != self.success:
                    self.success = success
                    self.publish_episode()
            except Exception:  # the context is going down (SIGINT): stop quietly
                if not rclpy.ok():
                    break
                raise
            k += 1
            pacer.wait()

    def publish_episode(self) -> None:
        with self.lock:
            msg = self.world.episode(self.success)
        self.topics.episode(msg)

    def diagnose(self) -> Health:
        """WARN when the state topics come at under 80 % of their rate (physics slower than asked)."""
        s = self.world.scene.task
        expected = PHYSICS_HZ / self.steps_per_publish * self.rtf
        rate = self.topics.rate.rate_hz()
        values = {"task": s.task, "variation": s.variation, "seed": s.seed, "success": self.success,
                  "state_hz": rate, "state_hz_expected": expected, **self.counts.snapshot()}
        message = f"{s.task} v{s.variation} seed {s.seed}" + (", succeeded" if self.success else "")
        if rate < 0.8 * expected:
            return Health(WARN, f"state at {rate:.0f} Hz of {expected:.0f} (physics slower than real time x {self.rtf:g}); {message}", values)
        return Health(OK, message, values)

    # --- services -----------------------------------------------------------------------------
    def on_reset(self, request, response):
        p = self.get_parameter
        task, variation, seed = p("task").value, int(p("variation").value), int(p("seed").value)
        try:
            with self.lock:
                self.world.reset(task, variation, seed)
                self.success = self.world.scene.success()
                # Sent before the physics thread can publish any state of the new scene, so
                # subscribers (the camera mirror) learn of the new scene first.
                self.topics.episode(self.world.episode(self.success))
        except ValueError as e:
            self.get_logger().error(f"reset refused: {e}")
            response.success, response.message = False, str(e)
            return response
        d = self.world.scene.task.description
        self.get_logger().info(f"reset: {task} variation {variation} seed {seed}: '{d}'")
        response.success, response.message = True, f"{task} {variation} {seed}: {d}"
        return response

    def close(self) -> None:
        self.running = False
        if self.thread.is_alive():
            self.thread.join(timeout=5)
        self.world.close()


def main(args=None):
    run(SimNode, args)


if __name__ == "__main__":
    main()
