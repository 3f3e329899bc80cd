"""policy_node: the RVT policy server. One keyframe per step, with the episode loop shared with
in-process evaluation (rvt_ros.episode.loop.EpisodeLoop via rvt_ros.ros.nodes.episode).

On a /rvt/command (std_msgs/String): wait for /rvt/virtual_views stamped after the executor's
settled_stamp (asking /cameras/capture for a fresh frame set), act, publish /rvt/action (schema
keyframe_action), /rvt/target_pose (PoseStamped, panda_link0) and /rvt/heatmaps (Image 32FC1: the
5 per-view translation probability maps, each scaled to max 1, stacked vertically like the views),
wait for the executor, repeat. Ends at max_steps keyframes, on /rvt/stop (Trigger), on
success on /sim/episode, on an executor failure or a timeout. /rvt/status (latched, schema
policy_status) at each transition.

Subscribes /rvt/command, /rvt/virtual_views (32FC7) + /rvt/virtual_views/config (latched; views
whose renderer config differs from the checkpoint's are refused with the differences),
/joint_states (finger positions for proprio), /executor/status, /sim/episode.

Parameters: checkpoint ("" = the shipped one, found as rvt_ros.policy.shipped says: $RVT_ROS_CHECKPOINT,
the installed package, the source tree; a folder; "none" = no checkpoint), allow_untrained (false;
true: with no checkpoint, a random cpu-preset model for interface tests), precision ("" = the
checkpoint's, fp32 without one; "fp32", "bf16", or "auto": bf16 where the CPU runs it natively),
torch_threads (0 = torch's default, one per core), realtime_priority (0 = off; 1-99: each decision,
and the model's worker threads, under SCHED_FIFO at that priority where the OS allows it, as
ros2_control's controller_manager runs its loop; where it does not, a warning and the normal
scheduler; rvt_ros.core.realtime), test_time_shifts (0 = the checkpoint's: copies of
the scene per decision, policy.shift_ensemble),
max_steps (0 = the checkpoint's: keyframes per episode at most; a larger value is capped at it, whose
proprio encodes the step; `rvt-ros eval --max-steps` is the same cap),
refuse_ungrounded (true: a command that matches nothing the checkpoint was trained on, or names an
object the scene lacks, is refused with the reason on /rvt/status; rvt_ros.policy.grounding),
nearest_trained_command (true: the model gets the nearest trained command with the command's slot
words in its place, /rvt/status "acted_on"; rvt_ros.policy.grounding),
plus rvt_ros.ros.nodes.episode's views_timeout_s, executor_timeout_s, capture_service, and autostart
(ros.nodes.managed). A managed node: configure loads, checks and warms up the model; activate takes
commands; deactivate ends a running episode; cleanup frees the model. A missing or bad checkpoint
fails configure: the node stays up, unconfigured, in state "error", refusing every command.
"""
from __future__ import annotations

import json

import numpy as np
import torch
from geometry_msgs.msg import PoseStamped
from sensor_msgs.msg import Image
from std_msgs.msg import String

from rvt_ros.core import realtime, topics
from rvt_ros.core.franka import BASE_FRAME
from rvt_ros.core.images import decode_image
from rvt_ros.core.limits import MAX_STEPS
from rvt_ros.core.transforms import pose_matrix
from rvt_ros.episode.deciders import AgentDecider
from rvt_ros.episode.loop import Observation
from rvt_ros.perception.render import config_differences, unstack_views
from rvt_ros.policy.agent import Agent
from rvt_ros.policy.grounding import Grounding, SceneObjects, checkpoint_grounding
from rvt_ros.policy.shipped import CHECKPOINT_ENV, resolve_checkpoint
from rvt_ros.ros.common import numpy_to_image, pose_stamped, run, sec_to_stamp, stamp_to_sec
from rvt_ros.ros.nodes.episode import EpisodeNode, ObservationRejected
from rvt_ros.ros.nodes.managed import FAILURE
from rvt_ros.ros.qos import LATCHED, RELIABLE_SHALLOW


def heatmap_mosaic(heatmaps: torch.Tensor) -> np.ndarray:
    """(V, S, S) logits -> (V*S, S) float32: per-view softmax probabilities scaled to max 1."""
    V, S, _ = heatmaps.shape
    p = torch.softmax(heatmaps.float().reshape(V, -1), -1)
    p = p / p.max(-1, keepdim=True).values.clamp_min(1e-12)
    return p.reshape(V * S, S).cpu().numpy()


