"""recorder_node: record topics into rosbag2 MCAP bags, one bag folder per episode (rvt_ros.data.recording).

Parameters: out_dir ("bags"), topics (names or fnmatch patterns; /cameras/*/camera_info,
/cameras/*/pose and /sim/episode are always added so calibration and the workspace travel with the
data), compression ("storage" = MCAP chunk zstd; see rvt_ros.data.bag), split_on_episode (true),
episode_wait_s, discovery_period_s (how often the graph is searched for new topics).

Subscriptions are raw (serialized bytes go straight into the bag, nothing is deserialized), their
types are discovered from the graph, and their QoS matches the publishers: reliable unless a publisher
is best effort, transient-local when a publisher is (latched topics), deep queues so a burst never
overwrites. Callbacks only queue; one writer thread writes. Log time = the node clock at receipt (sim
time under use_sim_time). /recorder/status (latched JSON, msg_schemas/recorder_status.schema.json)
reports the bag, per-topic counts and errors once a second. SIGINT/SIGTERM close the bag cleanly.

`rvt-ros record [-o DIR] [--topics T ...] [--compression C] [--no-split] [--use-sim-time]` runs this
node in-process (record()).
"""
from __future__ import annotations

import argparse
import fnmatch
import importlib
import queue
import threading

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import String

from rvt_ros.core import topics
from rvt_ros.data.bag import COMPRESSION, typestore
from rvt_ros.data.recording import EpisodeRecorder, RecorderConfig
from rvt_ros.ros.common import json_msg, run
from rvt_ros.ros.diagnostics import OK, WARN, Diagnostics, Health
from rvt_ros.ros.qos import LATCHED

#: Recorded by default: everything a demonstration needs to become training samples, and to replay.
DEFAULT_TOPICS = [
    topics.JOINT_STATES,
    topics.OBJECT_POSES,
    topics.OBJECT_JOINTS,
    topics.camera_topic("*", "color"),
    topics.camera_topic("*", "depth"),
    topics.COMMAND,
    topics.ACTION,
    topics.EXECUTOR_STATUS,
    topics.ARM_TRAJECTORY,
    topics.HAND_TRAJECTORY,
]
#: Always recorded, whatever `topics` says.
ALWAYS_TOPICS = [topics.camera_topic("*", "camera_info"), topics.camera_topic("*", "pose"), topics.EPISODE]
#: Topics that clients publish to, by hand or once (`rvt-ros say`, teleoperation): subscribed at start
#: with their contract's type, before any node announces them, so the first message finds us matched.
CLIENT_TOPICS = {topics.COMMAND: "std_msgs/msg/String", topics.ACTION: "std_msgs/msg/String"}
_QUEUE_DEPTH = 200  # per subscription: a writer hiccup of seconds never overwrites messages


def message_class(msgtype: str):
    """'sensor_msgs/msg/Image' -> the rclpy message class."""
    pkg, _, name = msgtype.split("/")
    return getattr(importlib.import_module(f"{pkg}.msg"), name)


