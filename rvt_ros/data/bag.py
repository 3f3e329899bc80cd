"""Writing rosbag2 bags in MCAP storage with `rosbags`, from serialized (CDR) messages. No ROS here.

    from rvt_ros.data.bag import BagWriter
    with BagWriter("bags/ep0", compression="storage") as bag:
        bag.add_topic("/joint_states", "sensor_msgs/msg/JointState")                # volatile
        bag.add_topic("/sim/episode", "std_msgs/msg/String", latched=True)         # transient-local
        bag.write("/joint_states", timestamp_ns, cdr_bytes)                        # raw, as rclpy raw subs give
        bag.write_msg("/sim/episode", timestamp_ns, msg("std_msgs/msg/String", data="{...}"))  # rosbags object

The same writer serves the live recorder (recorder_node: raw subscriptions) and in-process writers
such as `rvt-ros generate` (rosbags message objects built with `msg()`, `header()`), so both make
bags with the same topics, types and QoS metadata. ROS 2's `ros2 bag` (mcap plugin) and rosbags read
them. Timestamps are the bag's log time in ns (the receiver's clock: sim time under use_sim_time).

Compression (`COMPRESSION`): "storage" (default) is MCAP chunk compression with zstd: readable by any
MCAP tool, and a killed recording keeps its compressed chunks. "message" is rosbag2's per-message
zstd, "file" compresses the whole .mcap when the bag closes, "none" stores raw. `rvt-ros bench
record` measures them: rendered sim RGB-D shrinks 6.5x (4 cameras at 128x128) and 34x (640x480), at
200-700 MB/s of writing, so compression pays (real camera noise compresses less).

Crash safety: every chunk (about 1 MiB of messages, or `flush_interval_s` of them, whichever comes
first) is written and flushed to the file, so a recorder killed with SIGKILL loses at most the open
chunk, and `rvt-ros bag repair` (rvt_ros.data.bag_tools) rebuilds the index and metadata.yaml.

Note: Fast CDR pads an empty trailing float64[] which rosbags rejects when it deserializes, so
publishers must fill JointState.effort (our sim does).
"""
from __future__ import annotations

import json
import time
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import yaml
from rosbags.highlevel import AnyReader
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import Writer
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode, StoragePlugin
from rosbags.typesys import Stores, get_typestore

from rvt_ros.core import topics

#: compression name -> rosbags mode
COMPRESSION = {
    "none": CompressionMode.NONE,
    "storage": CompressionMode.STORAGE,
    "message": CompressionMode.MESSAGE,
    "file": CompressionMode.FILE,
}
#: Key of the episode record in metadata.yaml custom_data (the /sim/episode JSON that started the bag).
EPISODE_KEY = "rvt_ros.episode"
#: The sidecar file in each bag folder: {"compression": ..., "custom_data": {...}}, written at open.
SIDECAR = "rvt_ros_bag.json"
#: Key of the recorder's settings in custom_data (JSON).
RECORDER_KEY = "rvt_ros.recorder"


@lru_cache(maxsize=1)
def typestore():
    """The rosbags type store of ROS 2 Jazzy (all of common_interfaces)."""
    return get_typestore(Stores.ROS2_JAZZY)


def qos_profile(latched: bool = False, depth: int | None = None, best_effort: bool = False) -> Qos:
    """An offered-QoS record for metadata.yaml: reliable (or best effort), volatile or transient-local."""
    never = QosTime(0, 0)
    return Qos(
        history=QosHistory.KEEP_LAST,
        depth=int(depth if depth is not None else (1 if latched else 10)),
        reliability=QosReliability.BEST_EFFORT if best_effort else QosReliability.RELIABLE,
        durability=QosDurability.TRANSIENT_LOCAL if latched else QosDurability.VOLATILE,
        deadline=never,
        lifespan=never,
        liveliness=QosLiveliness.AUTOMATIC,
        liveliness_lease_duration=never,
        avoid_ros_namespace_conventions=False,
    )


def is_latched(qos_profiles) -> bool:
    """True when any of the recorded offered QoS profiles is transient-local."""
    return any(getattr(q, "durability", None) == QosDurability.TRANSIENT_LOCAL for q in qos_profiles or ())


class BagError(RuntimeError):
    """A bag cannot be written or read; the message names the bag and the topic."""


@dataclass
class TopicInfo:
    topic: str
    msgtype: str
    latched: bool
    count: int = 0


