"""The simulator's state back as one SceneState per tick.

sim_node publishes /joint_states, /sim/object_poses and /sim/object_joints with the same stamp at
every tick; SimStateListener subscribes a node to the three and pairs them back by that stamp, so
a mirror of the scene (rvt_ros.sim.mirror.Mirror) can be put in exactly the simulator's state.
"""
from __future__ import annotations

import struct
import threading
from collections import OrderedDict

import numpy as np
from geometry_msgs.msg import PoseArray
from rclpy.node import Node
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState

from rvt_ros.core import topics
from rvt_ros.ros.common import stamp_ns
from rvt_ros.ros.qos import RELIABLE
from rvt_ros.sim.state import SceneState

STATE_TOPICS = ((topics.JOINT_STATES, "joints", JointState), (topics.OBJECT_POSES, "poses", PoseArray),
                (topics.OBJECT_JOINTS, "objects", JointState))
_KEEP_PARTIAL = 64  # stamps still waiting for one of their three topics
_TYPES = {kind: typ for _, kind, typ in STATE_TOPICS}


def serialized_stamp_ns(data: bytes) -> int:
    """The header stamp (ns) of a serialized message whose first field is a std_msgs/Header (CDR:
    a 4-byte encapsulation header, its second byte 1 for little-endian, then stamp.sec int32 and
    stamp.nanosec uint32)."""
    sec, nanosec = struct.unpack_from("<iI" if data[1] == 1 else ">iI", data, 4)
    return sec * 1_000_000_000 + nanosec


def snapshot_from_msgs(js: JointState, poses: PoseArray, obj: JointState) -> SceneState:
    """The three state messages of one stamp -> SceneState. Raises ValueError on inconsistent sizes."""
    n = len(js.name)
    object_poses = np.array(
        [[p.position.x, p.position.y, p.position.z, p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w]
         for p in poses.poses], dtype=float,
    ).reshape(-1, 7)
    return SceneState(
        stamp_ns(js.header.stamp) * 1e-9, tuple(js.name), np.asarray(js.position, dtype=float),
        np.asarray(js.velocity if len(js.velocity) == n else np.zeros(n), dtype=float),
        np.asarray(js.effort if len(js.effort) == n else np.zeros(n), dtype=float),
        object_poses, tuple(obj.name), np.asarray(obj.position, dtype=float),
        np.asarray(obj.velocity if len(obj.velocity) == len(obj.name) else np.zeros(len(obj.name)), dtype=float),
    )


class SimStateListener:
    """Subscribes `node` to the three state topics (reliable) and keeps the last `keep` complete
    states by stamp (ns), plus the newest one (`latest`: stamps only move forward, until `forget_before`).
    A state is kept as its three messages, serialized as they came (the topics arrive at 120 Hz), and
    made a SceneState only when asked for (most never are).
    on_state(time_s), if given, is called with the stamp of every new complete state, outside the lock."""

    def __init__(self, node: Node, keep: int = 1, callback_group=None, on_state=None):
        self._log = node.get_logger()
        self._on_state = on_state
        self._keep = max(1, int(keep))
        self._lock = threading.Lock()
        self._partial: OrderedDict[int, dict] = OrderedDict()
        self._states: OrderedDict[int, dict] = OrderedDict()  # stamp ns -> {kind: serialized message}
        self._latest: tuple[int, dict] | None = None  # (stamp ns, its messages)
        self._latest_good: SceneState | None = None  # the newest that `latest` could make, for bad messages
        for topic, kind, typ in STATE_TOPICS:
            node.create_subscription(typ, topic, lambda m, k=kind: self._on_message(k, m), RELIABLE,
                                     callback_group=callback_group, raw=True)

    def _on_message(self, kind: str, msg: bytes) -> None:
        try:
            key = serialized_stamp_ns(msg)
        except (struct.error, IndexError):
            self._log.error(f"ignored a {kind} message of {len(msg)} bytes: too short for a header")
            return
        with self._lock:
            entry = self._partial.setdefault(key, {})
            entry[kind] = msg
            if len(entry) < 3:
                while len(self._partial) > _KEEP_PARTIAL:
                    self._partial.popitem(last=False)
                return
            del self._partial[key]
            self._states[key] = entry
            while len(self._states) > self._keep:
                self._states.popitem(last=False)
            if self._latest is None or key >= self._latest[0]:
                self._latest = (key, entry)
        if self._on_state is not None:
            self._on_state(key * 1e-9)

    def _build(self, key: int, entry: dict) -> SceneState | None:
        """The SceneState of one stamp's messages, made once (under the lock); None if they disagree."""
        if "state" not in entry:
            try:
                msgs = [deserialize_message(entry[kind], _TYPES[kind]) for kind in ("joints", "poses", "objects")]
                entry["state"] = snapshot_from_msgs(*msgs)
            except (ValueError, TypeError, RuntimeError) as e:
                self._log.error(f"bad sim state at {key} ns: {e}")
                entry["state"] = None
        return entry["state"]

    @property
    def latest(self) -> SceneState | None:
        """The newest complete state; if its messages disagree (logged), the newest one before it
        that was asked for."""
        with self._lock:
            state = None if self._latest is None else self._build(*self._latest)
            if state is not None:
                self._latest_good = state
            return self._latest_good

    def at(self, key_ns: int, tolerance_ns: int = 1000) -> SceneState | None:
        """The state stamped key_ns (within tolerance_ns: stamps survive a float round trip only to
        about a nanosecond), or None."""
        with self._lock:
            if key_ns not in self._states:
                near = [k for k in reversed(self._states) if abs(k - key_ns) <= tolerance_ns]
                if not near:
                    return None
                key_ns = near[0]
            return self._build(key_ns, self._states[key_ns])

    def forget_before(self, time_s: float) -> None:
        """Drop `latest` if it is older than time_s: it belongs to a scene that is gone."""
        with self._lock:
            if self._latest is not None and self._latest[0] < time_s * 1e9 - 1:
                self._latest = None
            if self._latest_good is not None and self._latest_good.time_s * 1e9 < time_s * 1e9 - 1:
                self._latest_good = None