class RecorderNode(Node):
    def __init__(self):
        super().__init__("recorder_node")
        defaults = RecorderConfig()  # written once, in data.recording
        self.declare_parameter("out_dir", defaults.out_dir)
        self.declare_parameter(
            "topics", list(DEFAULT_TOPICS),
            ParameterDescriptor(description="topic names or patterns (list, or comma-separated string)", dynamic_typing=True),
        )
        self.declare_parameter("compression", defaults.compression)
        self.declare_parameter("split_on_episode", defaults.split_on_episode)
        self.declare_parameter("episode_wait_s", defaults.episode_wait_s)
        self.declare_parameter("flush_interval_s", defaults.flush_interval_s)
        self.declare_parameter("discovery_period_s", 0.5)
        p = lambda n: self.get_parameter(n).value  # noqa: E731
        wanted = p("topics")
        if isinstance(wanted, str):
            wanted = [t.strip() for t in wanted.strip("[]").split(",") if t.strip()]
        self.patterns = list(dict.fromkeys([str(t) for t in (wanted or [])] + ALWAYS_TOPICS))
        compression = str(p("compression"))

        if compression not in COMPRESSION:
            self.get_logger().error(f"compression {compression!r} not in {sorted(COMPRESSION)}; using {defaults.compression!r}")
            compression = defaults.compression
        self.config = RecorderConfig(
            out_dir=str(p("out_dir")), compression=compression, split_on_episode=bool(p("split_on_episode")),
            episode_wait_s=float(p("episode_wait_s")), flush_interval_s=float(p("flush_interval_s")),
        )
        self.recorder = EpisodeRecorder(self.config, log=self.get_logger().info)
        self.queue: queue.Queue = queue.Queue()
        self.subscribed: dict = {}  # topic -> its subscription, None when it cannot be recorded
        self.unpublished: set[str] = set()  # subscribed before any publisher: QoS still to check
        self.status_lock = threading.Lock()
        self.last_status: dict = self.recorder.status()
        self.sub_group = ReentrantCallbackGroup()
        timer_group = MutuallyExclusiveCallbackGroup()
        self.pub_status = self.create_publisher(String, topics.RECORDER_STATUS, LATCHED)
        self.running = True
        self.writer = threading.Thread(target=self.write_loop, name="bag_writer", daemon=True)
        self.writer.start()
        for topic, msgtype in CLIENT_TOPICS.items():
            if self.wanted(topic):
                self.subscribed[topic] = self._subscribe(topic, msgtype, [])
        self.discover()
        # Discovery and status run on the steady clock: under use_sim_time a timer made before the
        # first /clock would wait for a sim that may start later (or never, on a real robot).
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(max(0.05, float(p("discovery_period_s"))), self.discover, callback_group=timer_group, clock=steady)
        self.create_timer(1.0, self.publish_status, callback_group=timer_group, clock=steady)
        self.diagnostics = Diagnostics(self, self.diagnose, "bag recorder", callback_group=timer_group)
        self.get_logger().info(f"recording {self.patterns} into {self.config.out_dir}/ ({compression} compression)")

    # --- discovery ------------------------------------------------------------------------------
    def wanted(self, topic: str) -> bool:
        return topic != topics.RECORDER_STATUS and any(fnmatch.fnmatchcase(topic, pat) for pat in self.patterns)

    def discover(self) -> None:
        for topic, types in self.get_topic_names_and_types():
            if not self.wanted(topic):
                continue
            msgtype = types[0]
            if topic in self.subscribed:
                if topic in self.unpublished:
                    self._requalify(topic, msgtype)
                continue
            infos = self.get_publishers_info_by_topic(topic)
            if len(types) > 1:
                self.get_logger().warning(f"{topic} has several types {types}; recording {msgtype}")
            if msgtype not in typestore().fielddefs:
                self.get_logger().error(f"{topic}: type {msgtype} is unknown to rosbags; not recorded")
                self.subscribed[topic] = None
                continue
            if not infos and any(fnmatch.fnmatchcase(topic, pat) for pat in ALWAYS_TOPICS):
                continue  # latched: wait for the publisher, whose durability the reader must match
            try:
                self.subscribed[topic] = self._subscribe(topic, msgtype, infos)
            except (ImportError, AttributeError, ValueError) as e:
                self.get_logger().error(f"{topic}: cannot import {msgtype}: {e}; not recorded")
                self.subscribed[topic] = None

    @staticmethod
    def _qos(infos) -> tuple[QoSProfile, bool]:
        """The reader QoS that matches every publisher in `infos` (reliable, volatile when none), and latched."""
        latched = any(i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for i in infos)
        best_effort = any(i.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT for i in infos)
        qos = QoSProfile(
            history=HistoryPolicy.KEEP_LAST, depth=_QUEUE_DEPTH,
            reliability=ReliabilityPolicy.BEST_EFFORT if best_effort else ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
        )
        return qos, latched

    def _subscribe(self, topic: str, msgtype: str, infos):
        """A raw subscription of `topic` with the QoS its publishers need. A topic that only has
        subscribers so far (/rvt/command before `rvt-ros say`) is subscribed at once, reliable and
        volatile, so that a one-shot publisher finds the recorder already matched."""
        cls = message_class(msgtype)
        qos, latched = self._qos(infos)
        self.queue.put(("topic", topic, msgtype, latched))
        sub = self.create_subscription(
            cls, topic, lambda data, t=topic: self.on_message(t, data), qos, raw=True, callback_group=self.sub_group
        )
        if infos:
            self.unpublished.discard(topic)
        else:
            self.unpublished.add(topic)
        self.get_logger().info(f"subscribed {topic} [{msgtype}]{' latched' if latched else ''}"
                               + ("" if infos else " (no publisher yet)"))
        return sub

    def _requalify(self, topic: str, msgtype: str) -> None:
        """A topic subscribed before any publisher, once its first publishers appear: re-subscribe
        it if they need another QoS (best effort, or latched) than the reliable, volatile reader it got."""
        infos = self.get_publishers_info_by_topic(topic)
        if not infos:
            return
        self.unpublished.discard(topic)
        if self.subscribed[topic].qos_profile != self._qos(infos)[0]:
            self.destroy_subscription(self.subscribed[topic])
            self.subscribed[topic] = self._subscribe(topic, msgtype, infos)

    # --- data path ------------------------------------------------------------------------------
    def on_message(self, topic: str, data: bytes) -> None:
        self.queue.put(("msg", topic, self.get_clock().now().nanoseconds, data))

    def write_loop(self) -> None:
        last_ns = 0
        while True:
            try:
                item = self.queue.get(timeout=0.2)
            except queue.Empty:
                if not self.running:
                    break
                self.recorder.tick(self.get_clock().now().nanoseconds)
                self._snapshot()
                continue
            if item[0] == "topic":
                self.recorder.add_topic(item[1], item[2], latched=item[3])
            else:
                _, topic, t_ns, data = item
                # Before the first /clock under use_sim_time the clock reads 0: keep log time monotonic.
                t_ns = max(t_ns, last_ns)
                last_ns = t_ns
                self.recorder.write(topic, t_ns, data)
            if self.queue.empty():
                self._snapshot()

    def _snapshot(self) -> None:
        status = self.recorder.status()
        status["queue"] = self.queue.qsize()
        with self.status_lock:
            self.last_status = status

    def publish_status(self) -> None:
        with self.status_lock:
            status = dict(self.last_status)
        status["queue"] = self.queue.qsize()
        status["stamp"] = self.get_clock().now().nanoseconds * 1e-9
        self.pub_status.publish(json_msg("recorder_status", status))

    def diagnose(self) -> Health:
        """WARN after a write error or with a backlog of over 1000 messages; the bag otherwise."""
        with self.status_lock:
            st = dict(self.last_status)
        queue = self.queue.qsize()
        values = {"state": st["state"], "bag": st["bag"] or "", "received": st["received"], "written": st["written"],
                  "queue": queue, "bags_closed": len(st["closed_bags"]), "errors": len(st["errors"])}
        if st["errors"]:
            return Health(WARN, f"write error: {st['errors'][-1]}", values)
        if queue > 1000:
            return Health(WARN, f"{queue} messages wait to be written", values)
        return Health(OK, f"{st['state']}" + (f" {st['bag']}" if st["bag"] else ""), values)

    def close(self) -> None:
        self.running = False
        self.writer.join(timeout=60)
        bags = self.recorder.close()
        self.get_logger().info(f"recorder closed: {len(bags)} bag(s): {bags}")