class BagWriter:
    """One rosbag2 bag folder (metadata.yaml + <name>.mcap), written from serialized messages.

    path: the bag folder (must not exist); compression: a key of COMPRESSION; custom_data: str -> str
    stored in metadata.yaml (e.g. EPISODE_KEY); flush_interval_s: close and flush the open chunk at
    least this often (bounds what a SIGKILL loses). Use as a context manager or call close().
    """

    def __init__(self, path, compression: str = "storage", custom_data: dict | None = None, flush_interval_s: float = 1.0):
        if compression not in COMPRESSION:
            raise ValueError(f"compression {compression!r} not in {sorted(COMPRESSION)}")
        self.path = Path(path)
        self.compression = compression
        self.flush_interval_s = float(flush_interval_s)
        self._writer = Writer(self.path, version=Writer.VERSION_LATEST, storage_plugin=StoragePlugin.MCAP)
        if COMPRESSION[compression] != CompressionMode.NONE:
            self._writer.set_compression(COMPRESSION[compression], CompressionFormat.ZSTD)
        for k, v in (custom_data or {}).items():
            self._writer.set_custom_data(k, v)
        self._writer.open()
        # A sidecar that survives a SIGKILL (metadata.yaml is written only at close): `bag repair`
        # restores the compression mode and custom_data (the episode) from it.
        (self.path / SIDECAR).write_text(json.dumps({"compression": compression, "custom_data": dict(custom_data or {})}))
        self._connections: dict[str, object] = {}
        self.topics: dict[str, TopicInfo] = {}
        self.bytes_written = 0
        self.first_ns: int | None = None
        self.last_ns: int | None = None
        self._last_flush = time.monotonic()
        self._chunks = 0
        self.closed = False

    # -------------------------------------------------------------------------------- setup
    def set_custom_data(self, key: str, value: str) -> None:
        self._writer.set_custom_data(key, value)
        side = self.path / SIDECAR
        info = json.loads(side.read_text())
        info["custom_data"][key] = value
        side.write_text(json.dumps(info))

    def has_topic(self, topic: str) -> bool:
        return topic in self._connections

    def add_topic(self, topic: str, msgtype: str, latched: bool = False, qos: list[Qos] | None = None) -> None:
        """Register a topic: msgtype as 'pkg/msg/Type' (the ROS 2 form). latched: offered
        transient-local (camera_info, pose, /sim/episode, statuses), so a player re-latches it."""
        if topic in self._connections:
            if self.topics[topic].msgtype != msgtype:
                raise BagError(f"{self.path}: {topic} already has type {self.topics[topic].msgtype}, not {msgtype}")
            return
        msgtype = normalize_type(msgtype)
        ts = typestore()
        if msgtype not in ts.fielddefs:
            raise BagError(f"{self.path}: {topic}: unknown message type {msgtype} (only ROS 2 Jazzy common_interfaces types)")
        profiles = list(qos) if qos is not None else [qos_profile(latched)]
        self._connections[topic] = self._writer.add_connection(topic, msgtype, typestore=ts, offered_qos_profiles=profiles)
        self.topics[topic] = TopicInfo(topic, msgtype, latched or is_latched(profiles))

    # -------------------------------------------------------------------------------- writing
    def write(self, topic: str, timestamp_ns: int, data: bytes | memoryview) -> None:
        """Append one serialized (CDR, with its 4-byte encapsulation header) message at log time timestamp_ns."""
        try:
            connection = self._connections[topic]
        except KeyError:
            raise BagError(f"{self.path}: topic {topic} was not added (add_topic first)") from None
        timestamp_ns = int(timestamp_ns)
        self._writer.write(connection, timestamp_ns, data)
        self.topics[topic].count += 1
        self.bytes_written += len(data)
        self.first_ns = timestamp_ns if self.first_ns is None else min(self.first_ns, timestamp_ns)
        self.last_ns = timestamp_ns if self.last_ns is None else max(self.last_ns, timestamp_ns)
        self._maybe_flush()

    def write_msg(self, topic: str, timestamp_ns: int, message, msgtype: str | None = None) -> None:
        """Serialize a rosbags message object (see msg()) and write it; adds the topic if needed."""
        msgtype = normalize_type(msgtype or message.__msgtype__)
        if topic not in self._connections:
            self.add_topic(topic, msgtype)
        self.write(topic, timestamp_ns, typestore().serialize_cdr(message, msgtype))

    def _maybe_flush(self) -> None:
        # rosbags' McapWriter closes a chunk past 1 MiB; we also close it every flush_interval_s, and
        # flush each closed chunk to the file, so a SIGKILL keeps everything but the open chunk.
        storage = self._writer.storage
        bio, chunks = getattr(storage, "bio", None), getattr(storage, "chunks", None)
        if bio is None or chunks is None:
            return
        now = time.monotonic()
        if now - self._last_flush >= self.flush_interval_s and storage.chunk.bio.tell():
            storage.close_chunk()
        if len(chunks) != self._chunks:
            self._chunks = len(chunks)
            self._last_flush = now
            bio.flush()

    def flush(self) -> None:
        """Close the open chunk and flush it to disk now."""
        storage = self._writer.storage
        if storage is not None and hasattr(storage, "close_chunk") and storage.chunk.bio.tell():
            storage.close_chunk()
            self._chunks = len(storage.chunks)
            storage.bio.flush()
            self._last_flush = time.monotonic()

    def close(self) -> Path:
        """Write the MCAP summary and metadata.yaml; returns the bag folder."""
        if not self.closed:
            self.closed = True
            self._writer.close()
        return self.path

    def abort(self) -> None:
        if not self.closed:
            self.closed = True
            self._writer.abort()

    def __enter__(self) -> "BagWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close()

    @property
    def message_count(self) -> int:
        return sum(t.count for t in self.topics.values())