class PolicyNode(EpisodeNode):
    source = "policy"

    def __init__(self):
        super().__init__("policy_node")
        self.declare_parameter("checkpoint", "")
        self.declare_parameter("allow_untrained", False)
        self.declare_parameter("precision", "")
        self.declare_parameter("torch_threads", 0)
        self.declare_parameter("realtime_priority", 0)
        self.declare_parameter("test_time_shifts", 0)
        self.declare_parameter("max_steps", 0)
        self.declare_parameter("refuse_ungrounded", True)
        self.declare_parameter("nearest_trained_command", True)
        p = lambda k: self.get_parameter(k).value  # noqa: E731
        self.max_steps_asked = int(p("max_steps"))
        self.realtime_priority = self._realtime_priority(int(p("realtime_priority")))
        if int(p("torch_threads")) > 0:
            torch.set_num_threads(int(p("torch_threads")))
        self.agent = None
        self.grounding: Grounding | None = None
        self.ckpt_name = str(p("checkpoint"))  # what was asked for, until it loads
        self.views_config: dict | None = None
        self.views_config_problem: str | None = "no /rvt/virtual_views/config received yet"
        self.views_config_text: str | None = None
        self.pub_target = self.create_publisher(PoseStamped, topics.TARGET_POSE, RELIABLE_SHALLOW)
        self.pub_heatmaps = self.create_publisher(Image, topics.HEATMAPS, RELIABLE_SHALLOW)
        self.create_subscription(String, topics.VIRTUAL_VIEWS_CONFIG, self.on_views_config, LATCHED, callback_group=self.obs_group)
        self.create_subscription(Image, topics.VIRTUAL_VIEWS, self.on_views, RELIABLE_SHALLOW, callback_group=self.obs_group)
        self.publish_status()
        self.autostart()

    def on_configure(self, state):
        """Load the checkpoint (or the untrained model), check it and warm it up. A failure leaves
        the node unconfigured, in state "error" with the reason."""
        p = lambda k: self.get_parameter(k).value  # noqa: E731
        self.error = None
        self.ckpt_name = str(p("checkpoint"))
        try:
            checkpoint, found = resolve_checkpoint(self.ckpt_name)
            if checkpoint is None and not p("allow_untrained"):
                raise ValueError(f"no checkpoint ({found}): set checkpoint:=DIR or ${CHECKPOINT_ENV} "
                                 "(or checkpoint:=none allow_untrained:=true for interface tests)")
            shifts = int(p("test_time_shifts")) or None  # the parameter's 0 is "the checkpoint's", None from here on
            self.agent = Agent.load(checkpoint, str(p("precision")) or None, shifts)  # "" is the checkpoint's, None from here on
            self.ckpt_name = str(checkpoint) if checkpoint else "untrained"
            self.get_logger().info(f"checkpoint: {self.ckpt_name} ({found})")
            self.expected_config = self.agent.renderer.to_config()
            c = self.agent.model.config
            self.view_shape = (c.num_views * c.image_size, c.image_size, c.in_channels)
        except Exception as e:  # noqa: BLE001 - any load failure: stay up, never act
            self.error = f"cannot load the policy: {type(e).__name__}: {e}"
            self.get_logger().error(self.error)
            self.agent = None
            return FAILURE
        self._warm_up()  # first: nothing before it may run a parallel operator (see _warm_up)
        self.refuse_ungrounded, self.nearest_trained_command = bool(p("refuse_ungrounded")), bool(p("nearest_trained_command"))
        self.grounding = self._make_grounding(checkpoint) if self.refuse_ungrounded or self.nearest_trained_command else None
        if self.views_config_text is not None:
            self._check_views_config()
        self.get_logger().info(f"policy ready: {self.ckpt_name}, max_steps {self.max_steps}, {self.agent.precision}, "
                               f"{len(self.agent.shift_moves)} shifted copies per decision")
        return super().on_configure(state)

    def _make_grounding(self, checkpoint) -> Grounding | None:
        """The command check of the checkpoint's language record (rvt_ros.policy.grounding), if it has one."""
        grounding = checkpoint_grounding(self.agent) if checkpoint else None
        if grounding is None:
            self.get_logger().warning("no language record in the checkpoint (rvt-ros eval grounding --add-record makes one): "
                                      "commands are not checked against what it was trained on")
            return None
        self.get_logger().info(f"commands checked against {len(grounding.wordings)} trained wordings "
                               f"(similarity >= {grounding.min_similarity:.2f}) and the scene's objects")
        return grounding

    def interpret(self, text: str) -> tuple[str | None, str]:
        if self.grounding is None:
            return None, text
        return self.grounding.interpret(text, SceneObjects.from_episode(self.episode), self.refuse_ungrounded, self.nearest_trained_command)

    def on_cleanup(self, state):
        """Free the model; configure loads it again."""
        self.agent = None
        self.grounding = None
        return super().on_cleanup(state)

    def _realtime_priority(self, asked: int) -> int | None:
        """The SCHED_FIFO priority decisions run at, or None (0 asked, or the OS refuses: logged)."""
        if asked == 0:
            return None
        refused = realtime.fifo_allowed(asked)
        if refused is not None:
            self.get_logger().warning(f"realtime_priority {asked}: {refused}; deciding under the normal scheduler")
            return None
        return asked

    def _warm_up(self) -> None:
        """One forward on empty views: the first real decision then pays no lazy initialization. Under
        realtime_priority it runs under SCHED_FIFO, so torch's worker threads, made by its first
        parallel operator, inherit the policy."""
        c = self.agent.model.config
        views = torch.zeros(c.num_views, c.in_channels, c.image_size, c.image_size)
        with self.deciding():
            self.agent.act_views(views, "warm up", np.array([1.0, 0.04, 0.04, 1.0], dtype=np.float32))
        self.agent.last_output = None
        if self.realtime_priority is not None:
            workers = realtime.fifo_threads()
            if workers == 0 and torch.get_num_threads() > 1:
                self.get_logger().warning("realtime_priority: torch's worker threads were made before the warm-up and "
                                          "stay under the normal scheduler; only the deciding thread is real-time")
            self.get_logger().info(f"decisions under SCHED_FIFO {self.realtime_priority} ({workers} worker thread(s) with it)")

    def deciding(self):
        return realtime.fifo(self.realtime_priority)

    @property
    def max_steps(self) -> int:
        cap = int(self.agent.max_steps) if self.agent is not None else MAX_STEPS
        return min(self.max_steps_asked, cap) if self.max_steps_asked > 0 else cap

    def checkpoint_name(self) -> str:
        return self.ckpt_name

    def decider_timings(self) -> dict[str, float]:
        return dict(self.agent.last_timings) if self.agent is not None else {}

    def inference(self) -> dict:
        if self.agent is None:
            return super().inference()
        return {"precision": self.agent.precision, "cpu_capability": torch.backends.cpu.get_cpu_capability(),
                "torch_threads": torch.get_num_threads(), "realtime_priority": self.realtime_priority}

    def make_decider(self):
        return AgentDecider(self.agent)

    # ---- views -------------------------------------------------------------------------------------
    def on_views_config(self, msg: String) -> None:
        self.views_config_text = msg.data  # kept: a latched config can come before configure
        if self.agent is not None:
            self._check_views_config()

    def _check_views_config(self) -> None:
        try:
            config = json.loads(self.views_config_text)
            if not isinstance(config, dict):
                raise ValueError("not a JSON object")
        except ValueError as e:
            self.views_config, self.views_config_problem = None, f"{topics.VIRTUAL_VIEWS_CONFIG} is not a JSON object: {e}"
        else:
            diffs = config_differences(self.expected_config, config)
            self.views_config = config
            self.views_config_problem = (
                f"the views' renderer config differs from the checkpoint's: {'; '.join(diffs)}" if diffs else None
            )
        if self.views_config_problem:
            self.get_logger().error(f"refusing /rvt/virtual_views: {self.views_config_problem}")
            self.publish_status(reason=f"views refused: {self.views_config_problem}")

    def on_views(self, msg: Image) -> None:
        stamp = stamp_to_sec(msg.header.stamp)
        with self.lock:
            loop = self.loop
            if loop is None or not loop.accepts(stamp) or self.agent is None:
                self.frame_set_unused(stamp)
                return
            if self.views_config_problem is not None:
                loop.fail(f"views refused: {self.views_config_problem}", self.now_s())
                self.waiter.cancel()
                self.publish_status()
                return
        self.observation(stamp, lambda: self._build(msg, stamp))

    def _build(self, msg: Image, stamp: float) -> Observation:
        if msg.encoding != f"32FC{self.view_shape[2]}":
            raise ObservationRejected(f"encoding {msg.encoding!r}, need 32FC{self.view_shape[2]}")
        try:
            image = decode_image(msg)
        except ValueError as e:
            raise ObservationRejected(str(e)) from None
        if image.shape != self.view_shape:
            raise ObservationRejected(f"views image is {image.shape}, the checkpoint needs {self.view_shape}")
        if not np.all(np.isfinite(image)):
            raise ObservationRejected("views contain NaN or infinite values")
        views = unstack_views(image, num_views=self.view_shape[0] // self.view_shape[1])
        return Observation(stamp=stamp, fingers_m=np.asarray(self.fingers_m, dtype=float), views=views)

    def published(self, action: dict, obs: Observation) -> None:
        self.pub_target.publish(pose_stamped(pose_matrix(action["position"], action["quaternion"]), action["stamp"]))
        out = self.agent.last_output
        if out is not None:
            self.pub_heatmaps.publish(numpy_to_image(heatmap_mosaic(out.heatmaps[0]), "32FC1", sec_to_stamp(obs.stamp), BASE_FRAME))
        lat = self.last_latency_s
        rec = self.loop.records[-1]
        self.get_logger().info(
            f"step {action['step']}: action {action['id']} from views at {obs.stamp:.3f}; decide {rec.decision_latency_s * 1e3:.0f} ms"
            + (f", settled -> published {lat * 1e3:.0f} ms" if lat is not None else "")
        )


def main(args=None):
    # One executor thread: a decision never shares the GIL with the 120 Hz /clock and /joint_states
    # callbacks (that contention made inference several times slower); they wait in their queues.
    run(PolicyNode, args)


if __name__ == "__main__":
    main()
