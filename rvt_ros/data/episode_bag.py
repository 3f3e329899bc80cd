"""One in-process episode as a demonstration bag: the messages a live recording of the node graph
holds, serialized (CDR) in memory while the episode runs and written as one rosbag2 folder once it
is known to have succeeded (`rvt-ros generate` writes its bags with this).

The sim hands the messages over through callbacks (rvt_ros.episode.sim_env.SimEnvHooks, wired up
by rvt_ros.learning.generate.bag_hooks); `StateSerializer` makes the 100 Hz state messages fast.
"""
from __future__ import annotations

import functools
import json
import shutil
import struct
from pathlib import Path

import numpy as np

from rvt_ros.core import schemas, topics
from rvt_ros.core.franka import BASE_FRAME
from rvt_ros.data import messages as M
from rvt_ros.data.bag import EPISODE_KEY, BagWriter, header, msg, typestore


class StateSerializer:
    """/joint_states, /sim/object_poses and /sim/object_joints of one SceneState as CDR bytes,
    byte-identical to rvt_ros.data.messages.write_state's (a test checks), ~30x faster: the layout
    of these messages only depends on the names and the number of poses, so one template per layout
    is serialized with rosbags and only the stamp and the numbers are patched in."""

    def __init__(self):
        self._templates: dict[tuple, tuple] = {}

    @staticmethod
    def _sentinel(n: int, k: int) -> np.ndarray:
        # values no real state has, distinct per array and element, so their bytes are found once
        return 1.0e6 + 1000.0 * k + np.arange(n, dtype=np.float64) + 0.123456789

    def _template(self, kind: str, names: tuple, n: int):
        key = (kind, names, n)
        hit = self._templates.get(key)
        if hit is not None:
            return hit
        stamp_ns = 1_234_567_890_123
        if kind == "pose_array":
            values = [self._sentinel(7 * n, 1)]
            poses = [M.pose(r[:3], r[3:]) for r in values[0].reshape(-1, 7)]
            m = msg("geometry_msgs/msg/PoseArray", header=header(stamp_ns, BASE_FRAME), poses=poses)
            msgtype = "geometry_msgs/msg/PoseArray"
        else:
            values = [self._sentinel(n, k) for k in (1, 2, 3)]
            m = M.joint_state(stamp_ns, names, *values)
            msgtype = "sensor_msgs/msg/JointState"
        raw = bytes(typestore().serialize_cdr(m, msgtype))
        if raw[:2] != b"\x00\x01" or struct.unpack_from("<iI", raw, 4) != (stamp_ns // 10**9, stamp_ns % 10**9):
            raise RuntimeError(f"unexpected CDR layout of {msgtype}")
        offsets = []
        for v in values:
            b = v.astype("<f8").tobytes()
            at = raw.find(b)
            if n and (at < 0 or raw.find(b, at + 1) >= 0):
                raise RuntimeError(f"cannot locate the values in the CDR template of {msgtype}")
            offsets.append(at)
        hit = self._templates[key] = (raw, offsets)
        return hit

    def _fill(self, kind: str, names: tuple, t_ns: int, arrays) -> bytes:
        n = len(arrays[0]) // (7 if kind == "pose_array" else 1)
        raw, offsets = self._template(kind, tuple(names), n)
        buf = bytearray(raw)
        struct.pack_into("<iI", buf, 4, t_ns // 10**9, t_ns % 10**9)
        for off, a in zip(offsets, arrays):
            if len(a):
                buf[off:off + 8 * len(a)] = np.ascontiguousarray(a, dtype="<f8").tobytes()
        return bytes(buf)

    def serialize(self, snap, t_ns: int | None = None) -> list[tuple[str, bytes]]:
        """SceneState -> [(topic, cdr)] for the three state topics, stamped t_ns (default: its time)."""
        t_ns = int(round(snap.time_s * 1e9)) if t_ns is None else int(t_ns)
        n = len(snap.joint_names)
        effort = snap.joint_effort if snap.joint_effort is not None and len(snap.joint_effort) == n else np.zeros(n)
        m = len(snap.object_joint_names)
        return [
            (topics.JOINT_STATES, self._fill("joint_state", snap.joint_names, t_ns, [
                np.asarray(snap.joint_position, float).reshape(-1), np.asarray(snap.joint_velocity, float).reshape(-1),
                np.asarray(effort, float).reshape(-1)])),
            (topics.OBJECT_POSES, self._fill("pose_array", (), t_ns, [np.asarray(snap.object_poses, float).reshape(-1)])),
            (topics.OBJECT_JOINTS, self._fill("joint_state", tuple(snap.object_joint_names), t_ns, [
                np.asarray(snap.object_joint_position, float).reshape(-1), np.asarray(snap.object_joint_velocity, float).reshape(-1),
                np.zeros(m)])),
        ]


# ----------------------------------------------------------------------------------------------
# One episode's messages


class EpisodeBag:
    """SimEnvHooks that turn one episode into the messages a live recording has, kept in memory as
    serialized (CDR) messages until the episode is known to have succeeded; write() makes the bag.

        rec = EpisodeBag(env, cameras)
        env.hooks = bag_hooks(rec)               # rvt_ros.learning.generate
        env.reset(task, variation, seed)        # the first state message writes /sim/episode + /rvt/command
        ... EpisodeRunner(env, ExpertDecider()).run() ...
        rec.finish(); rec.write(path)           # or drop `rec` (a failure: nothing is written)
    """

    def __init__(self, env, cameras, command: str | None = None, states: StateSerializer | None = None):
        self.env = env
        self.cameras = list(cameras)
        self.command = command
        self.states = states or StateSerializer()
        self.messages: list[tuple[str, int, bytes]] = []
        self.episode: dict | None = None
        self.bytes = 0
        self.frame_sets = 0

    # -------------------------------------------------------------------- plumbing
    def _now_ns(self) -> int:
        return int(round(self.env.time_s * 1e9))

    def _add(self, topic: str, t_ns: int, raw) -> None:
        raw = bytes(raw)
        self.messages.append((topic, int(t_ns), raw))
        self.bytes += len(raw)

    def _msg(self, topic: str, t_ns: int, message) -> None:
        self._add(topic, t_ns, typestore().serialize_cdr(message, message.__msgtype__))

    def _json(self, topic: str, t_ns: int, message: dict, schema: str | None = None) -> None:
        self._msg(topic, t_ns, M.string(schemas.dumps(schema, message) if schema else json.dumps(message)))

    # -------------------------------------------------------------------- hooks
    def on_state(self, snap) -> None:
        t_ns = int(round(snap.time_s * 1e9))
        if self.episode is None:
            # the first state of a fresh scene: the episode starts (sim_node latches /sim/episode
            # on a reset, before its first state group), then the command is given
            self.episode = self.env.episode()
            self._json(topics.EPISODE, t_ns, self.episode, schema="sim_episode")
            self._msg(topics.COMMAND, t_ns, M.string(self.command or self.episode["description"]))
        for topic, raw in self.states.serialize(snap, t_ns):
            self._add(topic, t_ns, raw)

    def on_frames(self, frames: dict) -> None:
        self.frame_sets += 1
        for name, f in frames.items():
            stamp = int(round(f.stamp_s * 1e9))
            frame_id = f"{name}_optical_frame"
            topic = functools.partial(topics.camera_topic, name)
            h, w = f.depth.shape
            self._msg(topic("color"), stamp, M.image(stamp, f.rgb, "rgb8", frame_id))
            self._msg(topic("depth"), stamp, M.image(stamp, f.depth, "32FC1", frame_id))
            self._msg(topic("camera_info"), stamp, M.camera_info(stamp, f.K, w, h, frame_id))
            self._msg(topic("pose"), stamp, M.pose_stamped(stamp, f.pose))

    def on_arm_goal(self, goal, now_s: float) -> None:
        t_ns = int(round(now_s * 1e9))
        self._msg(topics.ARM_TRAJECTORY, t_ns, M.joint_trajectory(t_ns, goal.joint_names, goal.times_s, goal.positions, goal.velocities,
                                                        goal.accelerations))

    def on_hand_goal(self, goal, now_s: float) -> None:
        t_ns = int(round(now_s * 1e9))
        self._msg(topics.HAND_TRAJECTORY, t_ns, M.joint_trajectory(t_ns, goal.joint_names, goal.times_s, goal.positions))

    def on_status(self, status: dict) -> None:
        self._json(topics.EXECUTOR_STATUS, self._now_ns(), status)

    def on_action(self, action: dict) -> None:
        self._json(topics.ACTION, self._now_ns(), action, schema="keyframe_action")

    # -------------------------------------------------------------------- the end
    def finish(self) -> None:
        """The episode ended: /sim/episode again with its success now (sim_node re-latches it when
        success changes)."""
        t_ns = self._now_ns()
        ep = self.env.episode()
        if self.episode is not None and ep.get("success") != self.episode.get("success"):
            self._json(topics.EPISODE, t_ns, ep, schema="sim_episode")
        self.final_episode = ep

    def write(self, path, compression: str = "storage", custom_data: dict | None = None) -> Path:
        """Write the bag folder `path` (must not exist); returns it. Writes go to `<path>.partial`
        first and are renamed when the bag is complete, so a killed run leaves no half bag."""
        path = Path(path)
        if path.exists():
            raise FileExistsError(f"{path} exists")
        tmp = path.parent / f".{path.name}.partial"
        if tmp.exists():
            shutil.rmtree(tmp)
        custom = {EPISODE_KEY: json.dumps(self.episode), **(custom_data or {})}
        bag = BagWriter(tmp, compression, custom_data=custom, flush_interval_s=1e9)
        try:
            M.add_standard_topics(bag, self.cameras)
            for topic, t_ns, raw in self.messages:
                bag.write(topic, t_ns, raw)
            bag.close()
            # the .mcap inside keeps the bag's final name (as rosbag2 names it after the folder)
            mcap = tmp / f"{tmp.name}.mcap"
            if mcap.exists():
                mcap.rename(tmp / f"{path.name}.mcap")
                meta = tmp / "metadata.yaml"
                meta.write_text(meta.read_text().replace(f"{tmp.name}.mcap", f"{path.name}.mcap"))
            tmp.rename(path)
        except BaseException:
            bag.abort()
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        return path