def normalize_type(msgtype: str) -> str:
    """'sensor_msgs/Image' or 'sensor_msgs/msg/Image' -> 'sensor_msgs/msg/Image'."""
    parts = msgtype.split("/")
    if len(parts) == 2:
        return f"{parts[0]}/msg/{parts[1]}"
    return msgtype


def msg(msgtype: str, **fields):
    """A rosbags message object of msgtype ('std_msgs/msg/String') with the given fields; nested
    messages and arrays must be given too (numpy arrays for numeric arrays)."""
    return typestore().types[normalize_type(msgtype)](**fields)


def time_msg(ns: int):
    """builtin_interfaces/msg/Time from nanoseconds."""
    return msg("builtin_interfaces/msg/Time", sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000))


def header(ns: int, frame_id: str = ""):
    return msg("std_msgs/msg/Header", stamp=time_msg(ns), frame_id=frame_id)


# ------------------------------------------------------------------------------------ reading
def find_bags(root) -> list[Path]:
    """Bag folders at or under root (a folder with metadata.yaml or an .mcap file), sorted by name.
    A folder whose recorder was killed (an .mcap but no metadata.yaml) is listed too."""
    root = Path(root)
    if not root.exists():
        raise FileNotFoundError(f"no such bag or folder: {root}")
    def is_bag(d: Path) -> bool:
        return (d / "metadata.yaml").exists() or any(d.glob("*.mcap")) or any(d.glob("*.mcap.zstd"))
    if root.is_dir() and is_bag(root):
        return [root]
    return sorted(d for d in root.rglob("*") if d.is_dir() and is_bag(d))


def open_reader(path):
    """A rosbags AnyReader over one bag folder (use as a context manager). Raises BagError naming the
    bag when it cannot be read, e.g. a killed recording without metadata.yaml (`rvt-ros bag repair`)."""
    path = Path(path)
    if not (path / "metadata.yaml").exists():
        if any(path.glob("*.mcap")):
            raise BagError(f"{path}: no metadata.yaml (a killed recording?): run `rvt-ros bag repair {path}`")
        raise BagError(f"{path}: not a rosbag2 folder (no metadata.yaml)")
    try:
        return AnyReader([path], default_typestore=typestore())
    except Exception as e:  # noqa: BLE001 - rosbags raises several types for bad bags
        raise BagError(f"{path}: cannot read: {e}") from e


YAML_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)  # libyaml's, where PyYAML has it: 5-10x faster


def read_metadata(bag) -> dict:
    """metadata.yaml's rosbag2_bagfile_information (empty when missing or unreadable)."""
    try:
        text = (Path(bag) / "metadata.yaml").read_text()
        return yaml.load(text, Loader=YAML_LOADER).get("rosbag2_bagfile_information", {}) or {}
    except (OSError, AttributeError, yaml.YAMLError):
        return {}


def recorded_episode(metadata: dict) -> dict | None:
    """The /sim/episode record the writer kept in a bag's metadata (read_metadata: custom_data
    EPISODE_KEY), or None."""
    text = (metadata.get("custom_data") or {}).get(EPISODE_KEY)
    if not text:
        return None
    try:
        return json.loads(text) or None
    except ValueError:
        return None


def episode_messages(reader) -> list[dict]:
    """Every /sim/episode message of an open reader, parsed, in log order (unparseable ones skipped)."""
    conns = [c for c in reader.connections if c.topic == topics.EPISODE]
    if not conns:  # (an empty list would mean every connection to rosbags)
        return []
    out = []
    for conn, _, raw in reader.messages(connections=conns):
        try:
            out.append(json.loads(reader.deserialize(raw, conn.msgtype).data))
        except ValueError:
            continue
    return out