def main(args=None):
    run(RecorderNode, args)


def record(argv: list[str] | None = None) -> int:
    """`rvt-ros record`: run recorder_node in this process until Ctrl-C."""
    ap = argparse.ArgumentParser(prog="rvt-ros record", description="record topics into rosbag2 MCAP bags, one per episode")
    ap.add_argument("-o", "--out", default=RecorderConfig.out_dir, help=f"folder for the bag folders (default {RecorderConfig.out_dir})")
    ap.add_argument("--topics", nargs="+", help=f"topic names or patterns (default: {' '.join(DEFAULT_TOPICS)}); "
                    f"{' '.join(ALWAYS_TOPICS)} are always recorded")
    ap.add_argument("--compression", default=RecorderConfig.compression, choices=sorted(COMPRESSION),
                    help=f"(default {RecorderConfig.compression})")
    ap.add_argument("--no-split", action="store_true", help="one bag for everything, not one per /sim/episode")
    ap.add_argument("--use-sim-time", action="store_true", help="stamp log times with /clock (with a sim)")
    args = ap.parse_args(argv)
    ros = ["rvt-ros-record", "--ros-args", "-p", f"out_dir:={args.out}", "-p", f"compression:={args.compression}",
           "-p", f"split_on_episode:={'false' if args.no_split else 'true'}",
           "-p", f"use_sim_time:={'true' if args.use_sim_time else 'false'}"]
    if args.topics:
        ros += ["-p", "topics:=[" + ",".join(args.topics) + "]"]
    run(RecorderNode, ros)
    return 0


if __name__ == "__main__":
    main()
